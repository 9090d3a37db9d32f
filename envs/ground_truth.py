"""Per-view ground truth of pose ambiguity, computed from model info plus rendering.

The paper labelled ambiguous views by hand; here they follow from the object's symmetries
and from what the camera sees:

* objects without view-dependent features (cube, box, cylinder, the T-LESS-like parts, the
  control object): every listed visual symmetry gives an identical image, so the view is
  ambiguous exactly when the object has a symmetry;
* objects with a feature (the cup's handle, the marked cylinder's mark): if the feature is
  visible in the segmentation render the pose is unique; otherwise every shape symmetry that
  keeps the feature hidden gives the same image (an arc for the cup, the whole turn and the
  flip for the marked cylinder) — found by rendering each candidate. The candidates are drawn
  in scratch copies of the scene's state (:class:`~ambigrasp.envs.scene_poser.ScenePoser`),
  each only in the window its bounding box projects to, side by side in the offscreen buffer
  with one read-back for all of them; the current view is counted on a full render.

Rotations are object -> world, quaternions w-x-y-z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ambigrasp.envs.objects import ObjectModel
from ambigrasp.envs.rendering import SceneRenderer
from ambigrasp.envs.scene import Scene
from ambigrasp.envs.scene_poser import ScenePoser
from ambigrasp.perception.data import FEATURE_MIN_PIXELS
from ambigrasp.perception.rotations import matrix_to_quat, quat_to_matrix, to_upper_hemisphere

CANDIDATE_STEP_RAD = np.deg2rad(10.0)  # discretisation of continuous shape symmetries
CANDIDATE_MARGIN_PX = 2
"""Pixels drawn around a candidate's projected bounding box: every pixel the object covers
lies within the box, and one pixel more guards the narrowed projection's rounding."""
CANDIDATE_BATCH = 16
"""Candidates drawn per read-back, each in its own scratch state (~0.7 MB resident each): about
what the offscreen buffer holds of their windows, so the marked cylinder's 71 cost 5 waits and
16 states rather than 1 wait and 71 states."""


@dataclass(frozen=True)
class ViewGroundTruth:
    """Ground truth of one object's ambiguity in one view.

    Attributes:
        ambiguous: whether more than one pose gives this image.
        equivalent_quats: (E, 4) world-frame rotations giving the same image (first = true).
        axis: (3,) world-frame ambiguity axis, unit; NaN when the set has no single axis
            (unambiguous views, or several symmetry axes as for the cube and box).
        feature_pixels: visible pixels of the view-dependent feature parts (-1: none exist).
    """

    ambiguous: bool
    equivalent_quats: np.ndarray
    axis: np.ndarray
    feature_pixels: int


def _rotation_axis(R: np.ndarray) -> np.ndarray | None:
    """Unit rotation axis of R, None for the identity."""
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    n = np.linalg.norm(w)
    angle = np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    if angle < 1e-6:
        return None
    if n < 1e-6:  # half turn: axis from the symmetric part R + I
        M = R + np.eye(3)
        col = M[:, int(np.argmax(np.linalg.norm(M, axis=0)))]
        return col / np.linalg.norm(col)
    return w / n


def common_axis(rotations: list[np.ndarray], tol_rad: float = 1e-3) -> np.ndarray | None:
    """The rotation axis shared by every non-identity rotation, or None if there is none."""
    axis = None
    for R in rotations:
        a = _rotation_axis(R)
        if a is None:
            continue
        if axis is None:
            axis = a
        elif abs(float(a @ axis)) < np.cos(tol_rad):
            return None
    return axis


def feature_geom_ids(scene: Scene, name: str) -> list[int]:
    obj = scene.objects[name]
    handles = scene.handles[name]
    return [handles.visual_geom_ids[p] for p in obj.feature_parts]


def count_feature_pixels(
    scene: Scene, renderer: SceneRenderer, name: str, seg: np.ndarray | None = None
) -> int:
    """Visible pixels of ``name``'s feature parts in the current state (-1 if it has none).
    ``seg``: the renderer's segmentation of that state when the caller has it already (else
    one is rendered)."""
    ids = feature_geom_ids(scene, name)
    if not ids:
        return -1
    if seg is None:
        seg = renderer.segmentation(scene.data)
    return int(np.isin(seg, ids).sum())


def view_ground_truth(
    scene: Scene, renderer: SceneRenderer, name: str, poser: ScenePoser | None = None
) -> ViewGroundTruth:
    """Compute the ambiguity ground truth of object ``name`` in the renderer's current view.

    ``scene.data`` is only read. ``poser``: a :class:`ScenePoser` of ``scene`` and
    ``renderer`` whose scratch states draw the candidates (a caller that asks every episode
    keeps one; default: a new one per call).
    """
    obj: ObjectModel = scene.objects[name]
    pos, quat = scene.object_pose(name)
    R = np.asarray(quat_to_matrix(quat))
    if not obj.feature_parts:
        syms = obj.symmetry_transforms(max_step_rad=CANDIDATE_STEP_RAD)
        rots = [S[:3, :3] for S in syms]
        eq = matrix_to_quat(R @ np.stack(rots))
        axis_obj = obj.continuous_axes[0] if obj.continuous_axes else common_axis(rots)
        axis = R @ axis_obj if axis_obj is not None and len(rots) > 1 else np.full(3, np.nan)
        return ViewGroundTruth(len(rots) > 1, to_upper_hemisphere(eq), axis, -1)

    visible = count_feature_pixels(scene, renderer, name)
    if visible >= FEATURE_MIN_PIXELS:
        return ViewGroundTruth(False, to_upper_hemisphere(quat[None]), np.full(3, np.nan), visible)

    kept = [np.eye(3)]
    candidates = obj.symmetry_transforms(max_step_rad=CANDIDATE_STEP_RAD, shape=True)[1:]
    if candidates:
        if poser is None:
            poser = ScenePoser(scene, renderer)
        elif poser.scene is not scene or poser.renderer is not renderer:
            raise ValueError(
                "poser is of another scene or renderer; allowed: ScenePoser(scene, renderer)"
            )
        S_c = np.stack(candidates)
        q_c = matrix_to_quat(R @ S_c[:, :3, :3])
        # The shape symmetry keeps the body's surface in place; the origin moves by R t.
        t_c = pos + S_c[:, :3, 3] @ R.T
        ids = feature_geom_ids(scene, name)
        for a in range(0, len(candidates), CANDIDATE_BATCH):
            b = a + CANDIDATE_BATCH
            masks = poser.windowed_silhouettes(
                name, q_c[a:b], t_c[a:b], CANDIDATE_MARGIN_PX, ids, movable_only=False
            )
            kept += [
                S[:3, :3]
                for S, m in zip(candidates[a:b], masks, strict=True)
                if int(m.mask.sum()) < FEATURE_MIN_PIXELS
            ]
    eq = matrix_to_quat(R @ np.stack(kept))
    axis_obj = obj.shape_continuous_axes[0] if obj.shape_continuous_axes else common_axis(kept)
    ambiguous = len(kept) > 1
    axis = R @ axis_obj if (ambiguous and axis_obj is not None) else np.full(3, np.nan)
    return ViewGroundTruth(ambiguous, to_upper_hemisphere(eq), axis, visible)
