"""Scripted top-down grasp planner: from a pose and an object model to a grasp.

The planner closes across the object's narrowest horizontal extent, centred, at a height
that keeps the pads on the object and off the table. It works from the model's surface points
transformed by whichever pose it is given (true or estimated), so feeding it an estimated
pose is exactly how a real pipeline would trust a pose estimator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ambigrasp.envs.objects import ObjectModel

MAX_GRASP_WIDTH_M = 0.075  # jaw opens to 0.08 m; keep a 5 mm margin
PAD_BELOW_TCP_M = 0.012  # pad tip below the tool centre point
PAD_ABOVE_TCP_M = 0.038  # pad top above the tool centre point
MIN_TCP_HEIGHT_M = 0.014  # the pad tips stay clear of the table
_YAW_STEP_RAD = np.deg2rad(2.0)


@dataclass(frozen=True)
class Grasp:
    """A top-down grasp in the world frame.

    Attributes:
        position_m: (3,) tool-centre-point position at closure (world, metres).
        yaw_rad: hand yaw in [-pi/2, pi/2); the jaw closes along (-sin yaw, cos yaw, 0).
        width_m: object extent across the jaw at that yaw (m); inf when nothing fits.
    """

    position_m: np.ndarray
    yaw_rad: float
    width_m: float


def wrap_half_turn(yaw: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle into [-pi/2, pi/2): a parallel jaw is the same after a half turn."""
    return (np.asarray(yaw) + np.pi / 2) % np.pi - np.pi / 2


def plan_top_down_grasp(
    obj: ObjectModel, R_world_obj: np.ndarray, t_world_obj: np.ndarray, table_z: float = 0.0
) -> Grasp:
    """Plan a centred top-down grasp across the narrowest horizontal extent.

    Args:
        obj: the object model (its surface points are used).
        R_world_obj: (3, 3) rotation object -> world of the pose to trust.
        t_world_obj: (3,) position of the object frame in the world (m).
        table_z: height of the table top (m).
    """
    pts = obj.points_m @ np.asarray(R_world_obj).T + np.asarray(t_world_obj)
    heights = pts[:, 2] - table_z
    top = float(heights.max())
    com_world = np.asarray(R_world_obj) @ obj.com_m + np.asarray(t_world_obj)
    # Centre the pads on the centre of mass height where possible (less torque when lifting),
    # but never lower than the table allows nor so high that the pads miss the top.
    tcp_h = float(
        np.clip(com_world[2] - table_z - 0.012, MIN_TCP_HEIGHT_M, max(MIN_TCP_HEIGHT_M, top - 0.02))
    )
    band = pts[(heights >= tcp_h - PAD_BELOW_TCP_M) & (heights <= tcp_h + PAD_ABOVE_TCP_M)]
    if len(band) < 3:
        band = pts
    xy = band[:, :2]
    yaws = np.arange(-np.pi / 2, np.pi / 2, _YAW_STEP_RAD)
    closing = np.stack([-np.sin(yaws), np.cos(yaws)], axis=1)  # (Y, 2)
    proj = xy @ closing.T  # (P, Y)
    widths = proj.max(axis=0) - proj.min(axis=0)
    best = int(np.argmin(widths))
    yaw = float(yaws[best])
    d = closing[best]
    perp = np.array([d[1], -d[0]])
    mid_d = 0.5 * (proj[:, best].max() + proj[:, best].min())
    along = float(com_world[:2] @ perp)
    centre_xy = mid_d * d + along * perp
    width = float(widths[best])
    if width > MAX_GRASP_WIDTH_M:
        width = float("inf")
    return Grasp(np.array([centre_xy[0], centre_xy[1], table_z + tcp_h]), yaw, width)


GRASP_CENTRE_TOLERANCE_M = 0.01  # the jaws close symmetrically onto the object to within this


def _pad_band(
    obj: ObjectModel, R_world_obj: np.ndarray, t_world_obj: np.ndarray, tcp_z: float
) -> np.ndarray:
    """World xy (P, 2) of the object's surface points between the pad tips and tops."""
    pts = obj.points_m @ np.asarray(R_world_obj).T + np.asarray(t_world_obj)
    z = pts[:, 2]
    return pts[(z >= tcp_z - PAD_BELOW_TCP_M) & (z <= tcp_z + PAD_ABOVE_TCP_M), :2]


