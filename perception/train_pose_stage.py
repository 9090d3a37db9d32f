"""Training of the crop pose stage (:mod:`.pose_stage`) with the paper's loss terms.

Per labelled object of the rendered shards: a crop around its (jittered) ground-truth box, the
allocentric rotation target, the encoded depth; M hypotheses of the object's class; per
hypothesis ``L_j = angle_j + lam * smoothL1(depth_j)`` (Eq. 9-10), combined over the
hypotheses that survive hypotheses dropout (p = 0.5, as the paper) by a meta-loss:

* ``wta="relaxed"``: the paper's relaxed winner-takes-all (Eq. 7), epsilon decaying linearly
  from ``epsilon_start`` to ``epsilon_end``;
* ``wta="annealed"``: the evolving WTA of Makansi et al. (CVPR 2019), the k best hypotheses
  all winning, k = M until ``all_win_until`` and falling geometrically to 1 at
  ``single_win_from``.

The shipped protocol (``assets/checkpoints/README.md``) is a recorded departure from the paper's
single relaxed-WTA run, for a reason measured here: WTA is minimised by hypotheses that cover
every pose *the shape* allows, and it does not need the small cue that rules them out (a cup's
handle, a square's marked corner). With the relaxed WTA, even started at epsilon 0.5, the slots
of a marked toy square settled on its four square-symmetric poses (1/8 of 8 valid, median slot
90 deg off) while one hypothesis alone learned the mark (5 deg); on the renders the cup with its
handle seen had 20% of 30 hypotheses valid after 12,000 steps. So the M hypotheses start as
copies of a trained single-hypothesis stage (``init_from`` an M = 1 export: every hypothesis
already reads the cues) and the winners are annealed from all M to one: where the image fixes
the pose they stay together; where it does not, the falling k lets them split over the
equivalent poses. The M = 1 stage is trained exactly as the single-hypothesis baseline.

Crops follow a detector's boxes at inference, so training boxes are jittered (centre and side
by up to ``box_jitter`` of the side). Runs checkpoint every ``checkpoint_interval`` steps
(``checkpoint.save_training_state``: safetensors + JSON, atomic) and resume from the latest.

Devices (:mod:`.device`): the network and the loss run on ``device`` (default ``"auto"``),
the forward pass under ``amp`` autocast; crops, augmentation and every random draw stay on the
CPU, so the samples do not depend on the device. Under ``torchrun`` (``WORLD_SIZE`` = W > 1,
DDP: NCCL on CUDA, gloo on the CPU) each step draws ``batch_size x W`` objects, exactly as one
process with that batch would (the same generators, the same order), and rank ``r`` trains on
the ``r``-th ``batch_size`` of them; the loss is a mean over equal shards and batch-norm
statistics are global, so the averaged gradient is the one-process gradient of the whole
batch. Every rank prepares the whole batch's crops (their random draws are one stream, whose
state the checkpoint keeps), and only rank 0 logs, validates and writes files.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from .checkpoint import latest_training_state, load_training_state, save_training_state
from .collapse import collapse_stats, summarize_collapse
from .config_flags import check_choices, field_docs
from .data import FEATURE_MIN_PIXELS, ShardDataset
from .device import (
    AmpMode,
    autocast,
    check_amp,
    check_device_name,
    convert_sync_batchnorm,
    grad_scaler,
    resolve_amp,
    setup_distributed,
    teardown_distributed,
)
from .loss import (
    WTASchedule,
    hypothesis_dropout_mask,
    meta_loss,
    rotation_angle,
    winner_score_loss,
)
from .pose_stage import (
    CropPoseNet,
    PoseStageConfig,
    allocentric_targets,
    box_depth_prior_m,
    crop_boxes,
    quat_multiply_t,
    resample_slots,
    roi_boxes,
    to_camera,
)
from .train import append_jsonl, cosine_lr, truncate_log

__all__ = [
    "CropSet",
    "PoseStageTrainConfig",
    "evaluate_pose_stage",
    "motion_consistency",
    "object_sampling_probabilities",
    "parse_class_weights",
    "slot_spread",
    "train_dirs",
    "train_pose_stage",
]


def parse_class_weights(text: str) -> dict[str, float]:
    """``"marked_cylinder=3,cup=2"`` -> ``{"marked_cylinder": 3.0, "cup": 2.0}``; ValueError
    naming the bad item (each is NAME=W with W > 0, a name at most once)."""
    if not isinstance(text, str):
        raise ValueError(f"class_weights={text!r}; allowed: a string NAME=W,NAME=W")
    out: dict[str, float] = {}
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        name, sep, value = item.partition("=")
        name = name.strip()
        try:
            w = float(value)
        except ValueError:
            w = float("nan")
        if not sep or not name or not math.isfinite(w) or w <= 0.0 or name in out:
            raise ValueError(
                f"class_weights item {item!r} in {text!r}; allowed: NAME=W with W > 0, each "
                "class at most once (e.g. 'marked_cylinder=3,cup=2')"
            )
        out[name] = w
    return out


def object_sampling_probabilities(
    classes: np.ndarray,
    class_names: Sequence[str],
    class_weights: str,
    feature_pixels: np.ndarray | None = None,
    feature_weight: float = 1.0,
) -> np.ndarray | None:
    """Per training object, its probability of being drawn under ``class_weights`` and
    ``feature_weight`` (:class:`PoseStageTrainConfig`; the two multiply); None when every
    object is equally likely (no weights), which keeps the uniform draw of the runs made
    before the options. ``feature_pixels``: the objects' visible feature pixels
    (:class:`~ambigrasp.perception.data.Sample`'s ``feature_pixels``), needed when
    ``feature_weight`` != 1. ValueError names a weighted class the data does not have, or
    a feature weight the data cannot apply."""
    weights = parse_class_weights(class_weights)
    unknown = sorted(set(weights) - set(class_names))
    if unknown:
        raise ValueError(
            f"class_weights names {unknown}, not classes of the training data; allowed: "
            f"{list(class_names)}"
        )
    if not weights and feature_weight == 1.0:
        return None
    per_class = np.array([weights.get(n, 1.0) for n in class_names], dtype=np.float64)
    p = per_class[np.asarray(classes, dtype=np.int64)]
    if feature_weight != 1.0:
        if feature_pixels is None:
            raise ValueError(
                f"feature_weight={feature_weight!r} needs training shards with "
                "'feature_pixels' (rendered by this version's render-dataset); allowed: 1 "
                "for shards without them"
            )
        seen = np.asarray(feature_pixels) >= FEATURE_MIN_PIXELS
        p = np.where(seen, p * feature_weight, p)
    return p / p.sum()


@dataclass(frozen=True)
class PoseStageTrainConfig:
    """Settings of one pose-stage training run (field docstrings are the CLI's ``--help``,
    :mod:`.config_flags`)."""

    num_hypotheses: int = 30
    """M, hypotheses per detection (1 = the single-hypothesis baseline)."""
    steps: int = 12000
    """Optimizer steps."""
    batch_size: int = 64
    """Object crops per step."""
    lr: float = 1e-3
    """Adam learning rate, 2% linear warm-up then cosine decay to 5% of it."""
    wta: WTASchedule = "relaxed"
    """Meta-loss: ``"relaxed"`` WTA (Eq. 7, the paper) or ``"annealed"`` (EWTA, Makansi et
    al. 2019: the top-k hypotheses all win, k halving from M to 1 over the first half)."""
    all_win_until: float = 0.0
    """``"annealed"``: fraction of training in which every hypothesis wins (each then learns
    the pose as a single one would, subtle cues included) before k starts to fall."""
    single_win_from: float = 0.5
    """``"annealed"``: fraction of training from which one hypothesis wins (k falls
    geometrically from M to 1 between ``all_win_until`` and this)."""
    wta_soft_deg: float = 10.0
    """``"relaxed"``, > 0: the winner term of Eq. 7 becomes the mean of the hypotheses' losses
    weighted by their responsibilities ``softmax_j(-(L_j / s)^2 / 2)``, s this many degrees
    (``loss.meta_loss``'s ``soft_scale``; no gradient through the weights): all the slots
    within ~s of the label are pulled to it, not only the nearest, so the slots of a view that
    fixes the pose regress it together instead of being left ~10 deg apart by the one winner
    each step has; slots at another pose the view allows (tens of degrees away) get nothing.
    The default 10 is the shipped protocol's; 0: the paper's hard minimum. Inert for M = 1
    and for ``"annealed"`` (its top-k winners are a hard choice by design)."""
    epsilon_start: float = 0.5
    """Relaxed-WTA weight of the losing hypotheses (Eq. 7) at the first step."""
    epsilon_end: float = 0.01
    """... and at the last step, linearly in between (paper: 0.01)."""
    dropout_p: float = 0.5
    """Hypotheses dropout probability (paper: 0.5)."""
    lam: float = 3.0
    """Depth weight of Eq. 10 (paper: 3)."""
    slot_scores: bool = True
    """M > 1: learn a score per slot, the probability that it is the winner (the hypothesis
    nearest the label, over all M), by cross-entropy; the pipeline resamples the hypotheses by
    it. Without it a slot that explains other views but not this one still counts as a
    hypothesis here (the relaxed WTA gives such slots no reason to move)."""
    score_weight: float = 0.1
    """Weight of the score cross-entropy beside the meta-loss."""
    box_jitter: float = 0.08
    """Crop centre and side jitter, a fraction of the box side (detector boxes are not exact)."""
    roi_size: int = 0
    """> 0: the pose stage crops region-of-interest renders of each box's window drawn at this
    many px (``PoseStageConfig.roi_size``; the training shards must carry them:
    ``render-dataset --roi-size``) instead of the perception image; 0: the image."""
    roi_margin: float = 0.15
    """With ``roi_size``: the window's margin around the crop (``PoseStageConfig.roi_margin``;
    at least ``box_jitter / 2 + box_jitter / 1.25``)."""
    class_weights: str = ""
    """Relative sampling weights of classes, ``"name=w,name=w"`` (unnamed classes 1): each
    object of a class of weight w is drawn w times as often, for objects whose pose hangs on a
    small cue (the marked cylinder's mark). Empty: every training object equally likely."""
    feature_weight: float = 1.0
    """Relative sampling weight of the views whose feature part (the cup's handle, the marked
    cylinder's mark) shows on at least ``FEATURE_MIN_PIXELS`` (3) pixels of the image, the
    ground truth's own threshold for "seen" (multiplies ``class_weights``): those views are the
    unambiguous ones of objects that are otherwise symmetric, and where the feature is a sliver
    they are rare and the pose hangs on a few pixels. Needs shards with ``feature_pixels``. 1:
    off."""
    consistency_weight: float = 0.0
    """Weight of the motion-consistency term (needs training shards rendered in pairs,
    ``render-dataset --pair-turn-deg``): half of each batch are pairs of crops of one object
    turned by a known rotation D between the two renders (from their two labels, no symmetry
    knowledge), and every slot of the second crop is pulled to D times the same slot of the
    first. The meta-loss alone is as low for slots that stand apart about a symmetry axis
    whatever the view as for slots that follow the object's turn; this asks each slot to
    follow it. 0: off (the paper's loss alone)."""
    consistency_scale_deg: float = 15.0
    """Scale tau of the consistency term's robust penalty ``tau (1 - exp(-angle / tau))``:
    near-linear below tau, flat far above it, so the few pairs that straddle a slot's
    unavoidable jump between two equivalent poses (e.g. 60 deg on a 6-fold part) cost at most
    tau."""
    consistency_gate_deg: float = 0.0
    """> 0: weight each pair's consistency by ``exp(-((s_a - s_b) / gate)^2)``, ``s`` the RMS
    angle of a crop's slots about their mean (no gradient). The term assumes the set of poses
    the image allows turns with the object, which fails where the turn shows or hides a cue (a
    cup's handle coming into view: one pose on the second crop, a circle of them on the first);
    there the estimator's own slot sets differ in spread, and the pair is left out. 0: every
    pair counts."""
    consistency_min_spread_deg: float = 20.0
    """> 0: weight each pair's consistency also by ``1 - exp(-(min(s_a, s_b) / s0)^2)``, ``s0``
    this value (no gradient): the term is for slot sets spread along a symmetry, and on
    collapsed sets (an unambiguous view, spread of a few degrees) it only adds noise to the
    regression the meta-loss's winner is trained by, so such pairs are left out. The default
    20 is the shipped protocol's (without it, ``consistency_weight`` 5 cost the unambiguous
    validation views 16 points); 0: every pair counts. Inert while ``consistency_weight`` is 0."""
    checkpoint_interval: int = 500
    """Steps between training checkpoints (and at the end)."""
    eval_interval: int = 2000
    """Steps between validations on the validation crops (and at the end)."""
    log_interval: int = 100
    """Steps between training-metric lines in ``metrics.jsonl``."""
    val_objects: int = 600
    """Validation objects used (the first ones of the validation set)."""
    seed: int = 0
    """Seed of initialisation, sampling, augmentation and dropout."""
    init_from: str = ""
    """An exported estimator (stem) whose pose stage starts the run: the same architecture, or
    the same with M = 1, whose one hypothesis then starts all M (plus ``init_noise``); empty =
    random initialisation. A resumed run continues from its own checkpoint instead."""
    init_noise: float = 0.05
    """Std of the noise added to the copied predictor bias when an M = 1 stage starts M
    hypotheses (breaks their tie)."""
    threads: int = 1
    """torch intra-op threads."""
    device: str = "auto"
    """Where the network trains: ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"`` or
    ``"cuda:N"`` (under torchrun ``"auto"``/``"cuda"`` take the GPU of ``LOCAL_RANK``)."""
    amp: AmpMode = "auto"
    """Mixed precision: ``"auto"`` (bf16 autocast on CUDA, off on the CPU), ``"off"``,
    ``"bf16"`` or ``"fp16"`` (CUDA, with loss scaling)."""

    def __post_init__(self) -> None:
        checks: list[tuple[str, bool, str]] = [
            ("num_hypotheses", 1 <= self.num_hypotheses <= 256, "[1, 256]"),
            ("steps", self.steps >= 1, ">= 1"),
            ("batch_size", self.batch_size >= 1, ">= 1"),
            ("lr", 0.0 < self.lr < 1.0, "(0, 1)"),
            ("wta_soft_deg", 0.0 <= self.wta_soft_deg <= 90.0, "[0, 90]"),
            ("epsilon_start", 0.0 <= self.epsilon_start <= 0.5, "[0, 0.5]"),
            ("epsilon_end", 0.0 <= self.epsilon_end <= 0.5, "[0, 0.5]"),
            ("dropout_p", 0.0 <= self.dropout_p < 1.0, "[0, 1)"),
            ("lam", self.lam >= 0.0, ">= 0"),
            ("score_weight", self.score_weight >= 0.0, ">= 0"),
            ("feature_weight", 0.0 < self.feature_weight <= 100.0, "(0, 100]"),
            ("consistency_weight", self.consistency_weight >= 0.0, ">= 0"),
            ("consistency_scale_deg", 0.0 < self.consistency_scale_deg <= 180.0, "(0, 180]"),
            ("consistency_gate_deg", self.consistency_gate_deg >= 0.0, ">= 0"),
            ("consistency_min_spread_deg", self.consistency_min_spread_deg >= 0.0, ">= 0"),
            (
                "batch_size",
                self.consistency_weight == 0.0 or self.batch_size % 2 == 0,
                "even when consistency_weight > 0 (pairs of crops)",
            ),
            ("all_win_until", 0.0 <= self.all_win_until < 1.0, "[0, 1)"),
            (
                "single_win_from",
                self.all_win_until <= self.single_win_from <= 1.0,
                "[all_win_until, 1]",
            ),
            ("box_jitter", 0.0 <= self.box_jitter <= 0.5, "[0, 0.5]"),
            ("roi_size", self.roi_size == 0 or 16 <= self.roi_size <= 512, "0 or [16, 512]"),
            ("roi_margin", 0.0 <= self.roi_margin <= 0.5, "[0, 0.5]"),
            ("checkpoint_interval", self.checkpoint_interval >= 1, ">= 1"),
            ("eval_interval", self.eval_interval >= 1, ">= 1"),
            ("log_interval", self.log_interval >= 1, ">= 1"),
            ("val_objects", self.val_objects >= 1, ">= 1"),
            ("threads", self.threads >= 1, ">= 1"),
            ("init_noise", 0.0 <= self.init_noise <= 1.0, "[0, 1]"),
        ]
        check_choices(self)  # wta, amp: their Literal sets
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"{name}={getattr(self, name)!r}; allowed: {allowed}")
        check_device_name(self.device)
        check_amp(self.amp)
        parse_class_weights(self.class_weights)

    @classmethod
    def field_help(cls) -> dict[str, str]:
        """Field name -> its docstring (for ``--help``, see :mod:`.config_flags`)."""
        return dict(field_docs(cls))


class CropSet:
    """Every labelled object of a shard directory, held in memory for crop training.

    ``images`` ``(S, H, W, 3)`` uint8 and ``K`` ``(S, 3, 3)`` per image; per object ``image``
    (its image's index), ``classes``, ``boxes`` (xyxy px), ``centers_px``, ``quaternions``
    (camera frame), ``depths_m``; with ground truth also ``ambiguous`` and the equivalent poses
    (``equivalent`` rows ``[eq_offsets[i], eq_offsets[i + 1])`` for object i). ``partner``
    (per object) is, for shards rendered in pairs (``render-dataset --pair-turn-deg``), the
    index of the same object in the pair's other image, else -1; ``pair_first`` marks the
    objects of each pair's first image.
    """

    def __init__(self, directory: str | Path, max_objects: int | None = None) -> None:
        data = ShardDataset(directory)
        self.class_names = list(data.class_names)
        self.pair_turn_deg = float(data.meta.get("pair_turn_deg", 0.0))
        source: list[int] = []  # dataset index of each kept image
        first_object: list[int] = []
        images, ks = [], []
        per: dict[str, list[Any]] = {
            k: [] for k in ("image", "classes", "boxes", "centers_px", "quaternions", "depths_m")
        }
        amb: list[bool] = []
        eq: list[np.ndarray] = []
        rois: list[np.ndarray] = []
        windows: list[np.ndarray] = []
        features: list[np.ndarray] = []
        has_gt = True
        count = 0
        for i in range(len(data)):
            s = data[i]
            n = len(s["classes"])
            if n == 0:
                continue
            images.append(s["image"])
            ks.append(s["K"])
            source.append(i)
            first_object.append(count)
            img = len(images) - 1
            per["image"].append(np.full(n, img, np.int64))
            for key in ("classes", "boxes", "centers_px", "quaternions", "depths_m"):
                per[key].append(np.asarray(s[key]))
            if "roi_images" in s:
                rois.append(np.asarray(s["roi_images"]))
                windows.append(np.asarray(s["roi_windows"], np.float32))
            if "feature_pixels" in s:
                features.append(np.asarray(s["feature_pixels"], np.int32))
            if "ambiguous" in s and "equivalent_quaternions" in s:
                off = s["equivalent_offsets"]
                amb.extend(bool(a) for a in s["ambiguous"])
                for j in range(n):
                    e = s["equivalent_quaternions"][off[j] : off[j + 1]]
                    eq.append(np.concatenate([s["quaternions"][j : j + 1], e]).astype(np.float32))
            else:
                has_gt = False
            count += n
            if max_objects is not None and count >= max_objects:
                break
        if not images:
            raise ValueError(f"{directory} holds no labelled object; allowed: shards with objects")
        self.images = np.stack(images)
        self.K = np.stack(ks).astype(np.float64)
        for key, parts in per.items():
            setattr(self, key, np.concatenate(parts))
        self.roi_size = int(data.meta.get("roi_size", 0))
        self.roi_context = float(data.meta.get("roi_context", 0.0))
        self.roi_margin = float(data.meta.get("roi_margin", 0.0))
        self.roi_images: np.ndarray | None = None
        self.roi_windows: np.ndarray | None = None
        if self.roi_size:
            if len(rois) != len(images):
                raise ValueError(
                    f"{directory}: meta says roi_size={self.roi_size} but some shards lack "
                    "roi_images; allowed: shards written by one render-dataset --roi-size run"
                )
            self.roi_images = np.concatenate(rois)
            self.roi_windows = np.concatenate(windows)
        # Shards rendered before the label have none: then None (feature_weight refuses them).
        self.feature_pixels: np.ndarray | None = (
            np.concatenate(features) if len(features) == len(images) else None
        )
        self.has_ground_truth = has_gt and bool(eq)
        if self.has_ground_truth:
            self.ambiguous = np.asarray(amb, dtype=bool)
            self.equivalent = np.concatenate(eq)
            self.eq_offsets = np.concatenate([[0], np.cumsum([len(e) for e in eq])])
        self.partner = np.full(len(self.classes), -1, np.int64)
        self.pair_first = np.zeros(len(self.classes), bool)
        if self.pair_turn_deg > 0.0:
            counts = np.bincount(self.image, minlength=len(images))
            by_source = {src: k for k, src in enumerate(source)}
            for k, src in enumerate(source):
                other = by_source.get(src + 1) if src % 2 == 0 else None
                if other is None or counts[other] != counts[k]:
                    continue  # the renderer labels the same objects in both images
                a = np.arange(first_object[k], first_object[k] + counts[k])
                b = np.arange(first_object[other], first_object[other] + counts[other])
                if not np.array_equal(self.classes[a], self.classes[b]):
                    raise ValueError(
                        f"{directory}: images {src} and {src + 1} of a pair label different "
                        "objects; allowed: shards written by render-dataset --pair-turn-deg"
                    )
                self.partner[a], self.partner[b] = b, a
                self.pair_first[a] = True
        if max_objects is not None:
            self.truncate(max_objects)

    image: np.ndarray
    partner: np.ndarray
    pair_first: np.ndarray
    classes: np.ndarray
    boxes: np.ndarray
    centers_px: np.ndarray
    quaternions: np.ndarray
    depths_m: np.ndarray

    def truncate(self, n: int) -> None:
        """Keep the first ``n`` objects."""
        for key in ("image", "classes", "boxes", "centers_px", "quaternions", "depths_m"):
            setattr(self, key, getattr(self, key)[:n])
        if self.roi_images is not None and self.roi_windows is not None:
            self.roi_images, self.roi_windows = self.roi_images[:n], self.roi_windows[:n]
        if self.feature_pixels is not None:
            self.feature_pixels = self.feature_pixels[:n]
        partner = self.partner[:n]
        self.partner = np.where((partner >= 0) & (partner < n), partner, -1)
        self.pair_first = self.pair_first[:n] & (self.partner >= 0)
        if self.has_ground_truth:
            self.ambiguous = self.ambiguous[:n]
            self.eq_offsets = self.eq_offsets[: n + 1]

    @classmethod
    def concatenate(cls, sets: Sequence[CropSet]) -> CropSet:
        """One set holding the objects of ``sets`` in order (several shard directories trained
        on as one: e.g. the main shards and a render of the objects whose cue is rare).
        ValueError names what differs: class names or the windows' settings; pairs stay
        pairs; ``feature_pixels`` is kept only when every set has it, ground truth likewise."""
        if not sets:
            raise ValueError("no crop sets to concatenate; allowed: one or more")
        first = sets[0]
        if len(sets) == 1:
            return first
        for other in sets[1:]:
            for key in ("class_names", "roi_size", "roi_context", "roi_margin"):
                if getattr(other, key) != getattr(first, key):
                    raise ValueError(
                        f"training shard directories differ in {key}: "
                        f"{getattr(first, key)!r} and {getattr(other, key)!r}; allowed: "
                        "directories rendered with the same classes and window settings"
                    )
        out = cls.__new__(cls)
        out.class_names = list(first.class_names)
        out.pair_turn_deg = max(s.pair_turn_deg for s in sets)
        out.roi_size, out.roi_context, out.roi_margin = (
            first.roi_size,
            first.roi_context,
            first.roi_margin,
        )
        image_base = np.cumsum([0] + [len(s.images) for s in sets[:-1]])
        object_base = np.cumsum([0] + [len(s) for s in sets[:-1]])
        out.images = np.concatenate([s.images for s in sets])
        out.K = np.concatenate([s.K for s in sets])
        out.image = np.concatenate([s.image + b for s, b in zip(sets, image_base, strict=True)])
        for key in ("classes", "boxes", "centers_px", "quaternions", "depths_m", "pair_first"):
            setattr(out, key, np.concatenate([getattr(s, key) for s in sets]))
        out.partner = np.concatenate(
            [
                np.where(s.partner >= 0, s.partner + b, -1)
                for s, b in zip(sets, object_base, strict=True)
            ]
        )
        out.roi_images = out.roi_windows = None
        if first.roi_size:  # every set has its renders (CropSet refuses shards without them)
            out.roi_images = np.concatenate(
                [s.roi_images for s in sets if s.roi_images is not None]
            )
            out.roi_windows = np.concatenate(
                [s.roi_windows for s in sets if s.roi_windows is not None]
            )
        features = [s.feature_pixels for s in sets if s.feature_pixels is not None]
        out.feature_pixels = np.concatenate(features) if len(features) == len(sets) else None
        out.has_ground_truth = all(s.has_ground_truth for s in sets)
        if out.has_ground_truth:
            out.ambiguous = np.concatenate([s.ambiguous for s in sets])
            out.equivalent = np.concatenate([s.equivalent for s in sets])
            eq_base = np.cumsum([0] + [s.eq_offsets[-1] for s in sets[:-1]])
            out.eq_offsets = np.concatenate(
                [[0]] + [s.eq_offsets[1:] + b for s, b in zip(sets, eq_base, strict=True)]
            )
        return out

    def __len__(self) -> int:
        return int(self.classes.shape[0])

    def equivalents(self, i: int) -> np.ndarray:
        """``(E, 4)`` the ground truth of object ``i`` and its equivalent poses, camera frame."""
        return self.equivalent[self.eq_offsets[i] : self.eq_offsets[i + 1]]


def _photometric(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Batched colour jitter (brightness, contrast, per-channel gain), occasional blur and
    noise on ``(N, 3, S, S)`` crops in [-1, 1] (as ``data.augment_image``, on crops)."""
    n = x.shape[0]

    def u(*shape: int, lo: float, hi: float) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(*shape, generator=gen)

    x = (x + 1.0) * u(n, 1, 1, 1, lo=0.75, hi=1.25) - 1.0
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = (x - mean) * u(n, 1, 1, 1, lo=0.75, hi=1.25) + mean
    x = x * u(n, 3, 1, 1, lo=0.92, hi=1.08)
    blur = torch.rand(n, generator=gen) < 0.3
    if blur.any():
        k = torch.tensor([0.25, 0.5, 0.25])
        k2 = (k[:, None] * k[None, :]).expand(3, 1, 3, 3)
        x[blur] = F.conv2d(F.pad(x[blur], (1, 1, 1, 1), mode="replicate"), k2, groups=3)
    x = x + torch.randn(x.shape, generator=gen) * u(n, 1, 1, 1, lo=0.0, hi=0.05)
    return x.clamp(-1.0, 1.0)


def _inputs(
    crops: CropSet,
    index: np.ndarray,
    cfg: PoseStageConfig,
    jitter: float,
    gen: torch.Generator | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Crops, classes, allocentric targets and encoded depths of objects ``index``; with
    ``cfg.roi_size`` the crops come from the objects' region-of-interest renders (the boxes
    placed in their windows' pixels), as the pipeline crops them (:func:`check_roi_data`)."""
    img_idx = crops.image[index]
    boxes = torch.from_numpy(crops.boxes[index].astype(np.float32))
    if jitter > 0.0 and gen is not None:
        side = torch.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
        shift = (torch.rand(len(index), 2, generator=gen) * 2 - 1) * jitter * side[:, None]
        scale = 1.0 + (torch.rand(len(index), generator=gen) * 2 - 1) * jitter
        c = 0.5 * (boxes[:, :2] + boxes[:, 2:]) + shift
        half = 0.5 * (boxes[:, 2:] - boxes[:, :2]) * scale[:, None]
        boxes = torch.cat([c - half, c + half], dim=1)
    if cfg.roi_size:
        assert crops.roi_images is not None and crops.roi_windows is not None
        renders = torch.from_numpy(crops.roi_images[index]).permute(0, 3, 1, 2).float()
        windows = torch.from_numpy(crops.roi_windows[index].astype(np.float64))
        inner = roi_boxes(boxes.double(), windows, cfg.roi_size).float()
        x, _ = crop_boxes(
            renders / 127.5 - 1.0, torch.arange(len(index)), inner, cfg.crop_size, cfg.context
        )
        side_px = torch.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]).clamp(min=1.0)
    else:
        uniq, inv = np.unique(img_idx, return_inverse=True)
        images = torch.from_numpy(crops.images[uniq]).permute(0, 3, 1, 2).float() / 127.5 - 1.0
        x, side_px = crop_boxes(
            images, torch.from_numpy(inv.astype(np.int64)), boxes, cfg.crop_size, cfg.context
        )
    K = torch.from_numpy(crops.K[img_idx])
    centers = torch.from_numpy(crops.centers_px[index].astype(np.float32))
    q = torch.from_numpy(crops.quaternions[index].astype(np.float32))
    q_allo = allocentric_targets(K, centers, q, cfg.allocentric).float()
    prior = box_depth_prior_m(K[:, 0, 0].float(), side_px, cfg.size_reference_m)
    depth = torch.from_numpy(crops.depths_m[index].astype(np.float32))
    d_enc = torch.log(depth / prior) / cfg.depth_variance
    cls = torch.from_numpy(crops.classes[index].astype(np.int64))
    return x, cls, q_allo, d_enc


