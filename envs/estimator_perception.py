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
from typing import TYPE_CHECKING, Any

import numpy as np

from ambigrasp.envs.camera import CameraPose
from ambigrasp.envs.objects import ObjectModel, load_object
from ambigrasp.envs.planner import REST_TILT_TOLERANCE_RAD, rest_tilt_rad

# The scene placement and its renders live in scene_poser (shared with the evaluation);
# ModeSilhouette and movable_geom_groups stay importable from here.
from ambigrasp.envs.scene_poser import ModeSilhouette as ModeSilhouette
from ambigrasp.envs.scene_poser import ScenePoser
from ambigrasp.envs.scene_poser import movable_geom_groups as movable_geom_groups
from ambigrasp.perception.model import MODE_CHECKS
from ambigrasp.perception.poseset import ModeCheck, ModeScorer, PoseSet
from ambigrasp.perception.rotations import quat_to_matrix
from ambigrasp.perception.verify import ContourVerifier

if TYPE_CHECKING:
    from ambigrasp.envs.base import PerceivedObjectEnv
    from ambigrasp.envs.perception_modes import PerceptionConfig
    from ambigrasp.perception.inference import Candidates, Estimator, RawDetection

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
        estimator: Estimator,
        env: PerceivedObjectEnv,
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
        self.poser = ScenePoser(env.scene, env.renderer)
        """Places and renders the candidate poses in scratch copies of the env's scene."""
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
    def from_config(cls, config: PerceptionConfig, env: PerceivedObjectEnv) -> EstimatorPerceiver:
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
        env: PerceivedObjectEnv,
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
    def detector(self) -> Estimator:
        """The estimator that detects (the analysis estimator with the lower ``min_score``)."""
        return self._detector

    def detect(self, image: np.ndarray, K: np.ndarray) -> list[RawDetection]:
        """The most confident detection of ``image`` with its M hypotheses (an empty list:
        nothing detected); only it is perceived, so no hypotheses are computed for the rest.
        Through the attached detection service if there is one (:meth:`attach_detection`),
        else by this perceiver's own networks."""
        if self._detect_fn is not None:
            return self._detect_fn(image, K)
        roi = self.roi_renderer if self._detector.roi_size else None
        return self._detector.detect(image, K, per_image=1, roi_renderer=roi)[0]

    def roi_renderer(self, index: np.ndarray, windows: np.ndarray, size: int) -> np.ndarray:
        """Region-of-interest renders of the env's scene as it is (the state the perception
        image shows) for a pose stage with ``roi_size`` > 0
        (:data:`~ambigrasp.perception.inference.RoiRenderer`; one image, so ``index`` is all
        zeros)."""
        return self.env.renderer.rgb_windows(self.env.scene.data, windows, size)

    def roi_hypotheses(self, cand: Candidates, K: np.ndarray) -> list[RawDetection]:
        """One image's candidates (from a detection service's batch of the detector) with
        their hypotheses from renders of this env's scene
        (:meth:`~ambigrasp.perception.inference.Estimator.roi_hypotheses`)."""
        return self._detector.roi_hypotheses(cand, K, self.roi_renderer)

    def attach_detection(self, detect: DetectFn | None) -> None:
        """Detect through ``detect`` (e.g. a client of a service that batches the networks'
        forward pass across vectorised envs) instead of this perceiver's own networks; None
        goes back to them. ``detect`` must give what :meth:`detect` gives locally: the same
        networks and :attr:`detector` config (:mod:`~ambigrasp.envs.batched_perception`
        checks both). For a pose stage that crops region-of-interest renders, ``detect``
        completes the service's candidates with :meth:`roi_hypotheses` in this env."""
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

    def _mode_poses(
        self, cam: CameraPose, quats_cam: np.ndarray, translations_cam: np.ndarray
    ) -> tuple[int, np.ndarray, np.ndarray]:
        """The world poses of the first ``max_verified_modes`` modes and their number."""
        n = min(len(quats_cam), self.max_verified_modes)
        q_world, t_world = self.poser.world_poses(cam, quats_cam[:n], translations_cam[:n])
        return n, q_world, t_world

    def refine_pose(
        self, image: np.ndarray, cam: CameraPose, name: str, pose_set: PoseSet
    ) -> PoseSet:
        """The camera-frame ``pose_set`` with its robust pose refined by render-and-compare
        (:meth:`ScenePoser.refine <ambigrasp.envs.scene_poser.ScenePoser.refine>`, the
        evaluation's refinement too)."""
        return self.poser.refine(image, cam, name, pose_set)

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
        n, q_world, t_world = self._mode_poses(cam, quats_cam, translations_cam)
        scores = np.full(len(quats_cam), -1.0)
        similarity = np.full((len(quats_cam), len(quats_cam)), np.nan)
        s, sim = self.poser.photometric_check(image, name, q_world, t_world)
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
        _, q_world, t_world = self._mode_poses(cam, quats_cam, translations_cam)
        return self.poser.windowed_silhouettes(name, q_world, t_world, SILHOUETTE_MARGIN_PX)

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

    def close(self) -> None:
        """Nothing to release: the renderer belongs to the env."""


def _at_least(lo: int, hi: int, size: int, limit: int) -> tuple[int, int]:
    """``[lo, hi)`` grown to at least ``size`` within ``[0, limit)`` (``limit >= size``)."""
    if hi - lo >= size:
        return lo, hi
    hi = min(max(hi, lo + size), limit)
    return max(min(lo, hi - size), 0), hi
