"""The scene rendered with one object at a candidate pose: the one owner of that step.

The envs' perceiver (:class:`~ambigrasp.envs.estimator_perception.EstimatorPerceiver`: its
mode checks and render-and-compare refinement), the estimator evaluation
(:class:`~ambigrasp.envs.estimator_eval.PoseRenderer`) and the active env's predicted views
(:meth:`~ambigrasp.envs.active.ActiveGraspEnv.predicted_view`) all draw the current scene --
camera jitter, lights, colours, the robot and the other objects as they are -- with one object
moved to a pose it is not at. A :class:`ScenePoser` does that in scratch ``MjData`` copies of
the scene's state, so the scene's own data is never written, and so every caller places and
draws a candidate with the same arithmetic and the same renders.

Frames: quaternions are w-x-y-z; a world pose is the object's body in the world frame; a
camera-frame pose is the object in the OpenCV camera (x right, y down, z forward) of a
:class:`~ambigrasp.envs.camera.CameraPose`. Positions are metres.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, NamedTuple

import mujoco
import numpy as np

from ambigrasp.envs.camera import CameraPose, project
from ambigrasp.perception.poseset import ModeCheck, PoseSet
from ambigrasp.perception.refine import REFINE_MARGIN_PX, refine_pose
from ambigrasp.perception.rotations import _qmul, matrix_to_quat
from ambigrasp.perception.verify import appearance_agreement, box_region, photometric_check

if TYPE_CHECKING:
    from ambigrasp.envs.rendering import SceneRenderer
    from ambigrasp.envs.scene import ObjectHandles, Scene

__all__ = ["ModeSilhouette", "ScenePoser", "movable_geom_groups"]


class ModeSilhouette(NamedTuple):
    """One candidate pose's silhouette, drawn in a window of the perception image."""

    window: tuple[int, int, int, int]
    """``(r0, c0, r1, c1)``: rows ``r0:r1`` and columns ``c0:c1`` of the image."""
    mask: np.ndarray
    """``(r1 - r0, c1 - c0)`` bool; the silhouette never reaches beyond the window."""


def movable_geom_groups(model: mujoco.MjModel, option: mujoco.MjvOption) -> tuple[int, ...] | None:
    """The shown geom groups that hold a geom of a non-world body (robot, objects), or None
    (draw everything shown) when a world-body geom shares one of them anyway."""
    shown = {g for g in range(len(option.geomgroup)) if option.geomgroup[g]}
    movable = {int(model.geom_group[i]) for i in range(model.ngeom) if model.geom_bodyid[i] != 0}
    world = {int(model.geom_group[i]) for i in range(model.ngeom) if model.geom_bodyid[i] == 0}
    groups = movable & shown
    return None if groups & world else tuple(sorted(groups))


