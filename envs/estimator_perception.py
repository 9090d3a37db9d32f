"""``single``/``multi`` perception: the trained estimator on the rendered image (Algorithm 1).

The best mode of an ambiguous detection is chosen as the paper does (its supplement: SSD-6D's
``verify_6D_poses``): every mode is rendered with the simulator's renderer at the estimated
pose, and the mode whose rendered edges agree best with the observed image wins
(:class:`ambigrasp.perception.verify.ContourVerifier`, the silhouette form of
:func:`~ambigrasp.perception.verify.edge_score`). Perception never reads the true pose.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import mujoco
import numpy as np

from ambigrasp.envs.camera import CameraPose, project
from ambigrasp.envs.objects import ObjectModel, load_object
from ambigrasp.envs.planner import REST_TILT_TOLERANCE_RAD, rest_tilt_rad
from ambigrasp.perception.model import MODE_CHECKS
from ambigrasp.perception.poseset import ModeCheck, ModeScorer, PoseSet
from ambigrasp.perception.refine import REFINE_MARGIN_PX, refine_pose
from ambigrasp.perception.rotations import _qmul, matrix_to_quat, quat_to_matrix
from ambigrasp.perception.verify import (
    ContourVerifier,
    appearance_agreement,
    box_region,
    photometric_check,
)

if TYPE_CHECKING:
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.envs.perception_modes import PerceptionConfig
    from ambigrasp.perception.inference import RawDetection

DEFAULT_MIN_SCORE = 0.1
"""Lowest detection confidence the env's perception accepts for its single target."""

CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "assets" / "checkpoints"
SHIPPED = {"single": "single", "multi": "multi"}

SILHOUETTE_MARGIN_PX = 5
"""Pixels drawn around a candidate's projected bounding box (the mode check's silhouette
window): the contour check reads the silhouette's box grown by ContourVerifier's 3 px
margin, the observed gradients there need one more pixel, and one guards the rounding."""

DetectFn = Callable[[np.ndarray, np.ndarray], "list[RawDetection]"]
"""``(image (H, W, 3) uint8, K (3, 3)) -> detections``, most confident first: what
:meth:`EstimatorPerceiver.detect` returns, from another place (a batched detection service)."""


class ModeSilhouette(NamedTuple):
    """One candidate pose's silhouette, drawn in a window of the perception image."""

    window: tuple[int, int, int, int]
    """``(r0, c0, r1, c1)``: rows ``r0:r1`` and columns ``c0:c1`` of the image."""
    mask: np.ndarray
    """``(r1 - r0, c1 - c0)`` bool; the silhouette never reaches beyond the window."""


def shipped_checkpoint(kind: str) -> Path | None:
    """Stem of the shipped ``single`` or ``multi`` checkpoint, or None if it is not installed."""
    if kind not in SHIPPED:
        raise ValueError(f"kind must be one of {list(SHIPPED)}, got {kind!r}")
    stem = CHECKPOINT_DIR / SHIPPED[kind]
    return stem if stem.with_suffix(".safetensors").exists() else None


def support_vertices(name: str) -> np.ndarray:
    """``(V, 3)`` object-frame vertices of the convex hull of ``name``'s collision parts: what
    the object rests on (read-only, cached)."""
    import trimesh

    if name not in _SUPPORT_CACHE:
        parts = [trimesh.load(p, force="mesh") for p in load_object(name).collision_meshes]
        meshes = [m for m in parts if isinstance(m, trimesh.Trimesh)]
        if len(meshes) != len(parts):
            raise ValueError(f"{name}: a collision part is not a single mesh")
        verts = np.concatenate([np.asarray(m.vertices, dtype=np.float64) for m in meshes])
        hull = np.array(trimesh.convex.convex_hull(verts).vertices, dtype=np.float64)
        hull.setflags(write=False)
        _SUPPORT_CACHE[name] = hull
    return _SUPPORT_CACHE[name]


_SUPPORT_CACHE: dict[str, np.ndarray] = {}


