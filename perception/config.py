"""The estimator's configs: its architecture and its Algorithm 1 settings, apart.

:class:`EstimatorConfig` is the architecture, what the weights depend on; its ``analysis``, an
:class:`AnalysisConfig`, holds the decoding (confidence threshold, NMS, top-k) and pose-set
analysis settings (ambiguity test and threshold, mean-shift bandwidth, mode check, ...) of the
seed paper's supplement Algorithm "Pose Inference". The network's weights do not depend on any
of them: calibration (``ambigrasp calibrate-estimator``) rewrites them in a checkpoint, and
``Estimator.replace`` changes them on a loaded one. Both are stored, as JSON, beside every
checkpoint (:mod:`.checkpoint`).

torch-free (numpy only, through :mod:`.poseset`), so the envs and the CLI can read the closed
sets defined here cheaply.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal, TypeVar, get_args

from .ambiguity import DEFAULT_AMBIGUITY_THRESHOLD
from .clustering import DEFAULT_BANDWIDTH_RAD
from .poseset import AMBIGUITY_TESTS, DEFAULT_EQUIVALENCE_THRESHOLD, AmbiguityTest

__all__ = [
    "AMBIGUITY_TESTS",
    "ANALYSIS_FIELDS",
    "ARCHITECTURE_FIELDS",
    "DEFAULT_POSE_HIDDEN",
    "MODE_CHECKS",
    "AmbiguityTest",
    "AnalysisConfig",
    "EstimatorConfig",
    "ModeCheckName",
]

ModeCheckName = Literal["contour", "photometric"]
"""How Algorithm 1's best mode is chosen against the image (``AnalysisConfig.mode_check``)."""
MODE_CHECKS: tuple[str, ...] = get_args(ModeCheckName)
"""Allowed ``AnalysisConfig.mode_check`` values."""


