"""The task-relevant features of the library's objects: what an active-perception task needs.

Three objects carry a *feature* that decides how they must be handled and that a view may or
may not show (``ambigrasp/ActiveGrasp-v0``):

* ``cup``: its handle. The feature direction is the handle's radial direction, the object's
  +x axis (the handle's centroid lies on +x of the shape axis, which passes through
  x = -9.5 mm); the handle's collision parts are the graspable geometry of the ``handle`` task.
* ``marked_cylinder``: the red mark on one end cap; the direction is that cap's normal, the
  object's +z axis (the mark's centroid lies at z = +45 mm, the top cap).
* ``asym_bracket``: its long arm, the object's +x axis (the bracket has no symmetry, so the
  feature is always seen: the control object of the ``orient`` task).

A feature faces a world direction through its *azimuth*, the angle about world z of the
direction's horizontal projection; it is defined only while that projection is long enough
(:data:`MIN_HORIZONTAL_NORM`). Every function here is pure numpy over an
:class:`~ambigrasp.envs.objects.ObjectModel`, except the geometry lookups, which read the
object's meshes once.
"""

from __future__ import annotations

import functools
from typing import Literal, cast, get_args

import numpy as np

from ambigrasp.envs.objects import ObjectModel, load_object
from ambigrasp.envs.planner import PAD_ABOVE_TCP_M, Grasp, wrap_half_turn

TaskName = Literal["lift", "handle", "orient"]
TASKS: tuple[str, ...] = get_args(TaskName)

FEATURE_DIRECTIONS_OBJ: dict[str, tuple[float, float, float]] = {
    "cup": (1.0, 0.0, 0.0),
    "marked_cylinder": (0.0, 0.0, 1.0),
    "asym_bracket": (1.0, 0.0, 0.0),
}
"""Object-frame unit direction of each object's feature (module docstring)."""

TASK_OBJECTS: dict[str, tuple[str, ...]] = {
    "handle": ("cup",),
    "orient": ("cup", "marked_cylinder", "asym_bracket"),
}
"""The objects each feature task is defined on; ``lift`` takes every object."""

MIN_HORIZONTAL_NORM = 0.85
"""A feature direction has an azimuth when its horizontal projection is at least this long
(within ~32 deg of horizontal)."""
TASK_REST_MIN_HORIZONTAL_NORM = 0.95
"""``orient`` is posed on the rests whose feature lies within ~18 deg of horizontal: a rest
near :data:`MIN_HORIZONTAL_NORM` (the bracket's second, 31 deg) would leave estimates a few
degrees off without an azimuth."""
UPRIGHT_COS = np.cos(np.radians(20.0))
"""The cup stands (or stands upside down) when its axis is within 20 deg of vertical."""
PAD_HALF_WIDTH_M = 0.01  # the pads are 2 cm wide across the jaw (scene.xml)
HANDLE_BODY_CLEARANCE_M = 0.002  # the pads stay this far off the cup's body


def validate_task(task: str, objects: tuple[str, ...]) -> TaskName:
    """Check ``task`` and that it is defined on every one of ``objects`` (ValueError)."""
    if task not in TASKS:
        raise ValueError(f"task must be one of {list(TASKS)}, got {task!r}")
    if task != "lift":
        bad = [o for o in objects if o not in TASK_OBJECTS[task]]
        if bad:
            raise ValueError(
                f"task={task!r} needs an object with a feature; {bad} have none that the "
                f"task reads. Allowed objects: {list(TASK_OBJECTS[task])} (or task='lift')"
            )
    return cast(TaskName, task)


def feature_direction_world(name: str, R_world_obj: np.ndarray) -> np.ndarray:
    """World direction(s) ``(..., 3)`` of ``name``'s feature at rotation(s) ``(..., 3, 3)``."""
    if name not in FEATURE_DIRECTIONS_OBJ:
        raise ValueError(f"{name!r} has no feature; allowed: {list(FEATURE_DIRECTIONS_OBJ)}")
    return np.asarray(R_world_obj, dtype=np.float64) @ np.asarray(FEATURE_DIRECTIONS_OBJ[name])


def feature_azimuth(name: str, R_world_obj: np.ndarray) -> np.ndarray:
    """Azimuth (radians, (-pi, pi]) of the feature about world z; NaN where it is too vertical."""
    d = feature_direction_world(name, R_world_obj)
    h = np.hypot(d[..., 0], d[..., 1])
    az = np.arctan2(d[..., 1], d[..., 0])
    return np.where(h >= MIN_HORIZONTAL_NORM, az, np.nan)