def place_on_support(
    ps: PoseSet,
    obj: ObjectModel,
    support_z: float,
    camera_center: np.ndarray,
    max_tilt_rad: float = REST_TILT_TOLERANCE_RAD,
) -> PoseSet:
    """The world-frame ``ps`` with each position (hypotheses, modes, robust pose) whose
    rotation could rest on the table moved along its camera ray to where the object, at that
    rotation, rests on the plane ``z = support_z``: its lowest hull vertex touches the plane.

    The image fixes the ray through the object's centre well; the depth along it is the
    network's least accurate output, and the scene's geometry fixes it instead for an object
    lying on the table. The geometry is only as right as the rotation, so poses tilted more
    than ``max_tilt_rad`` from every stable pose of ``obj``
    (:func:`~ambigrasp.envs.planner.rest_tilt_rad`), which the object cannot rest in, keep
    the network's depth, as do rays that do not point down to the plane.

    Args:
        ps: a world-frame pose set.
        obj: the detected object's model (its collision hull and stable poses).
        support_z: world height of the supporting plane, metres.
        camera_center: ``(3,)`` camera position in the world frame.
        max_tilt_rad: the largest tilt from a stable pose that is still placed.
    """
    c = np.asarray(camera_center, dtype=np.float64)
    vertices = support_vertices(obj.name)

    def snap(quats: np.ndarray, positions: np.ndarray) -> np.ndarray:
        R = quat_to_matrix(quats)
        lowest = np.min(R[:, 2, :] @ vertices.T, axis=1)  # (N,)
        ray = positions - c
        scale = np.divide(
            support_z - lowest - c[2], ray[:, 2], out=np.ones(len(ray)), where=ray[:, 2] < -1e-9
        )
        ok = (scale > 0) & (rest_tilt_rad(obj, R) <= max_tilt_rad)
        return np.where(ok[:, None], c + np.where(ok, scale, 1.0)[:, None] * ray, positions)

    # One pass over every rotation: the hypotheses, the modes and (unless it is its best
    # mode, Algorithm 1's usual case, which is then placed once, not twice) the robust pose.
    m, k = len(ps.hypotheses), len(ps.modes)
    robust_is_mode = np.array_equal(ps.translation_m, ps.mode_translations_m[ps.best_mode])
    quats = [ps.hypotheses, ps.modes] + ([] if robust_is_mode else [ps.rotation[None]])
    positions = [ps.translations_m, ps.mode_translations_m]
    if not robust_is_mode:
        positions.append(ps.translation_m[None])
    placed = snap(np.concatenate(quats), np.concatenate(positions))
    modes = placed[m : m + k]
    return dataclasses.replace(
        ps,
        translations_m=placed[:m],
        mode_translations_m=modes,
        translation_m=modes[ps.best_mode].copy() if robust_is_mode else placed[m + k],
    )


def movable_geom_groups(model: mujoco.MjModel, option: mujoco.MjvOption) -> tuple[int, ...] | None:
    """The shown geom groups that hold a geom of a non-world body (robot, objects), or None
    (draw everything shown) when a world-body geom shares one of them anyway."""
    shown = {g for g in range(len(option.geomgroup)) if option.geomgroup[g]}
    movable = {int(model.geom_group[i]) for i in range(model.ngeom) if model.geom_bodyid[i] != 0}
    world = {int(model.geom_group[i]) for i in range(model.ngeom) if model.geom_bodyid[i] == 0}
    groups = movable & shown
    return None if groups & world else tuple(sorted(groups))