def check_range(name: str, value: float, low: float, high: float) -> None:
    """ValueError naming ``name``, ``value`` and ``[low, high]`` unless ``value`` is in it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not low <= value <= high:
        raise ValueError(f"{name}={value!r} is out of range; allowed: [{low}, {high}]")


def _check_int(name: str, value: int, low: int, high: int) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Integral)
        or not low <= value <= high
    ):
        raise ValueError(f"{name}={value!r}; allowed: an integer in [{low}, {high}]")


@dataclass(frozen=True)
class AnalysisConfig:
    """Decoding and pose-set analysis settings (Algorithm 1); JSON round-trips via
    :meth:`to_dict` / :meth:`from_dict`. Thresholds are calibrated on validation renders and
    recorded here (``extra`` keeps the notes of the calibration)."""

    score_threshold: float = 0.5
    """Class confidence a detection needs (Algorithm 1's threshold)."""
    nms_iou: float = 0.45
    """IoU above which class-wise NMS suppresses the lower-scoring box."""
    pre_nms_top_k: int = 100
    """Candidates per image kept before NMS."""
    max_detections: int = 10
    """Detections per image kept after NMS (at most ``pre_nms_top_k``)."""
    ambiguity_threshold: float = DEFAULT_AMBIGUITY_THRESHOLD
    """Threshold of the pose-set ambiguity test on the normalised sigma_2 (see
    ``ambiguity.is_ambiguous``; calibrate on validation renders and record it here)."""
    meanshift_bandwidth: float = DEFAULT_BANDWIDTH_RAD
    """Mean-shift bandwidth, radians of rotation angle."""
    cluster_unambiguous: bool = False
    """Take the pose from the mean-shift modes (and the mode check) also for sets the
    ambiguity test calls unambiguous (``analyze_hypotheses``); False is the paper's
    Algorithm 1."""
    mode_check: ModeCheckName = "contour"
    """How the envs and the evaluation score each mode against the image (Algorithm 1's best
    mode): ``"contour"`` is the paper's contour check (silhouette edges against image
    gradients, :func:`~.verify.edge_score`); ``"photometric"`` compares the camera image with
    a render of the scene at each mode (:func:`~.verify.photometric_check`), which also sees
    the object's inside and lets the renders be compared with each other."""
    ambiguity_test: AmbiguityTest = "pca"
    """``"pca"``: the paper's test on the hypotheses' singular values (``ambiguity_threshold``);
    ``"render"``: ambiguous when another mode renders like the best one (needs
    ``mode_check="photometric"``, whose renders it compares; see
    ``poseset.analyze_hypotheses``)."""
    equivalence_threshold: float = DEFAULT_EQUIVALENCE_THRESHOLD
    """Render test: agreement of two modes' renders above which they give the same image
    (calibrated on validation renders with ground-truth labels, like ``ambiguity_threshold``)."""
    density_concentration: tuple[float, ...] = ()
    """Per class (index = class id): the sharpest Bingham concentration ``|z|`` of the pose
    set's mixture density (``perception.evaluation.mode_mixture``: each mode's fitted ``Z``
    is clipped to ``[-c, 0]``; for M = 1, the concentration of the one Bingham at the
    estimate). Calibrated on validation views by the log-likelihood of the true rotations
    (``perception.calibration.calibrate_density``): the ML fit to a mode's few, often
    repeated, members describes their scatter, not the estimator's error. Empty: the fit's
    own floor (|z| = 900) for M > 1 and 100 for M = 1."""
    density_uniform_weight: tuple[float, ...] = ()
    """Per class (index = class id): the weight ``w`` of the uniform density on SO(3) in the
    pose set's density, ``(1 - w) * mixture + w / pi^2``
    (``perception.evaluation.mixture_log_likelihood``): the estimator's miss rate, so that a
    true pose no mode covers costs ``log(w) - 2.29`` rather than a sharp Bingham's tail.
    Calibrated jointly with ``density_concentration`` on validation views
    (``perception.calibration.calibrate_density``). Empty: 0 (the mixture alone)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form JSON-serialisable notes (e.g. the calibration that set a threshold)."""

    def __post_init__(self) -> None:
        check_range("score_threshold", self.score_threshold, 0.0, 1.0)
        check_range("nms_iou", self.nms_iou, 0.0, 1.0)
        _check_int("pre_nms_top_k", self.pre_nms_top_k, 1, 100_000)
        _check_int("max_detections", self.max_detections, 1, 10_000)
        check_range("ambiguity_threshold", self.ambiguity_threshold, 0.0, math.sqrt(0.5))
        check_range("meanshift_bandwidth", self.meanshift_bandwidth, 1e-4, math.pi)
        check_range("equivalence_threshold", self.equivalence_threshold, 0.0, 1.0)
        if not isinstance(self.cluster_unambiguous, bool):
            raise ValueError(
                f"cluster_unambiguous={self.cluster_unambiguous!r}; allowed: True or False"
            )
        if self.mode_check not in MODE_CHECKS:
            raise ValueError(f"mode_check={self.mode_check!r}; allowed: {list(MODE_CHECKS)}")
        if self.ambiguity_test not in AMBIGUITY_TESTS:
            raise ValueError(
                f"ambiguity_test={self.ambiguity_test!r}; allowed: {list(AMBIGUITY_TESTS)}"
            )
        conc = self._per_class_floats("density_concentration", "concentrations", 1.0, 900.0)
        uni = self._per_class_floats("density_uniform_weight", "weights", 0.0, 0.999)
        if uni and conc and len(uni) != len(conc):
            raise ValueError(
                f"density_uniform_weight has {len(uni)} entries and density_concentration "
                f"{len(conc)}; allowed: one per class in both (or empty)"
            )
        if not isinstance(self.extra, dict):
            raise ValueError(f"extra={self.extra!r}; allowed: a dict of JSON-serialisable notes")
        # Couplings between fields.
        if self.ambiguity_test == "render" and self.mode_check != "photometric":
            raise ValueError(
                "ambiguity_test='render' compares the renders of the photometric mode check; "
                f"allowed with mode_check='photometric' only, got {self.mode_check!r}"
            )
        if self.max_detections > self.pre_nms_top_k:
            raise ValueError(
                f"max_detections={self.max_detections!r} exceeds pre_nms_top_k="
                f"{self.pre_nms_top_k!r} (NMS keeps at most the candidates it gets); allowed: "
                "max_detections <= pre_nms_top_k"
            )

    def _per_class_floats(self, name: str, what: str, low: float, high: float) -> tuple[float, ...]:
        """Validate field ``name`` as one number in ``[low, high]`` per class and store it as a
        tuple of floats (in ``__post_init__``)."""
        value = getattr(self, name)
        if isinstance(value, (str, bytes)) or not isinstance(value, (tuple, list)):
            raise ValueError(
                f"{name}={value!r}; allowed: a sequence of {what}, one per class, each in "
                f"[{low:g}, {high:g}]"
            )
        for v in value:
            check_range(f"{name}[...]", v, low, high)
        out = tuple(float(v) for v in value)
        object.__setattr__(self, name, out)
        return out

    def density_concentration_of(self, class_id: int) -> float | None:
        """``density_concentration`` of class ``class_id``; None when uncalibrated (empty)."""
        if not self.density_concentration:
            return None
        if not 0 <= class_id < len(self.density_concentration):
            raise ValueError(
                f"class_id={class_id!r}; allowed: [0, {len(self.density_concentration) - 1}] "
                "(density_concentration holds one value per class)"
            )
        return self.density_concentration[class_id]

    def density_uniform_weight_of(self, class_id: int) -> float:
        """``density_uniform_weight`` of class ``class_id``; 0 when uncalibrated (empty)."""
        if not self.density_uniform_weight:
            return 0.0
        if not 0 <= class_id < len(self.density_uniform_weight):
            raise ValueError(
                f"class_id={class_id!r}; allowed: [0, {len(self.density_uniform_weight) - 1}] "
                "(density_uniform_weight holds one value per class)"
            )
        return self.density_uniform_weight[class_id]

    def replace(self, **changes: Any) -> AnalysisConfig:
        """A copy with ``changes`` applied (validated as a whole, so coupled fields change
        together, e.g. ``replace(mode_check="photometric", ambiguity_test="render")``)."""
        unknown = sorted(set(changes) - set(ANALYSIS_FIELDS))
        if unknown:
            raise ValueError(
                f"unknown AnalysisConfig fields {unknown}; allowed: {list(ANALYSIS_FIELDS)}"
            )
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict of the fields."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AnalysisConfig:
        """Inverse of :meth:`to_dict`; missing keys take their defaults (older files), unknown
        ones raise ValueError naming them."""
        unknown = sorted(set(data) - set(ANALYSIS_FIELDS))
        if unknown:
            raise ValueError(
                f"unknown AnalysisConfig keys {unknown}; allowed: {list(ANALYSIS_FIELDS)}"
            )
        return cls(**data)


ANALYSIS_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(AnalysisConfig))
"""The names of :class:`AnalysisConfig`'s fields, in order (:class:`EstimatorConfig` also
reads them flat, and takes them flat with a DeprecationWarning)."""