def grasp_width_under_pose(
    obj: ObjectModel, R_world_obj: np.ndarray, t_world_obj: np.ndarray, grasp: Grasp
) -> float:
    """Extent (m) of the object across ``grasp``'s jaw if the object were at this pose.

    Only the surface points in the pad height band count; inf when none lies in the band.
    """
    band = _pad_band(obj, R_world_obj, t_world_obj, float(grasp.position_m[2]))
    if len(band) == 0:
        return float("inf")
    proj = band @ np.array([-np.sin(grasp.yaw_rad), np.cos(grasp.yaw_rad)])
    return float(proj.max() - proj.min())


def grasp_validity_over_yaws(
    obj: ObjectModel,
    R_world_obj: np.ndarray,
    t_world_obj: np.ndarray,
    position_m: np.ndarray,
    yaws_rad: np.ndarray,
    max_width_m: float = MAX_GRASP_WIDTH_M,
    centre_tolerance_m: float = GRASP_CENTRE_TOLERANCE_M,
) -> np.ndarray:
    """:func:`grasp_is_valid` for grasps at ``position_m`` (3,) with each yaw in ``yaws_rad``.

    Returns a bool array shaped like ``yaws_rad`` (1-D).
    """
    yaws = np.atleast_1d(np.asarray(yaws_rad, dtype=np.float64))
    band = _pad_band(obj, R_world_obj, t_world_obj, float(position_m[2]))
    if len(band) == 0:
        return np.zeros(len(yaws), dtype=bool)
    d = np.stack([-np.sin(yaws), np.cos(yaws)], axis=1)  # (Y, 2) closing directions
    perp = np.stack([d[:, 1], -d[:, 0]], axis=1)
    c = np.asarray(position_m, dtype=np.float64)[:2]
    across = band @ d.T  # (P, Y)
    along = band @ perp.T
    width_ok = across.max(axis=0) - across.min(axis=0) <= max_width_m
    mid = 0.5 * (across.max(axis=0) + across.min(axis=0))
    centred = np.abs(mid - d @ c) <= centre_tolerance_m
    c_along = perp @ c
    on_object = (along.min(axis=0) <= c_along) & (c_along <= along.max(axis=0))
    return width_ok & centred & on_object


def grasp_is_valid(
    obj: ObjectModel,
    R_world_obj: np.ndarray,
    t_world_obj: np.ndarray,
    grasp: Grasp,
    max_width_m: float = MAX_GRASP_WIDTH_M,
    centre_tolerance_m: float = GRASP_CENTRE_TOLERANCE_M,
) -> bool:
    """Would ``grasp`` hold the object if the object were at this pose?

    Valid when the surface points inside the pad height band span at most ``max_width_m``
    along the jaw's closing direction, their mid-point along it lies within
    ``centre_tolerance_m`` of the grasp centre (the jaws close symmetrically onto the object),
    and the grasp centre lies within their span along the jaw (the pads meet the object).
    """
    ok = grasp_validity_over_yaws(
        obj,
        R_world_obj,
        t_world_obj,
        np.asarray(grasp.position_m),
        np.array([grasp.yaw_rad]),
        max_width_m,
        centre_tolerance_m,
    )
    return bool(ok[0])


REST_TILT_TOLERANCE_RAD = np.radians(15.0)
"""Tilt from the nearest stable pose within which a rotation counts as a resting one."""


def rest_tilt_rad(obj: ObjectModel, R_world_obj: np.ndarray) -> np.ndarray:
    """Angle (radians) between the world's up direction seen from the object at rotation(s)
    ``R_world_obj`` ``(3, 3)`` or ``(N, 3, 3)`` and the nearest of its stable poses' up
    directions (any yaw; a rolling stable pose, e.g. a lying cylinder, allows every roll).

    An object at rest on the table lies in one of its stable poses, so a pose estimate with a
    large tilt is physically implausible for it. Returns ``()`` or ``(N,)``.
    """
    R = np.asarray(R_world_obj, dtype=np.float64)
    up = R[..., 2, :]  # R^T e_z: the world's up in the object frame
    tilts = []
    for T, roll in zip(obj.stable_poses, obj.stable_pose_roll_axes, strict=True):
        u_k = np.asarray(T, dtype=np.float64)[2, :3]
        if roll is None:
            tilts.append(np.arccos(np.clip(up @ u_k, -1.0, 1.0)))
        else:  # every roll about the axis a: the up vectors keep their angle to a
            a = np.asarray(roll[0], dtype=np.float64)
            a = a / np.linalg.norm(a)
            want = np.arccos(np.clip(u_k @ a, -1.0, 1.0))
            tilts.append(np.abs(np.arccos(np.clip(up @ a, -1.0, 1.0)) - want))
    return np.min(np.stack(tilts), axis=0)
