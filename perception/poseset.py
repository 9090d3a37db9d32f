"""From M pose hypotheses of one detection to a pose set (seed paper, supplement Alg. "Pose
Inference", Sec. 3.4).

``PoseSet`` is the one type that crosses from perception to the environments. Conventions:
quaternions w-x-y-z, unit norm, upper hemisphere (w >= 0); rotations map object coordinates
to the frame named by ``frame`` (the OpenCV camera frame, x right, y down, z forward, unless
``transformed`` moved the set to the world); metres and radians.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .ambiguity import (
    DEFAULT_AMBIGUITY_THRESHOLD,
    axis_from_pairs,
    equivalence_axis,
    scatter_eigh,
)
from .clustering import DEFAULT_BANDWIDTH_RAD, _mean_shift
from .rotations import (
    FloatArray,
    _geodesic,
    _karcher,
    _qmul,
    _upper,
    _weiszfeld,
    matrix_to_quat,
    quat_to_matrix,
    validate_quaternion_set,
)

# The RMS spread is stationary at the Karcher mean: a mean to 1e-7 rad changes it by ~1e-14.
_STD_MEAN_TOL_RAD = 1e-7
_AMBIGUOUS_MEAN_ITERS = 8

AmbiguityTest = Literal["pca", "render"]
AMBIGUITY_TESTS: tuple[str, ...] = ("pca", "render")

DEFAULT_EQUIVALENCE_THRESHOLD = 0.95
"""Render-equivalence test: two modes' renders agreeing more than this
(:func:`~.verify.appearance_agreement`) give the same image; re-calibrated on labelled
renders and stored in the checkpoint config."""
DEFAULT_EQUIVALENCE_MIN_ANGLE_RAD = math.radians(30.0)
"""Render-equivalence test: modes closer than this to the best mode are the same pose, not an
alternative one (twice the mean-shift bandwidth's order: distinct modes are further apart)."""


class ModeCheck(NamedTuple):
    """What a render-based mode check may return instead of bare scores."""

    scores: ArrayLike
    """``(K,)`` agreement of each mode's render with the image; highest wins."""
    similarity: ArrayLike | None = None
    """``(K, K)`` agreement of the modes' renders with each other (symmetric, 1 on the
    diagonal; NaN where a mode was not rendered), for the render-equivalence ambiguity test."""


ModeScorer = Callable[[FloatArray, FloatArray], "ArrayLike | ModeCheck"]
"""``(mode_rotations (K, 4), mode_translations_m (K, 3)) -> scores (K,)`` or a
:class:`ModeCheck`; highest score wins."""


def _intrinsics(k: ArrayLike) -> FloatArray:
    kk = np.asarray(k, dtype=np.float64)
    if kk.shape != (3, 3) or not np.all(np.isfinite(kk)):
        raise ValueError(f"K must be a finite (3, 3) camera matrix, got shape {kk.shape}")
    if abs(np.linalg.det(kk)) < 1e-12:
        raise ValueError("K must be invertible")
    return kk


def backproject(center_px: ArrayLike, depth_m: ArrayLike, K: ArrayLike) -> FloatArray:
    """Translation of the object origin in the OpenCV camera frame: ``t = d K^-1 [u, v, 1]``.

    Args:
        center_px: ``(2,)`` pixel ``(u, v)`` of the projected object origin (box centre).
        depth_m: the z coordinate of the object origin in the camera frame (metres); a scalar
            gives ``(3,)``, an array ``(...)`` gives ``(..., 3)``.
        K: ``(3, 3)`` intrinsics.
    """
    c = np.asarray(center_px, dtype=np.float64)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ValueError(f"center_px must be 2 finite pixel coordinates, got {c}")
    d = np.asarray(depth_m, dtype=np.float64)
    if not np.all(np.isfinite(d)):
        raise ValueError(f"depth_m must be finite, got {d}")
    ray = np.linalg.solve(_intrinsics(K), np.array([c[0], c[1], 1.0]))
    return d[..., None] * ray


def _frozen(value: ArrayLike, shape: tuple[int | None, ...], name: str, dtype: type) -> NDArray:
    arr: NDArray = np.array(value, dtype=dtype, copy=True)
    ok = arr.ndim == len(shape) and all(
        s is None or a == s for a, s in zip(arr.shape, shape, strict=True)
    )
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"PoseSet.{name} must have shape {want}, got {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError(f"PoseSet.{name} must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class PoseSet:
    """The analysed hypotheses of one detection (arrays are read-only copies).

    Attributes:
        hypotheses: ``(M, 4)`` rotations, upper hemisphere.
        depths_m: ``(M,)`` predicted depths (z of the object origin in the camera frame).
        translations_m: ``(M, 3)`` back-projected translation of each hypothesis.
        ambiguous: the ambiguity flag: the PCA test's (``singular_values[1] > threshold``) or,
            with ``ambiguity_test="render"`` and a mode check that compares its renders, the
            render-equivalence test's (``equivalent_modes`` not empty).
        singular_values: ``(4,)`` normalised singular values (see ``ambiguity``).
        axis: ``(3,)`` unit ambiguity axis in ``frame`` (always computed; meaningful when
            ``ambiguous``): from the relative rotations of the equivalent modes when the
            render test found some, else the PCA axis of all hypotheses.
        modes: ``(K, 4)`` per-mode median rotations (K = 1 when unambiguous).
        mode_labels: ``(M,)`` mode index of each hypothesis.
        mode_translations_m: ``(K, 3)`` per-mode translation (median depth of its members).
        mode_weights: ``(K,)`` fraction of hypotheses in each mode (sums to 1).
        best_mode: index of the selected mode.
        rotation: ``(4,)`` the robust rotation (``modes[best_mode]``).
        translation_m: ``(3,)`` the robust translation.
        rotation_std_rad: RMS angle of the hypotheses to their Karcher mean: the paper's
            reliability measure (Sec. 4.5).
        class_id: detected class; score: detection score; box_xyxy: ``(4,)`` pixels;
        center_px: ``(2,)`` pixels (the back-projected point).
        frame: ``"camera"`` (OpenCV) or the name given to ``transformed``.
        mode_scores: ``(K,)`` the mode check's score of each mode (highest = best agreement
            with the image; the env's check gives -1 to the modes beyond its render budget);
            NaN where no check ran (the default).
        equivalent_modes: indices of the modes the render-equivalence test found to give the
            same image as the best mode (empty for the PCA test and for unambiguous sets).
    """

    hypotheses: FloatArray
    depths_m: FloatArray
    translations_m: FloatArray
    ambiguous: bool
    singular_values: FloatArray
    axis: FloatArray
    modes: FloatArray
    mode_labels: NDArray[np.int64]
    mode_translations_m: FloatArray
    mode_weights: FloatArray
    best_mode: int
    rotation: FloatArray
    translation_m: FloatArray
    rotation_std_rad: float
    class_id: int = 0
    score: float = 1.0
    box_xyxy: FloatArray = field(default_factory=lambda: np.zeros(4))
    center_px: FloatArray = field(default_factory=lambda: np.zeros(2))
    frame: str = "camera"
    mode_scores: FloatArray | None = None
    equivalent_modes: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        f, i = np.float64, np.int64
        m = np.shape(self.hypotheses)[0] if np.ndim(self.hypotheses) == 2 else -1
        k = np.shape(self.modes)[0] if np.ndim(self.modes) == 2 else -1
        if m < 1 or k < 1:
            raise ValueError(
                "PoseSet.hypotheses must be (M, 4) and modes (K, 4) with M, K >= 1, got "
                f"{np.shape(self.hypotheses)} and {np.shape(self.modes)}"
            )
        specs: dict[str, tuple[tuple[int | None, ...], type]] = {
            "hypotheses": ((m, 4), f),
            "depths_m": ((m,), f),
            "translations_m": ((m, 3), f),
            "singular_values": ((4,), f),
            "axis": ((3,), f),
            "modes": ((k, 4), f),
            "mode_labels": ((m,), i),
            "mode_translations_m": ((k, 3), f),
            "mode_weights": ((k,), f),
            "rotation": ((4,), f),
            "translation_m": ((3,), f),
            "box_xyxy": ((4,), f),
            "center_px": ((2,), f),
        }
        for name, (shape, dtype) in specs.items():
            object.__setattr__(self, name, _frozen(getattr(self, name), shape, name, dtype))
        scores = np.full(k, np.nan) if self.mode_scores is None else self.mode_scores
        scores = np.array(scores, dtype=f, copy=True)
        if scores.shape != (k,) or np.any(np.isinf(scores)):
            raise ValueError(
                f"PoseSet.mode_scores must have shape ({k},) and no infinities (NaN = not "
                f"checked), got {scores}"
            )
        scores.setflags(write=False)
        object.__setattr__(self, "mode_scores", scores)
        for name in ("hypotheses", "modes", "rotation"):
            arr = getattr(self, name)
            if np.abs(np.einsum("...i,...i->...", arr, arr) - 1.0).max() > 2e-6:
                raise ValueError(f"PoseSet.{name} must hold unit quaternions")
        if np.any(self.mode_labels < 0) or np.any(self.mode_labels >= k):
            raise ValueError(f"PoseSet.mode_labels must lie in [0, {k}), got {self.mode_labels}")
        if not 0 <= int(self.best_mode) < k:
            raise ValueError(f"PoseSet.best_mode must lie in [0, {k}), got {self.best_mode}")
        object.__setattr__(self, "best_mode", int(self.best_mode))
        eq = tuple(int(j) for j in self.equivalent_modes)
        if any(not 0 <= j < k or j == self.best_mode for j in eq):
            raise ValueError(
                f"PoseSet.equivalent_modes must be mode indices in [0, {k}) other than "
                f"best_mode={self.best_mode}, got {self.equivalent_modes}"
            )
        object.__setattr__(self, "equivalent_modes", eq)
        object.__setattr__(self, "ambiguous", bool(self.ambiguous))
        object.__setattr__(self, "class_id", int(self.class_id))
        object.__setattr__(self, "score", float(self.score))
        object.__setattr__(self, "rotation_std_rad", float(self.rotation_std_rad))

    @classmethod
    def _trusted(cls, **fields: object) -> PoseSet:
        """Build from arrays that ``analyze_hypotheses`` just computed (fresh, right shapes,
        finite, unit quaternions), skipping ``__post_init__``'s copies and checks: they cost
        ~0.15 ms, a sixth of the analysis budget. Arrays are made read-only as usual."""
        obj = object.__new__(cls)
        for name, value in fields.items():
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(obj, name, value)
        if "frame" not in fields:
            object.__setattr__(obj, "frame", "camera")
        if "equivalent_modes" not in fields:
            object.__setattr__(obj, "equivalent_modes", ())
        if fields.get("mode_scores") is None:
            modes = fields["modes"]
            assert isinstance(modes, np.ndarray)  # _trusted's callers pass fresh arrays
            k = int(modes.shape[0])
            nan = np.full(k, np.nan)
            nan.setflags(write=False)
            object.__setattr__(obj, "mode_scores", nan)
        return obj

    @property
    def num_hypotheses(self) -> int:
        """M."""
        return int(self.hypotheses.shape[0])

    @property
    def num_modes(self) -> int:
        """K."""
        return int(self.modes.shape[0])

    def as_matrix(self) -> FloatArray:
        """``(4, 4)`` homogeneous ``T_frame_obj`` of the robust pose (``T_cam_obj`` by default)."""
        t = np.eye(4)
        t[:3, :3] = quat_to_matrix(self.rotation)
        t[:3, 3] = self.translation_m
        return t

    def refined(self, rotation: ArrayLike, translation_m: ArrayLike) -> PoseSet:
        """The same set with the robust pose replaced (e.g. by :func:`~.refine.refine_pose`):
        ``rotation``/``translation_m`` and the best mode's rotation and translation, so that
        ``rotation == modes[best_mode]`` still holds; the hypotheses, the flag, the axis and
        the spread are kept. Validated like any PoseSet."""
        q = np.array(_upper(validate_quaternion_set(np.reshape(rotation, (1, 4)))[0]))
        t = np.array(translation_m, dtype=np.float64)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(f"translation_m must be 3 finite values, got {translation_m!r}")
        modes = np.array(self.modes)
        modes[self.best_mode] = q
        mode_t = np.array(self.mode_translations_m)
        mode_t[self.best_mode] = t
        return dataclasses.replace(
            self, rotation=q, translation_m=t, modes=modes, mode_translations_m=mode_t
        )

    def transformed(self, T_new_frame: ArrayLike, frame: str = "world") -> PoseSet:
        """The same pose set expressed in another frame, e.g. ``T_world_cam`` -> world frame.

        Rotations are left-multiplied (``q' = q_T * q``), translations mapped as points, the
        axis rotated; singular values, weights, labels and the spread are invariant; pixel
        quantities (box, centre) are unchanged.
        """
        t = np.asarray(T_new_frame, dtype=np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise ValueError(f"T_new_frame must be a finite (4, 4) transform, got {t.shape}")
        rot = t[:3, :3]
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ValueError("T_new_frame[:3, :3] must be a rotation matrix")
        qt = matrix_to_quat(rot)

        def rotate(q: FloatArray) -> FloatArray:
            return _upper(_qmul(qt, q))

        def move(p: FloatArray) -> FloatArray:
            return p @ rot.T + t[:3, 3]

        # Every array is either fresh or one of this set's read-only ones: no re-validation.
        return PoseSet._trusted(
            hypotheses=rotate(self.hypotheses),
            depths_m=self.depths_m,
            translations_m=move(self.translations_m),
            ambiguous=self.ambiguous,
            singular_values=self.singular_values,
            axis=rot @ self.axis,
            modes=rotate(self.modes),
            mode_labels=self.mode_labels,
            mode_translations_m=move(self.mode_translations_m),
            mode_weights=self.mode_weights,
            best_mode=self.best_mode,
            rotation=rotate(self.rotation),
            translation_m=move(self.translation_m),
            rotation_std_rad=self.rotation_std_rad,
            class_id=self.class_id,
            score=self.score,
            box_xyxy=self.box_xyxy,
            center_px=self.center_px,
            frame=frame,
            mode_scores=self.mode_scores,
            equivalent_modes=self.equivalent_modes,
        )


def _grouped_median(values: FloatArray, labels: NDArray[np.int64], counts: NDArray) -> FloatArray:
    """Median of ``values[labels == k]`` for every k at once (one lexsort, no Python loop)."""
    ordered = values[np.lexsort((values, labels))]
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    return 0.5 * (ordered[starts + (counts - 1) // 2] + ordered[starts + counts // 2])


def analyze_hypotheses(
    quats: ArrayLike,
    depths_m: ArrayLike,
    center_px: ArrayLike,
    K: ArrayLike,
    *,
    threshold: float = DEFAULT_AMBIGUITY_THRESHOLD,
    bandwidth: float = DEFAULT_BANDWIDTH_RAD,
    mode_scorer: ModeScorer | None = None,
    class_id: int = 0,
    score: float = 1.0,
    box_xyxy: ArrayLike | None = None,
    cluster_unambiguous: bool = False,
    ambiguity_test: AmbiguityTest = "pca",
    equivalence_threshold: float = DEFAULT_EQUIVALENCE_THRESHOLD,
    equivalence_min_angle_rad: float = DEFAULT_EQUIVALENCE_MIN_ANGLE_RAD,
) -> PoseSet:
    """Algorithm "Pose Inference" (seed paper supplement) for one detection.

    1. map the hypotheses to the upper hemisphere; PCA (normalised singular values) ->
       ``ambiguous = sigma_2 > threshold``; the ambiguity axis;
    2. ambiguous: mean shift (``bandwidth`` radians); per mode the geodesic median of its members
       and the median depth of its members only; back-projection of the box centre per mode;
       best mode = argmax of ``mode_scorer(modes, mode_translations)`` (the contour check;
       envs render each mode and call ``edge_score``) or, without a scorer, the largest mode;
    3. unambiguous: geodesic median (Weiszfeld) of all hypotheses, median of all depths;
    4. confidence: RMS angle of all hypotheses to their Karcher mean.

    With ``cluster_unambiguous`` step 2 runs for every set and step 3 never: the ``ambiguous``
    flag and the axis stay the PCA test's, but the pose comes from the modes. A set that really
    has collapsed forms one mode, whose member median is step 3's geodesic median (up to the
    solver's tolerance); a set the test calls unambiguous that still has several modes gets the
    mode check instead of a median across them. The paper's test assumes the hypotheses of
    unambiguous views collapse; use this where they do not (see assets/checkpoints/README.md).

    ``ambiguity_test="render"`` (ours; the paper's test needs hypotheses that collapse on
    unambiguous views) also takes every pose from the modes, and decides ambiguity after the
    mode check: when ``mode_scorer`` returns a :class:`ModeCheck` with the similarity of its
    renders, the set is ambiguous exactly when some other mode, at least
    ``equivalence_min_angle_rad`` from the best one, renders like it (similarity above
    ``equivalence_threshold``): a different pose gives the same image. Those modes are the
    set's ``equivalent_modes`` and the axis comes from their relative rotations
    (:func:`~.ambiguity.equivalence_axis`). Without such a similarity (no scorer, or bare
    scores) the PCA flag and axis are kept.

    Args:
        quats: ``(M, 4)`` w-x-y-z rotation hypotheses (object -> camera), any signs.
        depths_m: ``(M,)`` depth hypotheses, metres, > 0.
        center_px: ``(2,)`` box centre in pixels.
        K: ``(3, 3)`` camera intrinsics.
        threshold: ambiguity threshold on the normalised ``sigma_2``.
        bandwidth: mean-shift bandwidth, radians of rotation angle.
        mode_scorer: optional ``(K, 4), (K, 3) -> (K,)`` scores, highest wins.
        class_id, score, box_xyxy: carried into the ``PoseSet`` (box defaults to zeros).
        cluster_unambiguous: take the pose from the modes whatever the flag (see above).
        ambiguity_test: ``"pca"`` (the paper's) or ``"render"`` (see above).
        equivalence_threshold: render test: similarity above which two renders are the same
            image, in [0, 1].
        equivalence_min_angle_rad: render test: smallest rotation from the best mode of a mode
            that counts as another pose, in (0, pi].
    """
    q = _upper(validate_quaternion_set(quats, "quats"))
    m = q.shape[0]
    d = np.asarray(depths_m, dtype=np.float64)
    if d.shape != (m,) or not np.all(np.isfinite(d)) or np.any(d <= 0):
        raise ValueError(f"depths_m must be ({m},) finite and > 0 (one per hypothesis), got {d}")
    _check_analysis_args(
        threshold, bandwidth, ambiguity_test, equivalence_threshold, equivalence_min_angle_rad
    )
    ray = backproject(center_px, 1.0, K)

    def depth_medians(labels: NDArray[np.int64], counts: NDArray[np.int64]) -> FloatArray:
        # Per mode the median depth of its members only, back-projected along the box ray.
        return _grouped_median(d, labels, counts)[:, None] * ray

    res = _analyze_rotations(
        q,
        depth_medians,
        threshold=threshold,
        bandwidth=bandwidth,
        mode_scorer=mode_scorer,
        cluster_unambiguous=cluster_unambiguous,
        ambiguity_test=ambiguity_test,
        equivalence_threshold=equivalence_threshold,
        equivalence_min_angle_rad=equivalence_min_angle_rad,
    )
    box = np.zeros(4) if box_xyxy is None else np.array(box_xyxy, dtype=np.float64)
    if box.shape != (4,) or not np.all(np.isfinite(box)):
        raise ValueError(f"box_xyxy must be 4 finite pixel coordinates, got {box_xyxy!r}")
    return PoseSet._trusted(
        hypotheses=q,
        depths_m=d.copy(),
        translations_m=d[:, None] * ray,
        translation_m=res.mode_translations_m[res.best_mode].copy(),
        class_id=int(class_id),
        score=float(score),
        box_xyxy=box,
        center_px=np.array(center_px, dtype=np.float64),
        **res._asdict(),
    )


_ModeTranslations = Callable[[NDArray[np.int64], NDArray[np.int64]], FloatArray]
"""``(labels (M,), counts (K,)) -> (K, 3)`` translation of each mode, given which mode each
hypothesis fell into (``counts`` = members per mode)."""


class _RotationAnalysis(NamedTuple):
    """What :func:`_analyze_rotations` computes from a hypothesis set: the ``PoseSet`` fields
    it fills, under their ``PoseSet`` names (``PoseSet(..., **analysis._asdict())``)."""

    singular_values: FloatArray
    ambiguous: bool
    axis: FloatArray
    modes: FloatArray
    mode_labels: NDArray[np.int64]
    mode_translations_m: FloatArray
    mode_weights: FloatArray
    best_mode: int
    rotation: FloatArray
    mode_scores: FloatArray | None
    equivalent_modes: tuple[int, ...]
    rotation_std_rad: float


def _check_analysis_args(
    threshold: float,
    bandwidth: float,
    ambiguity_test: str = "pca",
    equivalence_threshold: float = DEFAULT_EQUIVALENCE_THRESHOLD,
    equivalence_min_angle_rad: float = DEFAULT_EQUIVALENCE_MIN_ANGLE_RAD,
) -> None:
    """Raise ``ValueError`` naming the bad value for the settings of :func:`_analyze_rotations`."""
    if not (np.isfinite(threshold) and 0.0 <= threshold <= np.sqrt(0.5)):
        raise ValueError(f"threshold must be in [0, 1/sqrt(2)], got {threshold!r}")
    if not (np.isfinite(bandwidth) and 0.0 < bandwidth <= np.pi):
        raise ValueError(f"bandwidth must be in (0, pi] radians, got {bandwidth!r}")
    if ambiguity_test not in AMBIGUITY_TESTS:
        raise ValueError(f"ambiguity_test={ambiguity_test!r}; allowed: {list(AMBIGUITY_TESTS)}")
    if not (np.isfinite(equivalence_threshold) and 0.0 <= equivalence_threshold <= 1.0):
        raise ValueError(f"equivalence_threshold={equivalence_threshold!r}; allowed: [0, 1]")
    if not (np.isfinite(equivalence_min_angle_rad) and 0.0 < equivalence_min_angle_rad <= np.pi):
        raise ValueError(
            f"equivalence_min_angle_rad={equivalence_min_angle_rad!r}; allowed: (0, pi] radians"
        )


def _analyze_rotations(
    q: FloatArray,
    mode_translations: _ModeTranslations,
    *,
    threshold: float,
    bandwidth: float,
    mode_scorer: ModeScorer | None = None,
    cluster_unambiguous: bool = False,
    ambiguity_test: str = "pca",
    equivalence_threshold: float = DEFAULT_EQUIVALENCE_THRESHOLD,
    equivalence_min_angle_rad: float = DEFAULT_EQUIVALENCE_MIN_ANGLE_RAD,
) -> _RotationAnalysis:
    """Steps 1-4 of :func:`analyze_hypotheses` on rotations alone, in whatever frame ``q`` is
    expressed in; the caller says how a mode gets its translation (camera: the members' median
    depth along the box ray; fused views: see :mod:`.fusion`).

    ``q`` is a validated ``(M, 4)`` upper-hemisphere set; the settings are those of
    :func:`analyze_hypotheses` and must have passed :func:`_check_analysis_args`.
    """
    m = q.shape[0]
    render_test = ambiguity_test == "render"
    vals, vecs = scatter_eigh(q)
    sv = np.sqrt(vals)
    ambiguous = bool(sv[1] > threshold)
    axis = axis_from_pairs(q)
    ones = np.ones(m)
    equivalent: tuple[int, ...] = ()
    if ambiguous or cluster_unambiguous or render_test:
        modes, labels = _mean_shift(q, float(bandwidth), 300)
        k = modes.shape[0]
        counts = np.bincount(labels, minlength=k)
        mode_t = mode_translations(labels, counts)
        weights = counts / m
        mode_scores = None
        if mode_scorer is None:
            best = int(np.argmax(weights))
        else:
            result = mode_scorer(modes.copy(), mode_t.copy())
            check = result if isinstance(result, ModeCheck) else ModeCheck(result)
            scores = np.asarray(check.scores, dtype=np.float64)
            if scores.shape != (k,) or not np.all(np.isfinite(scores)):
                raise ValueError(
                    f"mode_scorer must return {k} finite scores (one per mode), got {scores}"
                )
            best = int(np.argmax(scores))
            mode_scores = scores.copy()
            if render_test and check.similarity is not None:
                row = _far_similarity(modes, best, check.similarity, equivalence_min_angle_rad)
                equivalent = tuple(int(j) for j in np.flatnonzero(row > equivalence_threshold))
                ambiguous = bool(equivalent)
                if ambiguous:
                    axis = equivalence_axis(modes[best], modes[list(equivalent)])
                elif np.isfinite(row.max()):
                    # No equivalent pose: the axis of the likeliest confusion, the far mode
                    # that renders most like the best one.
                    axis = equivalence_axis(modes[best], modes[[int(np.argmax(row))]])
        # The Karcher mean for the spread starts from the chordal mean (the top eigenvector).
        # Multi-modal sets converge slowly and the RMS angle is flat near the mean, so the
        # iterations are capped: the spread only needs to say "large".
        mean = _karcher(q, ones, _upper(vecs[:, 0]), _AMBIGUOUS_MEAN_ITERS, _STD_MEAN_TOL_RAD)
    else:
        median = _weiszfeld(q, ones[None, :], _upper(vecs[:, 0])[None, :], 50, 1e-8)
        modes = median
        labels = np.zeros(m, dtype=np.int64)
        mode_t = mode_translations(labels, np.array([m], dtype=np.int64))
        weights = np.ones(1)
        best = 0
        mode_scores = None
        # Start the Karcher mean at the median: both sit in the cluster, so ~2 steps suffice.
        mean = _karcher(q, ones, median[0], 100, _STD_MEAN_TOL_RAD)
    spread = _geodesic(mean[None, :], q)
    return _RotationAnalysis(
        singular_values=sv,
        ambiguous=ambiguous,
        axis=axis,
        modes=modes,
        mode_labels=labels,
        mode_translations_m=mode_t,
        mode_weights=weights,
        best_mode=best,
        rotation=modes[best].copy(),
        mode_scores=mode_scores,
        equivalent_modes=equivalent,
        rotation_std_rad=float(np.sqrt(np.mean(spread * spread))),
    )


def _far_similarity(
    modes: FloatArray, best: int, similarity: ArrayLike, min_angle: float
) -> FloatArray:
    """``(K,)`` render agreement of each mode with ``modes[best]``; -inf for the best mode,
    for modes closer than ``min_angle`` to it and for modes not rendered (NaN)."""
    k = modes.shape[0]
    sim = np.asarray(similarity, dtype=np.float64)
    if sim.shape != (k, k) or np.any(np.isinf(sim)):
        raise ValueError(
            f"ModeCheck.similarity must be a ({k}, {k}) matrix without infinities (NaN = not "
            f"rendered), got shape {sim.shape}"
        )
    row = np.nan_to_num(sim[best], nan=-np.inf)
    far = _geodesic(modes[best][None, :], modes) >= min_angle
    far[best] = False
    return np.where(far, row, -np.inf)


def equivalence_statistic(
    modes: ArrayLike,
    best: int,
    similarity: ArrayLike,
    min_angle_rad: float = DEFAULT_EQUIVALENCE_MIN_ANGLE_RAD,
) -> float:
    """The render-equivalence test's statistic: the highest render agreement with the best
    mode of any mode at least ``min_angle_rad`` from it (0.0 when there is none). The test
    calls a set ambiguous when this exceeds ``equivalence_threshold``; calibration
    thresholds it against ground-truth labels.

    Args:
        modes: ``(K, 4)`` mode rotations (w-x-y-z).
        best: index of the chosen mode.
        similarity: ``(K, K)`` :attr:`ModeCheck.similarity`.
        min_angle_rad: see ``analyze_hypotheses``' ``equivalence_min_angle_rad``.
    """
    q = validate_quaternion_set(modes, "modes")
    if not 0 <= int(best) < q.shape[0]:
        raise ValueError(f"best={best!r}; allowed: a mode index in [0, {q.shape[0]})")
    row = _far_similarity(q, int(best), similarity, float(min_angle_rad))
    top = float(row.max())
    return max(top, 0.0) if np.isfinite(top) else 0.0


__all__ = [
    "AMBIGUITY_TESTS",
    "DEFAULT_EQUIVALENCE_MIN_ANGLE_RAD",
    "DEFAULT_EQUIVALENCE_THRESHOLD",
    "AmbiguityTest",
    "ModeCheck",
    "ModeScorer",
    "PoseSet",
    "analyze_hypotheses",
    "backproject",
    "equivalence_statistic",
]