DEFAULT_POSE_HIDDEN: tuple[int, ...] = (256, 256)
"""The pose branch of new trainings and of the shipped checkpoints (``EstimatorConfig``'s own
default stays ``()``, the linear head, so that JSONs written before the field load as such)."""

_CONFIG_VERSION = 2
"""2: the analysis settings nested under ``"analysis"``; 1 (and files without a version): flat,
every field at the top level (the shipped checkpoints). Both are read."""

_T = TypeVar("_T")


def _flat_analysis_kwargs(cls: type[_T]) -> type[_T]:
    """Let the dataclass ``__init__`` take the analysis fields flat, as before they moved to
    ``analysis`` (deprecated: a DeprecationWarning names the new spelling). This keeps
    ``EstimatorConfig(..., score_threshold=0.3)`` and ``dataclasses.replace(cfg,
    ambiguity_threshold=0.1)`` working."""
    generated = cls.__init__

    @functools.wraps(generated)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        flat = {k: kwargs.pop(k) for k in ANALYSIS_FIELDS if k in kwargs}
        if flat:
            names = ", ".join(f"{k}=..." for k in flat)
            warnings.warn(
                f"EstimatorConfig({names}) is deprecated: the analysis settings moved to "
                f"EstimatorConfig.analysis; pass analysis=AnalysisConfig({names}) (or use "
                "cfg.with_analysis(...) / Estimator.replace(...))",
                DeprecationWarning,
                stacklevel=2,
            )
            base = kwargs.get("analysis")
            base = AnalysisConfig() if base is None else base
            if not isinstance(base, AnalysisConfig):
                raise ValueError(f"analysis={base!r}; allowed: an AnalysisConfig")
            kwargs["analysis"] = base.replace(**flat)
        generated(self, *args, **kwargs)

    cls.__init__ = __init__  # type: ignore[method-assign]  # the flat-kwargs wrapper, on purpose
    return cls