def angle_difference(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Signed difference a - b wrapped into [-pi, pi)."""
    return (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi


def task_stable_poses(obj: ObjectModel, task: str) -> tuple[int, ...]:
    """Indices of ``obj``'s stable poses on which ``task`` is posed.

    ``lift``: all. ``orient``: those whose feature lies horizontal (within ~18 deg,
    :data:`TASK_REST_MIN_HORIZONTAL_NORM`), so that it faces a direction (a lying cylinder
    rolls freely, which keeps its axis horizontal); for the cup
    only standing on its base or its rim: lying, its round body rolls in a top-down jaw that
    closes a few millimetres off its centre, which turns the handle out of the horizontal
    (measured: every lying cup placed from an estimated pose failed so, 0 of 10, while the
    true pose placed them). ``handle``: the cup standing on its base or its rim, the only
    rests where the handle's loop is vertical and so can be pinched from above.
    """
    n = len(obj.stable_poses)
    if task == "lift":
        return tuple(range(n))
    keep = []
    for k, T in enumerate(obj.stable_poses):
        R = np.asarray(T, dtype=np.float64)[:3, :3]
        standing = bool(
            obj.shape_continuous_axes
            and abs(float((R @ obj.shape_continuous_axes[0])[2])) >= UPRIGHT_COS
        )
        if task == "handle" or obj.name == "cup":
            if standing:
                keep.append(k)
        else:
            d = feature_direction_world(obj.name, R)
            if float(np.hypot(d[0], d[1])) >= TASK_REST_MIN_HORIZONTAL_NORM:
                keep.append(k)
    if not keep:
        raise ValueError(f"{obj.name!r} has no stable pose on which task={task!r} is posed")
    return tuple(keep)


@functools.cache
def feature_collision_parts(name: str) -> tuple[int, ...]:
    """Indices into ``collision_meshes`` of the parts that make up ``name``'s feature.

    A collision part belongs to the feature when its vertices lie nearer (median distance)
    to the feature's visual mesh than to the body's.
    """
    import trimesh

    obj = load_object(name)
    if not obj.feature_parts:
        return ()

    def surface(part: str) -> np.ndarray:
        mesh = trimesh.load(obj.visual_meshes[part], force="mesh")
        pts, _ = trimesh.sample.sample_surface_even(mesh, 4000, seed=0)
        return np.asarray(pts, dtype=np.float64)

    body = surface("body")
    feature = np.concatenate([surface(p) for p in obj.feature_parts])
    out = []
    for k, path in enumerate(obj.collision_meshes):
        part = trimesh.load(path, force="mesh")
        if not isinstance(part, trimesh.Trimesh):
            raise ValueError(f"{path}: a collision part is not a single mesh")
        v = np.asarray(part.vertices, dtype=np.float64)
        d_body = np.median(np.min(np.linalg.norm(v[:, None] - body[None], axis=2), axis=1))
        d_feat = np.median(np.min(np.linalg.norm(v[:, None] - feature[None], axis=2), axis=1))
        if d_feat < d_body:
            out.append(k)
    return tuple(out)


@functools.cache
def _handle_bar_obj() -> tuple[np.ndarray, float]:
    """The cup handle's outer bar (object frame): its centre (3,) and the body's outer radius
    about the shape axis (m)."""
    obj = load_object("cup")
    axis_pt = np.asarray(obj.shape_continuous_offsets[0], dtype=np.float64)
    pts = obj.points_m - axis_pt
    radius = np.hypot(pts[:, 0], pts[:, 1])
    on_axis_side = pts[:, 0] < 0  # the body's far side has no handle: its radius is the body's
    body_r = float(np.percentile(radius[on_axis_side], 99))
    handle = pts[(radius > body_r + 1e-3) & (np.abs(pts[:, 1]) < 0.02)]
    outer = handle[handle[:, 0] >= np.percentile(handle[:, 0], 50)]
    centre = np.array([float(np.median(outer[:, 0])), 0.0, float(np.median(outer[:, 2]))])
    return centre + axis_pt, body_r


def plan_handle_grasp(R_world_obj: np.ndarray, t_world_obj: np.ndarray) -> Grasp:
    """A top-down pinch of the cup's handle at the given (believed) cup pose.

    The jaw closes across the handle's outer bar, tangentially to the cup, at the bar's
    height, with the pads' inner edges pushed out from the body by the clearance; ``width_m``
    is inf when the cup does not stand (the handle's loop is then not vertical).
    """
    R = np.asarray(R_world_obj, dtype=np.float64)
    t = np.asarray(t_world_obj, dtype=np.float64)
    obj = load_object("cup")
    centre_obj, body_r = _handle_bar_obj()
    axis_pt = np.asarray(obj.shape_continuous_offsets[0], dtype=np.float64)
    # The pads' edge nearest the body sits at body radius + clearance from the axis.
    radial = max(
        float(centre_obj[0] - axis_pt[0]), body_r + HANDLE_BODY_CLEARANCE_M + PAD_HALF_WIDTH_M
    )
    grip_obj = axis_pt + np.array([radial, 0.0, centre_obj[2] - axis_pt[2]])
    grip = R @ grip_obj + t
    radial_world = R @ np.array([1.0, 0.0, 0.0])
    # The jaw closes along (-sin yaw, cos yaw): perpendicular to the radial direction.
    yaw = float(wrap_half_turn(np.arctan2(radial_world[1], radial_world[0])))
    upright = abs(float((R @ obj.shape_continuous_axes[0])[2])) >= UPRIGHT_COS
    # The pads reach PAD_ABOVE_TCP_M above the TCP: keep the TCP at the bar, not higher.
    z = float(grip[2]) - min(0.004, PAD_ABOVE_TCP_M)
    return Grasp(np.array([grip[0], grip[1], z]), yaw, 0.009 if upright else float("inf"))


__all__ = [
    "FEATURE_DIRECTIONS_OBJ",
    "TASKS",
    "TASK_OBJECTS",
    "TaskName",
    "angle_difference",
    "feature_azimuth",
    "feature_collision_parts",
    "feature_direction_world",
    "plan_handle_grasp",
    "task_stable_poses",
    "validate_task",
]


FACE_TOLERANCE_M = 0.0015  # surface points this close to a jaw plane lie on the face it meets


def plan_pick_grasp(obj: ObjectModel, R_world_obj: np.ndarray, t_world_obj: np.ndarray) -> Grasp:
    """A top-down grasp that does not twist the object as the jaw closes.

    :func:`~ambigrasp.envs.planner.plan_top_down_grasp` closes across the narrowest extent,
    which on an L-shaped part can meet two edges instead of two faces; closing then turns the
    part in the jaw (~30 deg on the bracket), harmless for a lift, fatal for placing it in a
    given orientation. Here the yaw is the one, among those that fit the jaw, whose two jaw
    planes each meet the most surface points of the pad band (two parallel faces).
    """
    from ambigrasp.envs.planner import MAX_GRASP_WIDTH_M, PAD_BELOW_TCP_M, plan_top_down_grasp

    base = plan_top_down_grasp(obj, R_world_obj, t_world_obj)
    R = np.asarray(R_world_obj, dtype=np.float64)
    pts = obj.points_m @ R.T + np.asarray(t_world_obj, dtype=np.float64)
    z = float(base.position_m[2])
    band = pts[(pts[:, 2] >= z - PAD_BELOW_TCP_M) & (pts[:, 2] <= z + PAD_ABOVE_TCP_M), :2]
    if len(band) < 3:
        return base
    yaws = np.radians(np.arange(-90.0, 90.0, 1.0))
    d = np.stack([-np.sin(yaws), np.cos(yaws)], axis=1)
    proj = band @ d.T  # (P, Y)
    lo, hi = proj.min(axis=0), proj.max(axis=0)
    fits = hi - lo <= MAX_GRASP_WIDTH_M
    if not fits.any():
        return base
    support = np.minimum(
        (proj <= lo + FACE_TOLERANCE_M).sum(axis=0), (proj >= hi - FACE_TOLERANCE_M).sum(axis=0)
    )
    support = np.where(fits, support, -1)
    best = int(np.argmax(support))
    yaw = float(yaws[best])
    dv = d[best]
    perp = np.array([dv[1], -dv[0]])
    mid = 0.5 * (lo[best] + hi[best])
    along = float(base.position_m[:2] @ perp)
    xy = mid * dv + along * perp
    return Grasp(np.array([xy[0], xy[1], z]), yaw, float(hi[best] - lo[best]))