class EstimatorPerceiver:
    """Runs a checkpointed estimator on an env's perception image and picks the target.

    Args:
        estimator: a loaded :class:`ambigrasp.perception.inference.Estimator`.
        env: the env whose scene renders the candidate modes.
        verify_modes: choose the best mode by the edge score against renders (else by weight).
        max_verified_modes: render and score at most this many (heaviest) modes per detection.
        mode_check: ``"contour"`` (the paper's silhouette check, one segmentation render per
            mode) or ``"photometric"`` (an RGB and a segmentation render per mode, compared
            with the camera image and with each other, which the render-equivalence ambiguity
            test reads); default: the estimator config's ``mode_check``.
        refine: refine the chosen pose by render-and-compare (:meth:`refine_pose`, ~90 RGB
            renders, ~0.2 s per perception).
        checkpoint: the path the estimator was loaded from (:meth:`from_mode` sets it), which
            lets a detection service in another process load the same networks
            (:func:`~ambigrasp.envs.batched_perception.detector_spec`).
        min_score: the env's scene always holds the object to grasp, so when no detection
            reaches the estimator's ``score_threshold`` the most confident one down to this
            score is taken (objects in unusual poses, e.g. a cylinder on its side, score
            lower); at most the estimator's threshold. The top detection is the same either
            way whenever one passes the estimator's threshold.
    """

    def __init__(
        self,
        estimator: Any,
        env: GraspEnv,
        verify_modes: bool = True,
        max_verified_modes: int = 4,
        min_score: float = DEFAULT_MIN_SCORE,
        mode_check: str | None = None,
        refine: bool = False,
        checkpoint: str | None = None,
    ):
        if not isinstance(refine, bool):
            raise ValueError(f"refine must be True or False, got {refine!r}")
        self.refine = refine
        mode_check = estimator.config.mode_check if mode_check is None else mode_check
        if mode_check not in MODE_CHECKS:
            raise ValueError(f"mode_check={mode_check!r}; allowed: {list(MODE_CHECKS)}")
        if not isinstance(max_verified_modes, int) or max_verified_modes < 1:
            raise ValueError(f"max_verified_modes must be an int >= 1, got {max_verified_modes!r}")
        if not (0.0 < min_score <= 1.0):
            raise ValueError(f"min_score must be in (0, 1], got {min_score!r}")
        threshold = estimator.config.score_threshold
        self._detector = (
            estimator.replace(score_threshold=min_score) if min_score < threshold else estimator
        )
        if mode_check != estimator.config.mode_check:
            # An explicit override brings its own test: the render test needs the photometric
            # check's renders, and the contour check goes with the paper's PCA test.
            changes: dict[str, Any] = {
                "mode_check": mode_check,
                "ambiguity_test": "render" if mode_check == "photometric" else "pca",
            }
            estimator = estimator.replace(**changes)
            self._detector = self._detector.replace(**changes)
        self.mode_check = mode_check
        self.estimator = estimator
        self.env = env
        self.verify_modes = verify_modes
        self.max_verified_modes = max_verified_modes
        self.checkpoint = checkpoint
        self._detect_fn: DetectFn | None = None
        self._scratch = mujoco.MjData(env.scene.model)
        self._silhouette_groups = movable_geom_groups(env.scene.model, env.renderer.option)
        self._hull_points: dict[str, tuple[list[int], np.ndarray, np.ndarray]] = {}
        self._mode_datas: list[mujoco.MjData] = []  # one state per verified mode
        self._cam_quat: tuple[bytes, np.ndarray] | None = None
        missing = [n for n in env.class_names if n not in estimator.class_names]
        if missing:
            raise ValueError(f"the estimator does not know the env's objects {missing}")
        if estimator.config.image_size != env.image_size:
            raise ValueError(
                f"image_size={env.image_size} differs from the estimator's input size "
                f"{estimator.config.image_size} px; allowed: image_size="
                f"{estimator.config.image_size} with this checkpoint"
            )

    @classmethod
    def from_config(cls, config: PerceptionConfig, env: GraspEnv) -> EstimatorPerceiver:
        """The perceiver of an env's :class:`~.perception_modes.PerceptionConfig`."""
        return cls.from_mode(
            config.mode,
            config.checkpoint,
            env,
            config.mode_check,
            config.refine_pose,
            device=config.device,
        )

    @classmethod
    def from_mode(
        cls,
        mode: str,
        checkpoint: str | None,
        env: GraspEnv,
        mode_check: str | None = None,
        refine: bool = False,
        device: str = "cpu",
    ) -> EstimatorPerceiver:
        """The perceiver of ``mode`` with ``checkpoint`` (None: the shipped one), its
        estimator's networks on ``device`` (``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"auto"``)."""
        from ambigrasp.perception.checkpoint import load_estimator

        if checkpoint is None:
            stem = shipped_checkpoint(mode)
            if stem is None:
                raise ValueError(
                    f"perception={mode!r} needs an estimator checkpoint, and the shipped one "
                    f"({CHECKPOINT_DIR / SHIPPED[mode]}.safetensors) is not installed; pass "
                    "checkpoint=PATH (see `ambigrasp train-estimator`)"
                )
            checkpoint = str(stem)
        est = load_estimator(checkpoint, device=device)
        if mode == "single" and est.num_hypotheses != 1:
            raise ValueError(
                f"perception='single' needs an M = 1 checkpoint; {checkpoint} has M = {est.num_hypotheses}"
            )
        if mode == "multi" and est.num_hypotheses < 2:
            raise ValueError(
                f"perception='multi' needs an M >= 2 checkpoint; {checkpoint} has M = 1"
            )
        return cls(est, env, mode_check=mode_check, refine=refine, checkpoint=checkpoint)

    def perceive(
        self,
        image: np.ndarray,
        K: np.ndarray,
        cam: CameraPose,
        target: str,
        support_z: float | None = None,
    ) -> PoseSet | None:
        """World-frame pose set of the most confident detection (None: nothing detected).

        Only that detection goes through Algorithm 1's analysis and the render-based mode
        check: the env has one object to grasp, and the rest would be work thrown away.
        With ``support_z`` (the table top's height, for an object known to rest on it) the
        positions are placed on that plane (:func:`place_on_support`).
        """
        dets = self.detect(image, K)
        if not dets:
            return None
        d = max(dets, key=lambda det: det.score)
        name = self.estimator.class_names[d.class_id]
        scorer = self._mode_scorer(image, cam, name) if self.verify_modes else None
        ps = self.estimator.analyze(d, K, scorer)
        if self.refine and name in self.env.scene.objects:
            ps = self.refine_pose(image, cam, name, ps)
        ps = ps.transformed(cam.T_world_cam)
        if support_z is None:
            return ps
        return place_on_support(ps, load_object(name), support_z, cam.t_world_cam)

    @property
    def detector(self) -> Any:
        """The estimator that detects (the analysis estimator with the lower ``min_score``)."""
        return self._detector

    def detect(self, image: np.ndarray, K: np.ndarray) -> list[RawDetection]:
        """The most confident detection of ``image`` with its M hypotheses (an empty list:
        nothing detected); only it is perceived, so no hypotheses are computed for the rest.
        Through the attached detection service if there is one (:meth:`attach_detection`),
        else by this perceiver's own networks."""
        if self._detect_fn is not None:
            return self._detect_fn(image, K)
        return self._detector.detect(image, K, per_image=1)[0]

    def attach_detection(self, detect: DetectFn | None) -> None:
        """Detect through ``detect`` (e.g. a client of a service that batches the networks'
        forward pass across vectorised envs) instead of this perceiver's own networks; None
        goes back to them. ``detect`` must give what :meth:`detect` gives locally: the same
        networks and :attr:`detector` config (:mod:`~ambigrasp.envs.batched_perception`
        checks both)."""
        if detect is not None and not callable(detect):
            raise ValueError(f"detect must be callable or None, got {detect!r}")
        self._detect_fn = detect

    def _mode_scorer(self, image: np.ndarray, cam: CameraPose, name: str) -> ModeScorer | None:
        if name not in self.env.scene.objects:
            return None  # the detected class is not in this scene: fall back to mode weights

        if self.mode_check == "photometric":

            def check(mode_quats: np.ndarray, mode_translations: np.ndarray) -> ModeCheck:
                return self.photometric_scores(image, cam, name, mode_quats, mode_translations)

            return check

        def score(mode_quats: np.ndarray, mode_translations: np.ndarray) -> np.ndarray:
            return self.render_scores(image, cam, name, mode_quats, mode_translations)

        return score

    def _place_modes(
        self, cam: CameraPose, quats_cam: np.ndarray, translations_cam: np.ndarray
    ) -> tuple[int, np.ndarray, np.ndarray]:
        """Copy the scene into the scratch data; :meth:`_mode_poses`."""
        self._copy_scene()
        return self._mode_poses(cam, quats_cam, translations_cam)

    def _mode_poses(
        self, cam: CameraPose, quats_cam: np.ndarray, translations_cam: np.ndarray
    ) -> tuple[int, np.ndarray, np.ndarray]:
        """The world poses of the first ``max_verified_modes`` modes (``q_w = q_world_cam *
        q_cam``, ``t_w = R t + c``) and their number."""
        n = min(len(quats_cam), self.max_verified_modes)
        q_world = _qmul(self._camera_quat(cam)[None], np.asarray(quats_cam[:n]))
        t_world = np.asarray(translations_cam[:n]) @ cam.R_world_cam.T + cam.t_world_cam
        return n, q_world, t_world

    def _camera_quat(self, cam: CameraPose) -> np.ndarray:
        """``q_world_cam`` of ``cam``; the camera stays put for an episode (and the mode
        check asks once per perception), so the last one is kept."""
        key = cam.R_world_cam.tobytes()
        if self._cam_quat is None or self._cam_quat[0] != key:
            self._cam_quat = (key, matrix_to_quat(cam.R_world_cam))
        return self._cam_quat[1]

    def _copy_scene(self, data: mujoco.MjData | None = None) -> None:
        """Copy the env's scene state into ``data`` (default: the scratch data)."""
        sc, d = self.env.scene, self._scratch if data is None else data
        mujoco.mj_resetData(sc.model, d)
        d.qpos[:] = sc.data.qpos
        d.mocap_pos[:] = sc.data.mocap_pos
        d.mocap_quat[:] = sc.data.mocap_quat

    def _move(
        self,
        name: str,
        q_world: np.ndarray,
        t_world: np.ndarray,
        data: mujoco.MjData | None = None,
    ) -> None:
        """Put ``name`` at the world pose in ``data`` (default: the scratch data) and update
        its kinematics and cameras."""
        sc, d = self.env.scene, self._scratch if data is None else data
        h = sc.handles[name]
        d.qpos[h.qpos_adr : h.qpos_adr + 3] = t_world
        d.qpos[h.qpos_adr + 3 : h.qpos_adr + 7] = q_world
        mujoco.mj_kinematics(sc.model, d)
        mujoco.mj_camlight(sc.model, d)

    def refine_pose(
        self, image: np.ndarray, cam: CameraPose, name: str, pose_set: PoseSet
    ) -> PoseSet:
        """The camera-frame ``pose_set`` with its robust pose refined by render-and-compare
        (:func:`~ambigrasp.perception.refine.refine_pose`): the photometric agreement of
        ``image`` with the whole scene rendered at each candidate pose, over the box around
        the starting silhouette grown by ``REFINE_MARGIN_PX`` (as the evaluation does)."""
        self._copy_scene()
        geoms = list(self.env.scene.handles[name].visual_geom_ids.values())
        q_world_cam = matrix_to_quat(cam.R_world_cam)

        def place(q: np.ndarray, t: np.ndarray) -> None:
            self._move(name, _qmul(q_world_cam, q), cam.R_world_cam @ t + cam.t_world_cam)

        place(pose_set.rotation, pose_set.translation_m)
        start = self.env.renderer.silhouette(self._scratch, geoms)
        if not start.any():
            return pose_set
        region = box_region(start[None], REFINE_MARGIN_PX)

        def score(q: np.ndarray, t: np.ndarray) -> float:
            place(q, t)
            return appearance_agreement(image, self.env.renderer.rgb(self._scratch), region)

        out = refine_pose(score, pose_set.rotation, pose_set.translation_m)
        return pose_set.refined(out.rotation, out.translation_m)

    def photometric_scores(
        self,
        image: np.ndarray,
        cam: CameraPose,
        name: str,
        quats_cam: np.ndarray,
        translations_cam: np.ndarray,
    ) -> ModeCheck:
        """The photometric mode check: the whole scene rendered (RGB) with ``name`` at each of
        the ``max_verified_modes`` first modes, plus its silhouette, scored against ``image``
        and against each other (:func:`~ambigrasp.perception.verify.photometric_check`). The
        other modes score -1 and have NaN similarity, so they are never chosen nor called
        equivalent."""
        n, q_world, t_world = self._place_modes(cam, quats_cam, translations_cam)
        geoms = list(self.env.scene.handles[name].visual_geom_ids.values())
        renders, masks = [], []
        for k in range(n):
            self._move(name, q_world[k], t_world[k])
            renders.append(self.env.renderer.rgb(self._scratch))
            masks.append(self.env.renderer.silhouette(self._scratch, geoms))
        scores = np.full(len(quats_cam), -1.0)
        similarity = np.full((len(quats_cam), len(quats_cam)), np.nan)
        s, sim = photometric_check(image, np.stack(renders), np.stack(masks))
        scores[:n] = s
        similarity[:n, :n] = sim
        return ModeCheck(scores, similarity)

    def render_scores(
        self,
        image: np.ndarray,
        cam: CameraPose,
        name: str,
        quats_cam: np.ndarray,
        translations_cam: np.ndarray,
    ) -> np.ndarray:
        """Edge agreement between ``image`` and renders of ``name`` at each camera-frame pose.

        The paper's contour check: only the rendered silhouette's contour is compared with the
        observed gradients, so one segmentation render per mode suffices (its binary mask is
        the rendered image). The world body's geoms (table, floor) are not drawn when no
        movable geom shares their geom groups: the object rests on the table, which never
        occludes it, and leaving it out halves the render. Only the ``max_verified_modes``
        first modes -- Algorithm 1 orders them heaviest first -- are rendered; the rest score
        -1 and are never chosen over them. Each silhouette is drawn in a window around the
        pose's projected bounding box and scored there (:meth:`mode_silhouettes`,
        :meth:`contour_scores`): the scores are those of full-image renders.
        """
        silhouettes = self.mode_silhouettes(cam, name, quats_cam, translations_cam)
        return self.contour_scores(image, silhouettes, len(quats_cam))

    def mode_silhouettes(
        self,
        cam: CameraPose,
        name: str,
        quats_cam: np.ndarray,
        translations_cam: np.ndarray,
    ) -> list[ModeSilhouette]:
        """The mode check's renders: the silhouette of ``name`` (its visible pixels, drawn
        without the table when it never occludes, see :meth:`render_scores`) at each of the
        first ``max_verified_modes`` camera-frame poses, each in the window of the image
        that its bounding box projects to, grown by :data:`SILHOUETTE_MARGIN_PX`."""
        n, q_world, t_world = self._mode_poses(cam, quats_cam, translations_cam)
        geoms, points, owner = self._object_points(name)
        while len(self._mode_datas) < n:
            self._mode_datas.append(mujoco.MjData(self.env.scene.model))
        datas = self._mode_datas[:n]
        for k, d in enumerate(datas):
            self._copy_scene(d)
            self._move(name, q_world[k], t_world[k], d)
        windows = self._projected_windows(datas, geoms, points, owner) if n else []
        # One state per mode: the renderer draws them all before it waits for the pixels.
        masks = self.env.renderer.silhouette_windows(datas, geoms, windows, self._silhouette_groups)
        return [ModeSilhouette(w, m) for w, m in zip(windows, masks, strict=True)]

    def contour_scores(
        self, image: np.ndarray, silhouettes: Sequence[ModeSilhouette], num_modes: int
    ) -> np.ndarray:
        """``(num_modes,)`` contour check scores of ``silhouettes`` (the first modes) against
        ``image``; -1 for the modes not rendered.

        :class:`~ambigrasp.perception.verify.ContourVerifier` works on the part of the image
        that the windows cover: every silhouette lies inside its window, at least
        :data:`SILHOUETTE_MARGIN_PX` from its edges (or at the image's), so the pixels it reads
        and their gradients are those of the full image and the scores are the same.
        """
        scores = np.full(num_modes, -1.0)
        drawn = [s for s in silhouettes if s.mask.any()]
        scores[: len(silhouettes)] = 0.0  # an empty silhouette has no contour to agree
        if not drawn:
            return scores
        h, w = image.shape[:2]
        r0 = min(s.window[0] for s in drawn)
        c0 = min(s.window[1] for s in drawn)
        r1 = max(s.window[2] for s in drawn)
        c1 = max(s.window[3] for s in drawn)
        # ContourVerifier needs 3 x 3 pixels; more context never changes a score.
        r0, r1 = _at_least(r0, r1, 3, h)
        c0, c1 = _at_least(c0, c1, 3, w)
        verifier = ContourVerifier(np.ascontiguousarray(image[r0:r1, c0:c1]))
        region = np.zeros((r1 - r0, c1 - c0), dtype=bool)
        for k, s in enumerate(silhouettes):
            if not s.mask.any():
                continue
            wr0, wc0, wr1, wc1 = s.window
            region[:] = False
            region[wr0 - r0 : wr1 - r0, wc0 - c0 : wc1 - c0] = s.mask
            scores[k] = verifier.score(region)
        return scores

    def _object_points(self, name: str) -> tuple[list[int], np.ndarray, np.ndarray]:
        """The visual geoms of ``name``, ``(P, 3)`` points in their frames whose convex hull
        holds each geom (a mesh's vertices, else its bounding box's corners) and ``(P,)``
        the index into the geoms of each point's geom (cached)."""
        if name not in self._hull_points:
            model = self.env.scene.model
            geoms = list(self.env.scene.handles[name].visual_geom_ids.values())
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
        datas: Sequence[mujoco.MjData],
        geoms: list[int],
        points: np.ndarray,
        owner: np.ndarray,
    ) -> list[tuple[int, int, int, int]]:
        """Per state in ``datas``, the image window ``(r0, c0, r1, c1)`` that holds the
        projection of its geoms ``geoms`` (``points`` of geom ``owner`` in its frame), grown
        by :data:`SILHOUETTE_MARGIN_PX` and clipped to the image; the whole image when a point
        is not in front of the camera. A pixel is drawn when its centre is covered, and every
        covered centre lies within the projected points' bounds."""
        renderer = self.env.renderer
        h, w = renderer.height, renderer.width
        n = len(datas)
        R = np.array([d.geom_xmat[geoms] for d in datas]).reshape(n, -1, 3, 3)[:, owner]
        t = np.array([d.geom_xpos[geoms] for d in datas])[:, owner]
        world = t + np.einsum("npij,pj->npi", R, points)
        # The camera is the world's: the modes move the object only.
        p_cam = renderer.camera_pose(datas[0]).world_to_cam(world)
        front = np.all(p_cam[..., 2] > 1e-6, axis=1)
        p_cam[~front] = (0.0, 0.0, 1.0)
        uv = project(renderer.K, p_cam)
        lo = np.floor(uv.min(axis=1)).astype(int) - SILHOUETTE_MARGIN_PX
        hi = np.ceil(uv.max(axis=1)).astype(int) + 1 + SILHOUETTE_MARGIN_PX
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

    def close(self) -> None:
        """Nothing to release: the renderer belongs to the env."""


def _at_least(lo: int, hi: int, size: int, limit: int) -> tuple[int, int]:
    """``[lo, hi)`` grown to at least ``size`` within ``[0, limit)`` (``limit >= size``)."""
    if hi - lo >= size:
        return lo, hi
    hi = min(max(hi, lo + size), limit)
    return max(min(lo, hi - size), 0), hi