@_flat_analysis_kwargs
@dataclass(frozen=True)
class EstimatorConfig:
    """The estimator's architecture (what the weights depend on) and, in ``analysis``, its
    Algorithm 1 settings (what calibration and :meth:`~.inference.Estimator.replace` may
    change on trained weights); JSON round-trips via :meth:`to_dict` / :meth:`from_dict` and
    is stored beside every checkpoint.

    The analysis settings read flat as well (``cfg.score_threshold`` is
    ``cfg.analysis.score_threshold``); passing them flat to the constructor is deprecated.
    Lengths are pixels of the network input unless the name says otherwise.
    """

    num_classes: int
    """Number of object classes C (background is added internally)."""
    class_names: tuple[str, ...]
    """One name per class, index = class id."""
    image_size: int = 128
    """Side of the square RGB input, pixels (multiple of ``2 ** len(widths)``)."""
    num_hypotheses: int = 30
    """M, the number of pose hypotheses per anchor (M = 1 is the single-hypothesis baseline)."""
    widths: tuple[int, ...] = (16, 32, 64, 96, 128)
    """Channels of each backbone stage; every stage halves the resolution."""
    head_width: int = 64
    """Channels of the top-down pathway and of the prediction heads."""
    pose_hidden: tuple[int, ...] = ()
    """Widths of the hidden layers (1x1 conv + ReLU, per feature map) of the pose branch
    before its predictor; empty = a linear 1x1 predictor, as SSD's heads (see the class)."""
    anchor_sizes: tuple[tuple[float, ...], ...] = ((16.0, 24.0), (32.0, 48.0), (64.0, 96.0))
    """Square anchor sides per feature map, for the last ``len(anchor_sizes)`` stages."""
    aspect_ratios: tuple[float, ...] = (2.0, 0.5)
    """Extra anchor shapes (width / height) at every cell, see :func:`generate_anchors`."""
    box_variances: tuple[float, float] = (0.1, 0.2)
    """SSD variances of the centre and size offsets."""
    depth_variance: float = 0.2
    """Variance of the log-depth offset."""
    depth_reference_m: float = 0.5
    """Depth prior: an anchor of ``depth_reference_px`` side predicts this depth at offset 0."""
    depth_reference_px: float = 32.0
    """See ``depth_reference_m``."""
    match_iou: float = 0.5
    """IoU at which an anchor is a positive for a ground-truth box (training)."""
    analysis: AnalysisConfig = field(default_factory=AnalysisConfig)
    """Decoding and pose-set analysis settings (Algorithm 1), see :class:`AnalysisConfig`."""

    def __post_init__(self) -> None:
        if not isinstance(self.num_classes, int) or self.num_classes < 1:
            raise ValueError(f"num_classes={self.num_classes!r}; allowed: an integer >= 1")
        object.__setattr__(self, "class_names", tuple(str(c) for c in self.class_names))
        if len(self.class_names) != self.num_classes:
            raise ValueError(
                f"class_names has {len(self.class_names)} entries {self.class_names!r}; "
                f"allowed: exactly num_classes={self.num_classes}"
            )
        if not isinstance(self.num_hypotheses, int) or not 1 <= self.num_hypotheses <= 256:
            raise ValueError(
                f"num_hypotheses={self.num_hypotheses!r}; allowed: integer in [1, 256]"
            )
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))
        object.__setattr__(
            self, "anchor_sizes", tuple(tuple(float(s) for s in lv) for lv in self.anchor_sizes)
        )
        object.__setattr__(self, "aspect_ratios", tuple(float(r) for r in self.aspect_ratios))
        object.__setattr__(self, "box_variances", tuple(float(v) for v in self.box_variances))
        if not 2 <= len(self.widths) <= 8 or any(w < 4 or w > 1024 for w in self.widths):
            raise ValueError(
                f"widths={self.widths!r}; allowed: 2 to 8 stage widths, each in [4, 1024]"
            )
        check_range("head_width", self.head_width, 4, 1024)
        object.__setattr__(self, "pose_hidden", tuple(int(w) for w in self.pose_hidden))
        if len(self.pose_hidden) > 4 or any(not 4 <= w <= 4096 for w in self.pose_hidden):
            raise ValueError(
                f"pose_hidden={self.pose_hidden!r}; allowed: up to 4 layer widths, each in "
                "[4, 4096]"
            )
        if not 1 <= len(self.anchor_sizes) <= len(self.widths):
            raise ValueError(
                f"anchor_sizes has {len(self.anchor_sizes)} levels; allowed: 1 to "
                f"len(widths)={len(self.widths)}"
            )
        for level in self.anchor_sizes:
            if not level or any(s <= 0 for s in level):
                raise ValueError(
                    f"anchor_sizes={self.anchor_sizes!r}; allowed: a non-empty tuple of "
                    "positive sizes per level"
                )
        if any(r <= 0 for r in self.aspect_ratios):
            raise ValueError(f"aspect_ratios={self.aspect_ratios!r}; allowed: positive ratios")
        divisor = 2 ** len(self.widths)
        if self.image_size % divisor or not 16 <= self.image_size <= 1024:
            raise ValueError(
                f"image_size={self.image_size!r}; allowed: a multiple of {divisor} "
                "(2 ** len(widths)) in [16, 1024]"
            )
        if len(self.box_variances) != 2 or any(v <= 0 for v in self.box_variances):
            raise ValueError(f"box_variances={self.box_variances!r}; allowed: two positive floats")
        check_range("depth_variance", self.depth_variance, 1e-3, 10.0)
        check_range("depth_reference_m", self.depth_reference_m, 1e-3, 1e3)
        check_range("depth_reference_px", self.depth_reference_px, 1e-3, 1e4)
        check_range("match_iou", self.match_iou, 0.05, 0.95)
        if not isinstance(self.analysis, AnalysisConfig):
            raise ValueError(
                f"analysis={self.analysis!r}; allowed: an AnalysisConfig (or "
                "AnalysisConfig.from_dict of a dict)"
            )
        n_conc = len(self.analysis.density_concentration)
        if n_conc and n_conc != self.num_classes:
            raise ValueError(
                f"analysis.density_concentration has {n_conc} entries; allowed: none "
                f"(uncalibrated) or exactly num_classes={self.num_classes}"
            )
        n_uni = len(self.analysis.density_uniform_weight)
        if n_uni and n_uni != self.num_classes:
            raise ValueError(
                f"analysis.density_uniform_weight has {n_uni} entries; allowed: none "
                f"(uncalibrated) or exactly num_classes={self.num_classes}"
            )

    @property
    def strides(self) -> tuple[int, ...]:
        """Stride (pixels) of each feature map that carries anchors."""
        n = len(self.widths)
        return tuple(2 ** (i + 1) for i in range(n - len(self.anchor_sizes), n))

    @property
    def anchors_per_cell(self) -> tuple[int, ...]:
        """Anchor shapes per cell of each feature map."""
        return tuple(len(lv) + len(self.aspect_ratios) for lv in self.anchor_sizes)

    def architecture(self) -> dict[str, Any]:
        """The architecture fields (every field but ``analysis``) as a dict, tuples kept."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "analysis"}

    def with_analysis(self, **changes: Any) -> EstimatorConfig:
        """The same architecture with analysis settings changed (validated together, see
        :meth:`AnalysisConfig.replace`); an architecture field is refused by name."""
        arch = sorted(set(changes) & set(ARCHITECTURE_FIELDS))
        if arch:
            raise ValueError(
                f"cannot change {arch} without retraining: architecture fields (the weights "
                f"depend on them); allowed: the analysis settings {list(ANALYSIS_FIELDS)}"
            )
        return dataclasses.replace(self, analysis=self.analysis.replace(**changes))

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict (tuples become lists), the analysis settings nested under
        ``"analysis"``, with a format version."""
        d = asdict(self)
        d["config_version"] = _CONFIG_VERSION
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EstimatorConfig:
        """Inverse of :meth:`to_dict`; also reads the flat version-1 form of older files (every
        analysis setting at the top level). Missing keys take their defaults; unknown keys
        raise ValueError naming them."""
        data = dict(data)
        version = data.pop("config_version", 2 if "analysis" in data else 1)
        if version not in (1, _CONFIG_VERSION):
            raise ValueError(
                f"EstimatorConfig config_version={version!r}; allowed: 1 (flat) or "
                f"{_CONFIG_VERSION} (nested analysis)"
            )
        known = set(ARCHITECTURE_FIELDS) | (
            {"analysis"} if version == _CONFIG_VERSION else set(ANALYSIS_FIELDS)
        )
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown EstimatorConfig keys {unknown}; allowed: {sorted(known)}")
        if version == 1:
            analysis = {k: data.pop(k) for k in ANALYSIS_FIELDS if k in data}
        else:
            analysis = data.pop("analysis", {})
            if not isinstance(analysis, Mapping):
                raise ValueError(f"analysis={analysis!r}; allowed: a dict of AnalysisConfig keys")
        if "anchor_sizes" in data:
            data["anchor_sizes"] = tuple(tuple(lv) for lv in data["anchor_sizes"])
        for key in ("class_names", "widths", "aspect_ratios", "box_variances", "pose_hidden"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**data, analysis=AnalysisConfig.from_dict(analysis))

    # Flat reads of the analysis settings (``cfg.analysis.<name>``), kept for the callers
    # that predate ``analysis``.
    @property
    def score_threshold(self) -> float:
        """``analysis.score_threshold``."""
        return self.analysis.score_threshold

    @property
    def nms_iou(self) -> float:
        """``analysis.nms_iou``."""
        return self.analysis.nms_iou

    @property
    def pre_nms_top_k(self) -> int:
        """``analysis.pre_nms_top_k``."""
        return self.analysis.pre_nms_top_k

    @property
    def max_detections(self) -> int:
        """``analysis.max_detections``."""
        return self.analysis.max_detections

    @property
    def ambiguity_threshold(self) -> float:
        """``analysis.ambiguity_threshold``."""
        return self.analysis.ambiguity_threshold

    @property
    def meanshift_bandwidth(self) -> float:
        """``analysis.meanshift_bandwidth``."""
        return self.analysis.meanshift_bandwidth

    @property
    def cluster_unambiguous(self) -> bool:
        """``analysis.cluster_unambiguous``."""
        return self.analysis.cluster_unambiguous

    @property
    def mode_check(self) -> ModeCheckName:
        """``analysis.mode_check``."""
        return self.analysis.mode_check

    @property
    def ambiguity_test(self) -> AmbiguityTest:
        """``analysis.ambiguity_test``."""
        return self.analysis.ambiguity_test

    @property
    def equivalence_threshold(self) -> float:
        """``analysis.equivalence_threshold``."""
        return self.analysis.equivalence_threshold

    @property
    def density_concentration(self) -> tuple[float, ...]:
        """``analysis.density_concentration``."""
        return self.analysis.density_concentration

    @property
    def density_uniform_weight(self) -> tuple[float, ...]:
        """``analysis.density_uniform_weight``."""
        return self.analysis.density_uniform_weight

    @property
    def extra(self) -> dict[str, Any]:
        """``analysis.extra``."""
        return self.analysis.extra


ARCHITECTURE_FIELDS: tuple[str, ...] = tuple(
    f.name for f in fields(EstimatorConfig) if f.name != "analysis"
)
"""The fields the weights depend on (every :class:`EstimatorConfig` field but ``analysis``)."""