def check_roi_data(crops: CropSet, cfg: PoseStageConfig, jitter: float, where: str) -> None:
    """ValueError unless ``crops`` carry the region-of-interest renders that a pose stage
    ``cfg`` with ``roi_size`` > 0 crops: the same size and window geometry as the pipeline
    renders at inference, with a margin that holds crops jittered by ``jitter``."""
    if not cfg.roi_size:
        return
    if crops.roi_images is None:
        raise ValueError(
            f"{where}: roi_size={cfg.roi_size} crops region-of-interest renders, and these "
            f"shards have none; allowed: shards from `ambigrasp render-dataset --roi-size "
            f"{cfg.roi_size} --roi-context {cfg.context:g} --roi-margin {cfg.roi_margin:g}`"
        )
    got = (crops.roi_size, crops.roi_context, crops.roi_margin)
    want = (cfg.roi_size, cfg.context, cfg.roi_margin)
    if not np.allclose(got, want):
        raise ValueError(
            f"{where}: the shards' renders have (roi_size, context, margin) = {got}; allowed: "
            f"{want}, the pose stage's (the pipeline renders its windows so)"
        )
    need = jitter / 2 + jitter / cfg.context
    if cfg.roi_margin + 1e-9 < need:
        raise ValueError(
            f"roi_margin={cfg.roi_margin:g} cannot hold crops jittered by box_jitter={jitter:g}; "
            f"allowed: roi_margin >= {need:.3f} (box_jitter / 2 + box_jitter / context)"
        )