class ScenePoser:
    """Places one object of ``scene`` at candidate poses in scratch copies of the scene's state
    and renders them with ``renderer``; ``scene.data`` is only read.

    Each placement starts from a fresh copy of the scene's positions and mocap targets (so the
    result does not depend on what was placed before), moves the object's free joint, and
    updates kinematics, cameras and lights. :attr:`data` is the scratch state of single
    placements; :meth:`place_each` keeps one further state per pose of a batch, so a renderer
    can draw them all before it waits for the pixels.

    Args:
        scene: the scene whose state is copied (its model, handles and data).
        renderer: a renderer of ``scene.model``.
    """

    def __init__(self, scene: Scene, renderer: SceneRenderer):
        if renderer.model is not scene.model:
            raise ValueError(
                "renderer draws another model than the scene's; allowed: a renderer of scene.model"
            )
        self.scene = scene
        self.renderer = renderer
        self.data = mujoco.MjData(scene.model)
        """The scratch state of :meth:`place` and :meth:`place_in_camera`."""
        self.silhouette_groups = movable_geom_groups(scene.model, renderer.option)
        """The geom groups drawn by ``silhouette(..., movable_only=True)`` (None: all shown)."""
        self._states: list[mujoco.MjData] = []
        self._cam_quat: tuple[bytes, np.ndarray] | None = None
        self._hull_points: dict[str, tuple[list[int], np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------------- placement
    def _handles(self, name: str) -> ObjectHandles:
        handles = self.scene.handles.get(name) if isinstance(name, str) else None
        if handles is None:
            raise ValueError(
                f"object {name!r} is not in this scene; allowed: {list(self.scene.handles)}"
            )
        return handles

    def geom_ids(self, name: str) -> list[int]:
        """The visual geoms of object ``name``; ValueError naming the scene's objects."""
        return list(self._handles(name).visual_geom_ids.values())

    def camera_quat(self, cam: CameraPose) -> np.ndarray:
        """``q_world_cam`` of ``cam``; the camera stays put for an episode (and a mode check
        asks once per perception), so the last one is kept."""
        key = cam.R_world_cam.tobytes()
        if self._cam_quat is None or self._cam_quat[0] != key:
            self._cam_quat = (key, matrix_to_quat(cam.R_world_cam))
        return self._cam_quat[1]

    def world_poses(
        self, cam: CameraPose, quats_cam: np.ndarray, translations_cam: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """World poses ``(N, 4), (N, 3)`` of camera-frame poses ``(N, 4), (N, 3)``:
        ``q_w = q_world_cam * q_cam``, ``t_w = R t + c``, in one product per batch."""
        q_world = _qmul(self.camera_quat(cam)[None], np.asarray(quats_cam))
        t_world = np.asarray(translations_cam) @ cam.R_world_cam.T + cam.t_world_cam
        return q_world, t_world

    def copy_scene(self, data: mujoco.MjData | None = None) -> mujoco.MjData:
        """Reset ``data`` (default :attr:`data`) and copy the scene's positions and mocap
        targets into it; returns it."""
        sc, d = self.scene, self.data if data is None else data
        mujoco.mj_resetData(sc.model, d)
        d.qpos[:] = sc.data.qpos
        d.mocap_pos[:] = sc.data.mocap_pos
        d.mocap_quat[:] = sc.data.mocap_quat
        return d

    def place(
        self,
        name: str,
        q_world: np.ndarray,
        t_world: np.ndarray,
        data: mujoco.MjData | None = None,
    ) -> mujoco.MjData:
        """The scene with ``name`` at the world pose (w-x-y-z, metres) in ``data`` (default
        :attr:`data`), kinematics, cameras and lights updated; returns that state."""
        h = self._handles(name)
        d = self.copy_scene(data)
        d.qpos[h.qpos_adr : h.qpos_adr + 3] = t_world
        d.qpos[h.qpos_adr + 3 : h.qpos_adr + 7] = q_world
        mujoco.mj_kinematics(self.scene.model, d)
        mujoco.mj_camlight(self.scene.model, d)
        return d

    def place_in_camera(
        self,
        name: str,
        q_cam: np.ndarray,
        t_cam: np.ndarray,
        cam: CameraPose,
        data: mujoco.MjData | None = None,
    ) -> mujoco.MjData:
        """:meth:`place` at the camera-frame pose ``(q_cam (4,), t_cam (3,))`` of ``cam``."""
        q_world = _qmul(self.camera_quat(cam), np.asarray(q_cam))
        return self.place(name, q_world, cam.R_world_cam @ t_cam + cam.t_world_cam, data)

    def place_each(
        self, name: str, q_world: np.ndarray, t_world: np.ndarray
    ) -> list[mujoco.MjData]:
        """One scratch state per world pose ``(N, 4), (N, 3)``, each the scene with ``name``
        at that pose (the states are reused by the next call)."""
        n = len(q_world)
        if len(t_world) != n:
            raise ValueError(f"{n} rotations but {len(t_world)} positions; allowed: as many")
        while len(self._states) < n:
            self._states.append(mujoco.MjData(self.scene.model))
        states = self._states[:n]
        for k, d in enumerate(states):
            self.place(name, q_world[k], t_world[k], d)
        return states

    @contextmanager
    def camera_at(self, pos: np.ndarray, quat: np.ndarray) -> Iterator[None]:
        """Inside the block the renderer's camera sits at MuJoCo ``(pos, quat)`` (its body
        frame) for every placement made there; afterwards the model's camera and the scene's
        camera and lights are as before."""
        model, cid = self.scene.model, self.renderer.camera_id
        saved = (model.cam_pos[cid].copy(), model.cam_quat[cid].copy())
        try:
            model.cam_pos[cid] = pos
            model.cam_quat[cid] = quat
            yield
        finally:
            model.cam_pos[cid], model.cam_quat[cid] = saved
            mujoco.mj_camlight(model, self.scene.data)

    # ------------------------------------------------------------------------- rendering
    def rgb(self, data: mujoco.MjData | None = None) -> np.ndarray:
        """``(H, W, 3)`` uint8 render of ``data`` (default :attr:`data`)."""
        return self.renderer.rgb(self.data if data is None else data)

    def segmentation(self, data: mujoco.MjData | None = None) -> np.ndarray:
        """``(H, W)`` int32 geom ids of ``data`` (default :attr:`data`), -1 for none."""
        return self.renderer.segmentation(self.data if data is None else data)

    def silhouette(
        self, name: str, data: mujoco.MjData | None = None, movable_only: bool = False
    ) -> np.ndarray:
        """``(H, W)`` bool: the visible pixels of ``name`` in ``data`` (default :attr:`data`).

        ``movable_only`` leaves out the world body's geoms (table, floor) when no movable
        geom shares their geom groups (:attr:`silhouette_groups`): an object resting on the
        table is never occluded by it, and the table is half the rasterisation.
        """
        groups = self.silhouette_groups if movable_only else None
        return self.renderer.silhouette(
            self.data if data is None else data, self.geom_ids(name), groups
        )

    def renders(
        self, name: str, q_world: np.ndarray, t_world: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The scene rendered with ``name`` at each world pose ``(N, 4), (N, 3)``: RGB
        ``(N, H, W, 3)`` uint8 and the object's silhouettes ``(N, H, W)`` bool."""
        geoms = self.geom_ids(name)
        images, masks = [], []
        for q, t in zip(q_world, t_world, strict=True):
            d = self.place(name, q, t)
            images.append(self.renderer.rgb(d))
            masks.append(self.renderer.silhouette(d, geoms))
        return np.stack(images), np.stack(masks)

    def photometric_check(
        self, image: np.ndarray, name: str, q_world: np.ndarray, t_world: np.ndarray
    ) -> ModeCheck:
        """The photometric mode check (:func:`~ambigrasp.perception.verify.photometric_check`)
        of ``name`` at each world pose against ``image`` and the renders' agreement with each
        other (the render-equivalence ambiguity test reads it)."""
        scores, similarity = photometric_check(image, *self.renders(name, q_world, t_world))
        return ModeCheck(scores, similarity)

    def windowed_silhouettes(
        self,
        name: str,
        q_world: np.ndarray,
        t_world: np.ndarray,
        margin_px: int,
        wanted: Sequence[int] | None = None,
        movable_only: bool = True,
    ) -> list[ModeSilhouette]:
        """The silhouette of ``name`` (``movable_only``, see :meth:`silhouette`) at each world
        pose, each drawn only in the window of the image that its bounding box projects to,
        grown by ``margin_px`` and clipped to the image (the whole image for a pose not in
        front of the camera). A pixel is drawn when its centre is covered, and every covered
        centre lies within the projected points' bounds, so the silhouettes are those of
        full-image renders (up to a pixel's edge rounding now and then).

        Args:
            wanted: the model geoms whose seen pixels the masks hold (default: all of
                ``name``'s visual geoms); they must belong to ``name``, whose projection
                bounds the window, e.g. the parts of a view-dependent feature.
            movable_only: draw only the geom groups of movable bodies (:meth:`silhouette`);
                False draws everything the renderer shows, so the world's geoms occlude too.
        """
        geoms, points, owner = self._object_points(name)
        ids = geoms if wanted is None else [int(g) for g in wanted]
        if not set(ids) <= set(geoms):
            raise ValueError(
                f"wanted geoms {sorted(set(ids) - set(geoms))} are not visual geoms of "
                f"{name!r}; allowed: a subset of {geoms}"
            )
        states = self.place_each(name, q_world, t_world)
        windows = self._projected_windows(states, geoms, points, owner, margin_px) if states else []
        groups = self.silhouette_groups if movable_only else None
        # One state per pose: the renderer draws them all before it waits for the pixels.
        masks = self.renderer.silhouette_windows(states, ids, windows, groups)
        return [ModeSilhouette(w, m) for w, m in zip(windows, masks, strict=True)]

    def _object_points(self, name: str) -> tuple[list[int], np.ndarray, np.ndarray]:
        """The visual geoms of ``name``, ``(P, 3)`` points in their frames whose convex hull
        holds each geom (a mesh's vertices, else its bounding box's corners) and ``(P,)``
        the index into the geoms of each point's geom (cached)."""
        if name not in self._hull_points:
            model = self.scene.model
            geoms = self.geom_ids(name)
            signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
            points, owner = [], []
            for i, g in enumerate(geoms):
                mesh = int(model.geom_dataid[g])
                if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and mesh >= 0:
                    a = int(model.mesh_vertadr[mesh])
                    pts = np.asarray(model.mesh_vert[a : a + model.mesh_vertnum[mesh]], float)
                else:
                    aabb = np.asarray(model.geom_aabb[g], dtype=np.float64)
                    pts = aabb[:3] + signs * aabb[3:]
                points.append(pts)
                owner.append(np.full(len(pts), i))
            self._hull_points[name] = (geoms, np.concatenate(points), np.concatenate(owner))
        return self._hull_points[name]

    def _projected_windows(
        self,
        states: Sequence[mujoco.MjData],
        geoms: list[int],
        points: np.ndarray,
        owner: np.ndarray,
        margin_px: int,
    ) -> list[tuple[int, int, int, int]]:
        """Per state, the image window ``(r0, c0, r1, c1)`` that holds the projection of its
        geoms ``geoms`` (``points`` of geom ``owner`` in its frame), grown by ``margin_px``
        and clipped to the image; the whole image when a point is not in front of the
        camera."""
        renderer = self.renderer
        h, w = renderer.height, renderer.width
        n = len(states)
        R = np.array([d.geom_xmat[geoms] for d in states]).reshape(n, -1, 3, 3)[:, owner]
        t = np.array([d.geom_xpos[geoms] for d in states])[:, owner]
        world = t + np.einsum("npij,pj->npi", R, points)
        # The camera is the world's: the poses move the object only.
        p_cam = renderer.camera_pose(states[0]).world_to_cam(world)
        front = np.all(p_cam[..., 2] > 1e-6, axis=1)
        p_cam[~front] = (0.0, 0.0, 1.0)
        uv = project(renderer.K, p_cam)
        lo = np.floor(uv.min(axis=1)).astype(int) - margin_px
        hi = np.ceil(uv.max(axis=1)).astype(int) + 1 + margin_px
        out = []
        for k in range(n):
            if not front[k]:
                out.append((0, 0, h, w))
                continue
            (c0, r0), (c1, r1) = lo[k].tolist(), hi[k].tolist()
            out.append(
                (min(max(r0, 0), h), min(max(c0, 0), w), min(max(r1, 0), h), min(max(c1, 0), w))
            )
        return out

    # ---------------------------------------------------------------------- refinement
    def refine(self, image: np.ndarray, cam: CameraPose, name: str, pose_set: PoseSet) -> PoseSet:
        """The camera-frame ``pose_set`` with its robust pose refined by render-and-compare
        (:func:`~ambigrasp.perception.refine.refine_pose`): the photometric agreement of
        ``image`` with the whole scene rendered at each candidate pose, over the box around
        the starting pose's silhouette grown by ``perception.refine.REFINE_MARGIN_PX``.
        A starting pose out of view is returned as it is (nothing to compare)."""
        self.place_in_camera(name, pose_set.rotation, pose_set.translation_m, cam)
        start = self.silhouette(name)
        if not start.any():
            return pose_set
        region = box_region(start[None], REFINE_MARGIN_PX)

        def score(q: np.ndarray, t: np.ndarray) -> float:
            return appearance_agreement(
                image, self.rgb(self.place_in_camera(name, q, t, cam)), region
            )

        out = refine_pose(score, pose_set.rotation, pose_set.translation_m)
        return pose_set.refined(out.rotation, out.translation_m)