def predict_crops(
    net: CropPoseNet, crops: CropSet, index: np.ndarray, batch: int = 256, resample: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame ``(N, M, 4)`` hypotheses and ``(N, M)`` depths (m) of objects ``index``
    from crops around their ground-truth boxes (no jitter); with slot scores and
    ``resample`` drawn by the scores as the pipeline does (``pose_stage.resample_slots``),
    else the raw slots."""
    cfg = net.config
    qs, ds = [], []
    net.eval()
    dev = next(net.parameters()).device
    with torch.inference_mode():
        for start in range(0, len(index), batch):
            idx = index[start : start + batch]
            x, cls, _, _ = _inputs(crops, idx, cfg, 0.0, None)
            q_allo, d_enc, logits = net(x.to(dev), cls.to(dev), with_scores=True)
            q_allo, d_enc = q_allo.cpu(), d_enc.cpu()
            if resample and cfg.slot_scores:
                q_allo, d_enc = resample_slots(q_allo, d_enc, logits.cpu())
            K = torch.from_numpy(crops.K[crops.image[idx]])
            centers = torch.from_numpy(crops.centers_px[idx].astype(np.float32))
            qs.append(to_camera(K, centers, q_allo, cfg.allocentric).numpy())
            boxes = crops.boxes[idx]
            side = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
            prior = crops.K[crops.image[idx], 0, 0] * cfg.size_reference_m / np.maximum(side, 1)
            ds.append(prior[:, None] * np.exp(d_enc.numpy() * cfg.depth_variance))
    return np.concatenate(qs), np.concatenate(ds)


def evaluate_pose_stage(net: CropPoseNet, val: CropSet) -> dict[str, Any]:
    """Collapse measures (:mod:`.collapse`) and depth error on ground-truth crops of ``val``,
    per ambiguity class and per object (medians)."""
    if not val.has_ground_truth:
        raise ValueError("the validation set lacks ambiguity ground truth; render it as val/test")
    index = np.arange(len(val))
    q, d = predict_crops(net, val, index)
    stats = [collapse_stats(q[i], val.equivalents(int(i))) for i in index]
    out: dict[str, Any] = {"overall": summarize_collapse(stats, val.ambiguous)}
    if net.config.slot_scores:
        # The slots before resampling by their scores, for comparison.
        q_raw, _ = predict_crops(net, val, index, resample=False)
        raw = [collapse_stats(q_raw[i], val.equivalents(int(i))) for i in index]
        out["overall_raw_slots"] = summarize_collapse(raw, val.ambiguous)
    rel_depth = np.abs(np.median(d, axis=1) - val.depths_m) / val.depths_m
    out["depth_rel_err_median"] = float(np.median(rel_depth))
    out["objects"] = {}
    for c, name in enumerate(val.class_names):
        sel = val.classes == c
        if sel.any():
            out["objects"][name] = summarize_collapse(
                [s for s, k in zip(stats, sel, strict=True) if k], val.ambiguous[sel]
            )
    return out


def motion_consistency(
    q_a: torch.Tensor,
    q_b: torch.Tensor,
    target_a: torch.Tensor,
    target_b: torch.Tensor,
    scale: float,
    gate: float = 0.0,
    min_spread: float = 0.0,
) -> torch.Tensor:
    """Mean robust angle between each slot of the second crops and the same slot of the first
    moved by the pairs' known rotation (:class:`PoseStageTrainConfig.consistency_weight`);
    with ``gate`` > 0 (radians) each pair weighted by how alike its two slot sets' spreads are
    (:class:`PoseStageTrainConfig.consistency_gate_deg`), and with ``min_spread`` > 0
    (radians) by how spread the less spread of the two is
    (:class:`PoseStageTrainConfig.consistency_min_spread_deg`).

    ``q_a``, ``q_b``: ``(N, M, 4)`` unit quaternions of pairs' first and second crops (the same
    frame as the targets); ``target_a``, ``target_b``: ``(N, 4)`` their labels, so that
    ``D = target_b target_a^-1`` is the rotation between the renders (applied on the left: the
    object turns in the camera's or the ray's frame, which leaves its symmetries, applied on the
    right, in place). Penalty ``scale (1 - exp(-angle / scale))`` per slot, radians.
    """
    conj = target_a * target_a.new_tensor([1.0, -1.0, -1.0, -1.0])
    delta = quat_multiply_t(target_b, conj)
    moved = quat_multiply_t(delta[:, None, :], q_a)
    angle = rotation_angle(q_b, moved)
    per_pair = (scale * (1.0 - torch.exp(-angle / scale))).mean(dim=1)
    if gate <= 0.0 and min_spread <= 0.0:
        return per_pair.mean()
    with torch.no_grad():
        s_a, s_b = slot_spread(q_a), slot_spread(q_b)
        weight = torch.ones_like(s_a)
        if gate > 0.0:
            weight = weight * torch.exp(-(((s_a - s_b) / gate) ** 2))
        if min_spread > 0.0:
            weight = weight * -torch.expm1(-((torch.minimum(s_a, s_b) / min_spread) ** 2))
    return (weight * per_pair).mean()


def slot_spread(q: torch.Tensor) -> torch.Tensor:
    """``(N,)`` RMS angle (radians) of ``(N, M, 4)`` unit quaternions about their chordal mean
    (the top eigenvector of the mean outer product, sign-free)."""
    scatter = torch.einsum("nmi,nmj->nij", q, q) / q.shape[1]
    mean = torch.linalg.eigh(scatter).eigenvectors[..., -1]
    return rotation_angle(q, mean[:, None, :]).pow(2).mean(dim=1).sqrt()


def _widened(
    state: Mapping[str, torch.Tensor],
    source: PoseStageConfig,
    arch: PoseStageConfig,
    noise: float,
    seed: int,
) -> dict[str, torch.Tensor]:
    """A pose stage's weights for ``arch``: from M = 1 every slot a copy of the one slot (so
    each starts as the single-hypothesis regression), the biases jittered by ``noise``; score
    logits the source lacks start at 0 (uniform weights), ones ``arch`` lacks are dropped."""
    out = dict(state)
    c, m, p = arch.num_classes, arch.num_hypotheses, arch.outputs_per_slot
    w_src = state["predictor.weight"]
    m_src, p_src = source.num_hypotheses, source.outputs_per_slot
    w = torch.zeros(c, m, p, w_src.shape[1], dtype=w_src.dtype)
    b = torch.zeros(c, m, p, dtype=w_src.dtype)
    keep = min(p, p_src)
    w[..., :keep, :] = w_src.view(c, m_src, p_src, -1)[..., :keep, :].expand(c, m, keep, -1)
    b[..., :keep] = state["predictor.bias"].view(c, m_src, p_src)[..., :keep].expand(c, m, keep)
    if m_src == 1 and m > 1:
        gen = torch.Generator().manual_seed(seed)
        b[..., :4] += noise * torch.randn(c, m, 4, generator=gen)
    out["predictor.weight"] = w.reshape(c * m * p, -1)
    out["predictor.bias"] = b.reshape(-1)
    return out


def _top_k(cfg: PoseStageTrainConfig, step: int, m: int) -> int:
    """Winners per target: 1 for the relaxed WTA; for the annealed one M until
    ``all_win_until``, then geometrically down to 1 at ``single_win_from``."""
    if cfg.wta == "relaxed":
        return 1
    p = step / cfg.steps
    a, b = cfg.all_win_until, cfg.single_win_from
    if p <= a:
        return m
    u = min(1.0, (p - a) / max(b - a, 1e-9))
    return max(1, round(m ** (1.0 - u)))


def _lr_at(cfg: PoseStageTrainConfig, step: int) -> float:
    return cosine_lr(cfg.lr, step, cfg.steps)


def train_dirs(train_dir: str | Path | Sequence[str | Path]) -> list[Path]:
    """The training shard directories of ``train_pose_stage``'s ``train_dir`` (one or a
    sequence); ValueError on an empty sequence."""
    dirs = [Path(train_dir)] if isinstance(train_dir, str | Path) else [Path(d) for d in train_dir]
    if not dirs:
        raise ValueError("train_dir is an empty sequence; allowed: one or more directories")
    return dirs


def train_pose_stage(
    train_dir: str | Path | Sequence[str | Path],
    val_dir: str | Path,
    out_dir: str | Path,
    cfg: PoseStageTrainConfig,
    arch: PoseStageConfig | None = None,
    log: Callable[[str], None] = print,
    stop_after: int | None = None,
) -> tuple[CropPoseNet, dict[str, Any]]:
    """Train (or resume) a pose stage; writes ``out_dir/metrics.jsonl`` and checkpoints.

    ``train_dir``: a shard directory, or several whose objects are trained on as one set
    (:meth:`CropSet.concatenate`; the same classes and window settings).

    ``stop_after`` ends this call after that many steps (checkpointed), as an interruption
    would; calling again resumes. Under ``torchrun`` see the module docstring.

    Returns:
        The trained network (on ``cfg.device``) and the last validation record; on ranks
        other than 0, which do not validate, ``{"step": ..., "rank": ...}`` instead.
    """
    torch.set_num_threads(cfg.threads)
    ctx = setup_distributed(cfg.device)
    try:
        return _train_pose_stage(
            train_dir,
            val_dir,
            Path(out_dir),
            cfg,
            arch,
            log,
            stop_after,
            ctx.rank,
            ctx.world_size,
            ctx.device,
        )
    finally:
        teardown_distributed(ctx)


def _train_pose_stage(
    train_dir: str | Path | Sequence[str | Path],
    val_dir: str | Path,
    out: Path,
    cfg: PoseStageTrainConfig,
    arch: PoseStageConfig | None,
    log: Callable[[str], None],
    stop_after: int | None,
    rank: int,
    world: int,
    device: torch.device,
) -> tuple[CropPoseNet, dict[str, Any]]:
    amp_dtype = resolve_amp(cfg.amp, device)
    train = CropSet.concatenate([CropSet(d) for d in train_dirs(train_dir)])
    val = CropSet(val_dir, max_objects=cfg.val_objects)
    if train.class_names != val.class_names:
        raise ValueError(
            f"train classes {train.class_names} differ from val classes {val.class_names}"
        )
    pairs = cfg.consistency_weight > 0.0
    if pairs and not train.pair_first.any():
        raise ValueError(
            f"consistency_weight={cfg.consistency_weight} needs training shards rendered in "
            f"pairs; {train_dir} has none (allowed: render-dataset --pair-turn-deg D, or "
            "consistency_weight=0)"
        )
    pool = np.flatnonzero(train.pair_first) if pairs else np.arange(len(train))
    draw_p = object_sampling_probabilities(
        train.classes[pool],
        train.class_names,
        cfg.class_weights,
        None if train.feature_pixels is None else train.feature_pixels[pool],
        cfg.feature_weight,
    )
    arch = arch or PoseStageConfig(
        num_classes=len(train.class_names),
        num_hypotheses=cfg.num_hypotheses,
        slot_scores=cfg.slot_scores and cfg.num_hypotheses > 1,
        roi_size=cfg.roi_size,
        roi_margin=cfg.roi_margin,
    )
    check_roi_data(train, arch, cfg.box_jitter, f"training shards {train_dir}")
    check_roi_data(val, arch, 0.0, f"validation shards {val_dir}")
    if arch.num_hypotheses != cfg.num_hypotheses:
        raise ValueError(
            f"arch.num_hypotheses={arch.num_hypotheses} differs from cfg.num_hypotheses="
            f"{cfg.num_hypotheses}; allowed: equal"
        )
    torch.manual_seed(cfg.seed)
    net = CropPoseNet(arch)
    if cfg.init_from:
        from .checkpoint import load_estimator

        source = load_estimator(cfg.init_from).pose_stage
        widen = (
            source is not None
            and dataclasses.replace(
                source.config,
                num_hypotheses=arch.num_hypotheses,
                slot_scores=arch.slot_scores,
                roi_size=arch.roi_size,
                roi_margin=arch.roi_margin,
            )
            == arch
            and source.config.num_hypotheses in (1, arch.num_hypotheses)
        )
        if source is None or (source.config != arch and not widen):
            raise ValueError(
                f"init_from={cfg.init_from!r} has "
                + ("no pose stage" if source is None else f"pose stage {source.config}")
                + f"; allowed: an export whose pose stage is {arch}, or the same with M = 1 "
                "or with(out) slot scores"
            )
        state = source.state_dict()
        if source.config != arch:
            state = _widened(state, source.config, arch, cfg.init_noise, cfg.seed)
        net.load_state_dict(state)
    net.to(device)
    if world > 1:
        convert_sync_batchnorm(net, device)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    scaler = grad_scaler(device, amp_dtype)
    gen = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    out.mkdir(parents=True, exist_ok=True)  # after the data and the start were checked
    metrics_path = out / "metrics.jsonl"
    start = 0
    state_dir = latest_training_state(out)
    if state_dir is not None:
        doc = load_training_state(state_dir, net, opt)
        start = int(doc["step"])
        gen.set_state(torch.tensor(doc["generator"], dtype=torch.uint8))
        rng.bit_generator.state = doc["numpy_rng"]
        if "grad_scaler" in doc and scaler.is_enabled():
            scaler.load_state_dict(doc["grad_scaler"])
        if rank == 0:
            truncate_log(metrics_path, start)
            log(f"resumed from {state_dir} at step {start}")
    model: torch.nn.Module = net
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(
            net, device_ids=[device.index] if device.type == "cuda" else None
        )

    def write(record: Mapping[str, Any]) -> None:
        if rank == 0:
            append_jsonl(metrics_path, record)

    def checkpoint(step: int) -> None:
        if rank != 0:
            return
        extra = {"grad_scaler": scaler.state_dict()} if scaler.is_enabled() else {}
        save_training_state(
            out,
            step,
            net,
            opt,
            {
                "train_config": asdict(cfg),
                "pose_stage": arch.to_dict(),
                "class_names": train.class_names,
                "generator": gen.get_state().tolist(),
                "numpy_rng": rng.bit_generator.state,
                **extra,
            },
        )

    def validate(step: int) -> dict[str, Any]:
        record: dict[str, Any] = {"step": step, "rank": rank}
        if rank == 0:
            record = {"step": step, "val": evaluate_pose_stage(net, val)}
        if world > 1:
            torch.distributed.barrier()
        return record

    last_val: dict[str, Any] = {}
    t0 = time.perf_counter()
    seen = 0
    m = cfg.num_hypotheses
    shard = slice(rank * cfg.batch_size, (rank + 1) * cfg.batch_size)
    stop = cfg.steps if stop_after is None else min(cfg.steps, start + stop_after)
    for step in range(start, stop):
        net.train()
        for g in opt.param_groups:
            g["lr"] = _lr_at(cfg, step)
        # The whole (global) batch is drawn as one process would; this rank trains on its shard.
        draws = cfg.batch_size * world // (2 if pairs else 1)
        if draw_p is None:
            index = pool[rng.integers(0, len(pool), draws)]
        else:
            index = pool[rng.choice(len(pool), draws, p=draw_p)]
        if pairs:  # each pair side by side (2j, 2j + 1), so a rank's shard holds whole pairs
            index = np.stack([index, train.partner[index]], axis=1).reshape(-1)
        x, cls, q_t, d_t = _inputs(train, index, arch, cfg.box_jitter, gen)
        x = _photometric(x, gen)
        if cfg.dropout_p > 0.0 and m > 1:
            active = hypothesis_dropout_mask(len(index), m, cfg.dropout_p, gen)
        else:
            active = torch.ones(len(index), m, dtype=torch.bool)
        x, cls, q_t, d_t, active = (
            t[shard].to(device, non_blocking=True) for t in (x, cls, q_t, d_t, active)
        )
        with autocast(device, amp_dtype):
            q, d, logits = model(x, cls, with_scores=True)
        if amp_dtype is not None:
            q, d, logits = q.float(), d.float(), logits.float()
        angles = rotation_angle(q, q_t[:, None, :])
        depth_err = F.smooth_l1_loss(d, d_t[:, None].expand(-1, m), reduction="none", beta=1.0)
        per_hyp = angles + cfg.lam * depth_err
        eps = cfg.epsilon_start + (cfg.epsilon_end - cfg.epsilon_start) * step / cfg.steps
        top_k = _top_k(cfg, step, m)
        soft = math.radians(cfg.wta_soft_deg) if cfg.wta == "relaxed" else 0.0
        loss = meta_loss(per_hyp, active, eps, cfg.wta, top_k, soft_scale=soft).mean()
        consistency = None
        if pairs:
            consistency = motion_consistency(
                q[0::2],
                q[1::2],
                q_t[0::2],
                q_t[1::2],
                math.radians(cfg.consistency_scale_deg),
                math.radians(cfg.consistency_gate_deg),
                math.radians(cfg.consistency_min_spread_deg),
            )
            loss = loss + cfg.consistency_weight * consistency
        score_ce = None
        if arch.slot_scores:
            # The score learns which slot is nearest the label over all M (the mixture
            # weight the pipeline resamples by), whatever the dropout mask trained.
            score_ce = winner_score_loss(per_hyp, logits)
            loss = loss + cfg.score_weight * score_ce
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()
        seen += len(x)
        done = step + 1
        if done % cfg.log_interval == 0:
            best = angles.detach().min(dim=1).values
            write(
                {
                    "step": done,
                    "loss": float(loss.detach()),
                    "epsilon": eps,
                    "top_k": top_k,
                    "lr": _lr_at(cfg, step),
                    "best_angle_deg_median": float(torch.rad2deg(best).median()),
                    **({"score_ce": float(score_ce.detach())} if score_ce is not None else {}),
                    **(
                        {"consistency_deg": math.degrees(float(consistency.detach()))}
                        if consistency is not None
                        else {}
                    ),
                    "crops_per_s": seen / (time.perf_counter() - t0),
                }
            )
        if done % cfg.checkpoint_interval == 0 or done in (cfg.steps, stop):
            checkpoint(done)
        if done % cfg.eval_interval == 0 or done == cfg.steps:
            last_val = validate(done)
            if rank == 0:
                write(last_val)
                ov = last_val["val"]["overall"]
                log(
                    f"step {done}: "
                    + "; ".join(
                        f"{k} valid {v['valid_fraction']:.2f} spread {v['spread_deg']:.1f} deg "
                        f"sigma2 {v['sigma2_median']:.3f}"
                        for k, v in ov.items()
                        if k != "all"
                    )
                )
    if not last_val:
        last_val = validate(stop)
    net.eval()
    return net, last_val


def config_fields() -> list[str]:
    """Names of :class:`PoseStageTrainConfig`'s fields, in order."""
    return [f.name for f in fields(PoseStageTrainConfig)]
