"""Training loop of the multi-hypothesis estimator (Manhardt et al., ICCV 2019; supplement,
"Implementation Details": Adam, lr 1e-4, epsilon 0.05 -> 0.01, beta 3 -> 10, hypotheses dropout).

Determinism: every random draw of step ``t`` comes from generators seeded by ``(seed, t, rank)``
(the epoch permutation, the augmentation of each sample, the hypotheses dropout), so a run
resumed from a checkpoint repeats the uninterrupted run exactly, and the samples of a step do
not depend on which process or worker loads them.

Devices (:mod:`.device`): the model, the batches and the loss live on
``EstimatorTrainConfig.device``
(default ``"auto"``: CUDA when available); loading, augmentation and target encoding stay on
the CPU, and every random draw comes from CPU generators, so a run's samples and dropout masks
are the same on any device. ``amp`` runs the forward pass under autocast (bf16 by default on
CUDA; fp16 with a ``GradScaler``); the loss is computed in float32. Checkpoints and exports are
written from CPU copies in float32 and resume on any device.

Distributed: under ``torchrun`` (``WORLD_SIZE`` > 1) it uses DDP, NCCL on CUDA and gloo on the
CPU. The global batch of step ``t`` is ``batch_size x WORLD_SIZE`` consecutive positions of the
sample order, rank ``r`` taking the ``r``-th ``batch_size`` of them (a split of every global
batch, not of the dataset: it repeats the one-process order). The loss is normalised by the
positives of the whole global batch, and batch-norm statistics are those of the global batch
(``sync_batchnorm``), so the DDP-averaged gradient is the gradient of one process training on
the global batch. Augmentation follows the global sample index (as in one process); hypotheses
dropout draws from a generator seeded by ``(seed, step, rank)``. Only rank 0 logs, validates
and writes files.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Dataset

from .anchors import box_iou
from .atomic_write import atomic_write_bytes
from .checkpoint import (
    latest_training_state,
    load_estimator,
    load_training_state,
    save_estimator,
    save_training_state,
)
from .config_flags import check_choices
from .data import Batch, Sample, SampleSequence, augment_image, collate
from .device import (
    AmpMode,
    DistributedContext,
    all_reduce_sum,
    autocast,
    check_amp,
    check_device_name,
    convert_sync_batchnorm,
    grad_scaler,
    resolve_amp,
    resolve_device,
    setup_distributed,
    teardown_distributed,
)
from .inference import select_candidates
from .loss import (
    EPSILON_MAX,
    EncodedTargets,
    LossSchedule,
    WTASchedule,
    encode_targets,
    loss_schedule,
    multi_hypothesis_loss,
    rotation_angle,
)
from .model import EstimatorConfig, ModelOutput, MultiHypothesisSSD, preprocess

__all__ = [
    "PRESETS",
    "EstimatorTrainConfig",
    "LRSchedule",
    "PresetName",
    "evaluate",
    "preset",
    "train",
]

PresetName = Literal["smoke", "default", "custom"]
"""Where an :class:`EstimatorTrainConfig`'s values came from (``"custom"``: none of
:data:`PRESETS`)."""
LRSchedule = Literal["constant", "cosine"]
"""Learning-rate schedules of :func:`train` (``EstimatorTrainConfig.lr_schedule``)."""


def __getattr__(name: str) -> Any:
    # The estimator's TrainConfig was renamed (policies.train had a TrainConfig too).
    if name == "TrainConfig":
        warnings.warn(
            "ambigrasp.perception.train.TrainConfig is deprecated: it is "
            "EstimatorTrainConfig now (the policies' is ambigrasp.policies.train."
            "PolicyTrainConfig)",
            DeprecationWarning,
            stacklevel=2,
        )
        return EstimatorTrainConfig
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class EstimatorTrainConfig:
    """Settings of one estimator training run (JSON-serialisable with :meth:`to_dict`; field
    docstrings are ``train-estimator``'s ``--help``)."""

    preset: PresetName = "custom"
    """Name of the preset these values came from."""
    steps: int = 1000
    """Optimizer steps."""
    batch_size: int = 32
    """Images per step and per process."""
    lr: float = 1e-4
    """Adam learning rate (paper: 1e-4)."""
    lr_schedule: LRSchedule = "constant"
    """Constant (paper) or cosine decay to 5% of ``lr`` after a 2% linear warm-up."""
    weight_decay: float = 0.0
    """Adam (L2) weight decay."""
    num_hypotheses: int | None = None
    """M, hypotheses per anchor (1 = the single-hypothesis baseline); overrides the estimator
    config's when given (None: the config's, 30 by default)."""
    wta: WTASchedule = "relaxed"
    """Pose meta-loss: relaxed WTA (Eq. 7, paper) or annealed EWTA (Makansi et al. 2019)."""
    dropout_p: float = 0.5
    """Hypotheses dropout probability (paper: 0.5)."""
    epsilon_start: float = 0.05
    """Relaxed-WTA weight of the losing hypotheses (Eq. 7) at the first step (paper: 0.05)."""
    epsilon_end: float = 0.01
    """... and at the last step, linearly in between (paper: 0.01)."""
    init_from: str | None = None
    """An exported estimator (stem, ``.safetensors`` or ``.json``) whose weights start the
    run (fine-tuning); its architecture must equal the run's. None = random initialisation.
    A resumed run continues from its own checkpoint instead."""
    alpha: float = 1.0
    """Box-fit weight (Eq. 8, paper: 1)."""
    lam: float = 3.0
    """Depth weight (Eq. 10, paper: 3)."""
    augment: bool = True
    """Photometric augmentation of training images (:func:`~.data.augment_image`)."""
    eval_interval: int = 500
    """Steps between validations (and at the end)."""
    checkpoint_interval: int = 500
    """Steps between training checkpoints (and at the end or on a signal)."""
    log_interval: int = 50
    """Steps between training-metric lines in ``metrics.jsonl``."""
    val_images: int = 256
    """Validation images used (the first ones of the validation set)."""
    seed: int = 0
    """Seed of initialisation, sampling, augmentation and dropout."""
    threads: int = 1
    """torch intra-op threads per process (see the note above ``PRESETS``)."""
    num_workers: int = 0
    """DataLoader worker processes (0 loads in the training process)."""
    grad_clip_norm: float = 0.0
    """Clip the gradient norm to this (0 = off, as the paper)."""
    device: str = "auto"
    """``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``; under torchrun
    ``"auto"``/``"cuda"`` take the GPU of ``LOCAL_RANK``."""
    amp: AmpMode = "auto"
    """Mixed precision: ``"auto"`` (bf16 autocast on CUDA, off on the CPU), ``"off"``,
    ``"bf16"`` or ``"fp16"`` (CUDA, with loss scaling)."""
    sync_batchnorm: bool = True
    """Under DDP, batch-norm statistics over the global batch (False: per process, cheaper)."""

    def __post_init__(self) -> None:
        checks: list[tuple[str, bool, str]] = [
            ("steps", self.steps >= 1, ">= 1"),
            ("batch_size", self.batch_size >= 1, ">= 1"),
            ("lr", 0 < self.lr <= 1, "(0, 1]"),
            ("weight_decay", self.weight_decay >= 0, ">= 0"),
            ("dropout_p", 0 <= self.dropout_p < 1, "[0, 1)"),
            ("alpha", self.alpha >= 0, ">= 0"),
            ("lam", self.lam >= 0, ">= 0"),
            ("eval_interval", self.eval_interval >= 1, ">= 1"),
            ("checkpoint_interval", self.checkpoint_interval >= 1, ">= 1"),
            ("log_interval", self.log_interval >= 1, ">= 1"),
            ("val_images", self.val_images >= 0, ">= 0"),
            ("threads", self.threads >= 1, ">= 1"),
            ("num_workers", self.num_workers >= 0, ">= 0"),
            ("grad_clip_norm", self.grad_clip_norm >= 0, ">= 0"),
            ("epsilon_start", 0 <= self.epsilon_start <= EPSILON_MAX, f"[0, {EPSILON_MAX}]"),
            ("epsilon_end", 0 <= self.epsilon_end <= EPSILON_MAX, f"[0, {EPSILON_MAX}]"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"{name}={getattr(self, name)!r}; allowed: {allowed}")
        if self.num_hypotheses is not None and not 1 <= self.num_hypotheses <= 256:
            raise ValueError(f"num_hypotheses={self.num_hypotheses!r}; allowed: None or [1, 256]")
        check_choices(self)  # preset, lr_schedule, wta, amp: their Literal sets
        check_device_name(self.device)
        check_amp(self.amp)
        if not isinstance(self.sync_batchnorm, bool):
            raise ValueError(f"sync_batchnorm={self.sync_batchnorm!r}; allowed: True, False")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EstimatorTrainConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError."""
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(
                f"unknown EstimatorTrainConfig keys {unknown}; allowed: "
                f"{sorted(cls.__dataclass_fields__)}"
            )
        return cls(**data)


# Learning rate, measured here (toy data of tests/perception/toy.py, relaxed WTA, Adam):
#   64 px, M = 6, 300 steps of 16:  lr 1e-3 -> best-hypothesis error 17.5 deg, recall 0.80;
#                                    lr 1e-4 -> 25.9 deg, recall 0.31.
#   128 px, M = 30, 200 steps of 16: lr 1e-3 -> 8.8 deg, val loss 7.2;
#                                    lr 1e-4 -> 15.9 deg, val loss 17.6.
# The paper's 1e-4 suits its long schedules from a pretrained backbone; from scratch on a short
# CPU budget 1e-3 learns faster, so the default preset uses it with a cosine decay to 5e-5.
#
# Threads: one. On these 2 shared cores a 2-thread step measured 3x to 40x slower than a
# 1-thread step whenever other processes were busy (OpenMP threads waiting on each other),
# while one thread alone trains ~150 images/s at 128 px, M = 30, batch 16 when the machine is
# idle. Pass threads=2 on an idle machine, or scale out with torchrun.
PRESETS: dict[str, EstimatorTrainConfig] = {
    # End-to-end check used by the tests: a few seconds.
    "smoke": EstimatorTrainConfig(
        preset="smoke",
        steps=20,
        batch_size=8,
        eval_interval=10,
        checkpoint_interval=10,
        log_interval=5,
        val_images=16,
        threads=1,
    ),
    # The shipped checkpoints: 10,000 steps of 32 images at 128 px (320k images). At ~100-140
    # images/s on one core that is ~40-53 minutes per model; the M = 30 model and its M = 1 twin
    # train side by side, one core each, within the 90-minute budget. 10,000 steps measured
    # better than 5,000 (assets/checkpoints/README.md): val recall 0.891 -> 0.945, median
    # best-hypothesis angle 15.5 -> 12.6 deg, bracket rotation error 54 -> 9 deg.
    "default": EstimatorTrainConfig(
        preset="default",
        steps=10000,
        batch_size=32,
        lr=1e-3,
        lr_schedule="cosine",
        eval_interval=1000,
        checkpoint_interval=250,
        log_interval=50,
        val_images=256,
        threads=1,
    ),
}


def preset(name: str, **overrides: Any) -> EstimatorTrainConfig:
    """A preset by name, with fields replaced by ``overrides``."""
    if name not in PRESETS:
        raise ValueError(f"preset {name!r} is unknown; allowed: {sorted(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)


def _seed_int(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1, np.uint64)[0] >> 1)


class _StepBatches(Dataset[Batch]):
    """Item ``t`` is this rank's batch of global step ``t`` (a deterministic function of
    ``(seed, t, rank)``): sample positions ``t * B * W + r * B + i`` walk through per-epoch
    permutations of the dataset."""

    def __init__(
        self,
        data: SampleSequence,
        batch_size: int,
        world: int,
        rank: int,
        seed: int,
        augment: bool,
    ) -> None:
        self.data = data
        self.n = len(data)
        self.batch_size, self.world, self.rank = batch_size, world, rank
        self.seed, self.augment = seed, augment
        self._perm_epoch = -1
        self._perm = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return 2**62

    def _index(self, position: int) -> int:
        epoch = position // self.n
        if epoch != self._perm_epoch:
            self._perm = np.random.default_rng([self.seed, 1, epoch]).permutation(self.n)
            self._perm_epoch = epoch
        return int(self._perm[position % self.n])

    def __getitem__(self, step: int) -> Batch:
        base = step * self.batch_size * self.world + self.rank * self.batch_size
        samples: list[Sample] = []
        for i in range(self.batch_size):
            s: Sample = {**self.data[self._index(base + i)]}  # a copy: the data stays as is
            if self.augment:
                rng = np.random.default_rng([self.seed, 2, step, self.rank * self.batch_size + i])
                s["image"] = augment_image(np.asarray(s["image"]), rng)
            samples.append(s)
        return collate(samples)


class _StopFlag:
    """Records SIGINT/SIGTERM so the loop can finish the step, checkpoint and return."""

    def __init__(self) -> None:
        self.raised = False
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _StopFlag:
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.raised = True

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _identity(batch: Batch) -> Batch:
    return batch


def _schedule(cfg: EstimatorTrainConfig, step: int, num_hypotheses: int) -> LossSchedule:
    return loss_schedule(
        step / cfg.steps, num_hypotheses, cfg.wta, cfg.epsilon_start, cfg.epsilon_end
    )


def _init_weights(model: MultiHypothesisSSD, est_cfg: EstimatorConfig, source: str) -> None:
    """Copy the weights of the exported estimator ``source`` into ``model`` (fine-tuning)."""
    donor = load_estimator(source)
    mine, theirs = est_cfg.architecture(), donor.config.architecture()
    diff = sorted(k for k in mine if mine[k] != theirs[k])
    if diff:
        raise ValueError(
            f"init_from={source!r} has another architecture: "
            + ", ".join(f"{k}={theirs.get(k)!r} (this run: {mine[k]!r})" for k in diff)
        )
    model.load_state_dict(donor.model.state_dict())


def cosine_lr(lr: float, step: int, steps: int) -> float:
    """A 2% linear warm-up to ``lr``, then cosine decay to 5% of it at ``steps``."""
    warm = max(1, int(0.02 * steps))
    if step < warm:
        return lr * (step + 1) / warm
    t = (step - warm) / max(1, steps - warm)
    return lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * t)))


def _lr_at(cfg: EstimatorTrainConfig, step: int) -> float:
    if cfg.lr_schedule == "constant":
        return cfg.lr
    return cosine_lr(cfg.lr, step, cfg.steps)


def evaluate(
    model: MultiHypothesisSSD,
    data: SampleSequence,
    num_images: int,
    schedule: LossSchedule,
    train_cfg: EstimatorTrainConfig,
    batch_size: int = 32,
) -> dict[str, float]:
    """Validation metrics on the first ``num_images`` samples of ``data`` (no augmentation, no
    hypotheses dropout, the given loss schedule).

    Returns:
        ``loss``, ``loss_class``, ``loss_fit``, ``loss_pose`` (per positive anchor);
        ``best_angle_deg``: mean over positive anchors of the smallest hypothesis rotation
        error to the single ground truth; ``recall``: fraction of ground-truth objects with a
        detection of their class at IoU >= 0.5; ``det_best_angle_deg``: mean over those
        objects of the best hypothesis of their best-IoU detection; ``precision``.
    """
    cfg = model.config
    was_training = model.training
    model.eval()
    # The network runs on its device; the loss and the decoding run on CPU copies (no-ops on
    # the CPU), as the data does.
    device = model.anchors.device
    anchors = model.anchors.cpu()
    depth_anchor = model.depth_anchor_m().cpu()
    n = min(num_images, len(data))
    sums = dict.fromkeys(("loss", "loss_class", "loss_fit", "loss_pose", "angle"), 0.0)
    positives = num_gt = hits = num_det = true_det = 0
    det_angles: list[float] = []
    with torch.inference_mode():
        for start in range(0, n, batch_size):
            batch = collate([data[i] for i in range(start, min(n, start + batch_size))])
            out = _to_cpu(model(preprocess(batch.images.to(device))))
            terms = multi_hypothesis_loss(
                out,
                batch.targets,
                anchors,
                depth_anchor,
                cfg,
                schedule,
                wta=train_cfg.wta,
                alpha=train_cfg.alpha,
                lam=train_cfg.lam,
                dropout_p=0.0,
            )
            p = terms.num_positives
            positives += p
            for key, value in (
                ("loss", terms.total),
                ("loss_class", terms.classification),
                ("loss_fit", terms.fit),
                ("loss_pose", terms.pose),
                ("angle", terms.best_angle_rad),
            ):
                sums[key] += float(value) * p
            cand = select_candidates(out.logits, out.box_offsets, out.center_offsets, anchors, cfg)
            for i, t in enumerate(batch.targets):
                sel = cand.image_index == i
                num_det += int(sel.sum())
                num_gt += t.boxes.shape[0]
                if not bool(sel.any()) or t.boxes.shape[0] == 0:
                    continue
                iou = box_iou(t.boxes, cand.box_xyxy[sel])
                same = t.classes[:, None] == cand.class_id[sel][None, :]
                iou = torch.where(same, iou, torch.zeros_like(iou))
                best_iou, best = iou.max(dim=1)
                found = best_iou >= 0.5
                hits += int(found.sum())
                true_det += int((iou >= 0.5).any(dim=0).sum())
                anchors_sel = cand.anchor_index[sel][best[found]]
                if anchors_sel.numel():
                    q = out.quaternions[i, anchors_sel]  # (F, M, 4)
                    ang = rotation_angle(q, t.quaternions[found][:, None, :]).min(dim=1).values
                    det_angles.extend(ang.tolist())
    if was_training:
        model.train()
    denom = max(positives, 1)
    return {
        "loss": sums["loss"] / denom,
        "loss_class": sums["loss_class"] / denom,
        "loss_fit": sums["loss_fit"] / denom,
        "loss_pose": sums["loss_pose"] / denom,
        "best_angle_deg": math.degrees(sums["angle"] / denom),
        "recall": hits / max(num_gt, 1),
        "precision": true_det / max(num_det, 1),
        "det_best_angle_deg": math.degrees(float(np.mean(det_angles))) if det_angles else 180.0,
        "val_images": float(n),
    }


def _to_cpu(out: ModelOutput) -> ModelOutput:
    return ModelOutput(*(t.cpu() for t in out))


def _float32(out: ModelOutput) -> ModelOutput:
    """Outputs of an autocast forward pass as float32 (the loss is computed in float32)."""
    return ModelOutput(*(t.float() for t in out))


def _encoded_to(enc: EncodedTargets, device: torch.device) -> EncodedTargets:
    if device.type == "cpu":
        return enc
    return dataclasses.replace(
        enc, **{f.name: getattr(enc, f.name).to(device) for f in dataclasses.fields(enc)}
    )


def append_jsonl(path: Path, record: Mapping[str, Any]) -> None:
    """Append ``record`` to the metrics log ``path`` as one JSON line (sorted keys); both
    trainers log this way."""
    with open(path, "a") as f:
        f.write(json.dumps(dict(record), sort_keys=True) + "\n")


def truncate_log(path: Path, step: int) -> None:
    """Drop the metrics log's lines after ``step`` (written after the checkpoint a resume
    starts from), atomically; no log, nothing to do."""
    if not path.exists():
        return
    keep = [
        ln
        for ln in path.read_text().splitlines()
        if ln.strip() and json.loads(ln).get("step", 0) <= step
    ]
    atomic_write_bytes(path, "".join(ln + "\n" for ln in keep).encode())


def train(
    train_cfg: EstimatorTrainConfig,
    est_cfg: EstimatorConfig,
    train_data: SampleSequence,
    val_data: SampleSequence | None,
    out_dir: str | os.PathLike[str],
    resume: bool = False,
    progress: bool = True,
    command: str | None = None,
) -> dict[str, Any]:
    """Train an estimator; returns the final metrics.

    Writes to ``out_dir``: ``metrics.jsonl`` (one JSON object per line: ``kind`` = "train" or
    "val", ``step``, values), ``checkpoints/`` (training state, see
    :func:`~.checkpoint.save_training_state`), ``train_config.json``, and at the end the
    exported ``estimator.safetensors`` + ``estimator.json``.

    Args:
        train_cfg: training settings.
        est_cfg: the estimator architecture (``num_hypotheses`` replaced by
            ``train_cfg.num_hypotheses`` when that is set).
        train_data: any :class:`~.data.SampleSequence` of samples (``len()`` and integer
            indexing), e.g. :class:`~.data.ShardDataset` or :class:`~.data.OnTheFlyDataset`.
        val_data: validation samples, or None.
        out_dir: output directory (created).
        resume: continue from ``out_dir``'s latest checkpoint (bit-for-bit the same run);
            starts afresh when there is none.
        progress: show a tqdm bar (rank 0).
        command: the command line recorded in the export (default ``sys.argv``).

    Returns:
        ``step`` (steps done), ``interrupted`` (a signal stopped it), ``images_per_s``
        (training throughput of this process), ``elapsed_s`` and the last validation metrics
        prefixed ``val_``.

    SIGINT/SIGTERM finish the current step, write a checkpoint and return (``interrupted``).
    """
    from tqdm.auto import tqdm

    if train_cfg.num_hypotheses is not None and train_cfg.num_hypotheses != est_cfg.num_hypotheses:
        est_cfg = dataclasses.replace(est_cfg, num_hypotheses=train_cfg.num_hypotheses)
    if len(train_data) == 0:
        raise ValueError("train_data is empty; allowed: at least one sample")
    torch.set_num_threads(train_cfg.threads)
    ctx = setup_distributed(train_cfg.device)
    try:
        return _train(
            train_cfg,
            est_cfg,
            train_data,
            val_data,
            Path(out_dir),
            resume,
            progress,
            command,
            ctx,
            tqdm,
        )
    finally:
        teardown_distributed(ctx)


def _train(
    train_cfg: EstimatorTrainConfig,
    est_cfg: EstimatorConfig,
    train_data: SampleSequence,
    val_data: SampleSequence | None,
    out: Path,
    resume: bool,
    progress: bool,
    command: str | None,
    ctx: DistributedContext,
    tqdm: Any,
) -> dict[str, Any]:
    rank, world, device = ctx.rank, ctx.world_size, ctx.device
    amp_dtype = resolve_amp(train_cfg.amp, device)
    torch.manual_seed(train_cfg.seed)
    model = MultiHypothesisSSD(est_cfg)
    if train_cfg.init_from is not None:
        _init_weights(model, est_cfg, train_cfg.init_from)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)  # after init_from was read
    # CPU copies for target encoding (the data side); the model's own move with it.
    anchors_cpu = model.anchors.clone()
    depth_anchor_cpu = model.depth_anchor_m()
    model.to(device)
    if world > 1 and train_cfg.sync_batchnorm:
        convert_sync_batchnorm(model, device)
    optimizer = torch.optim.Adam(
        model.parameters(), lr=train_cfg.lr, weight_decay=train_cfg.weight_decay
    )
    scaler = grad_scaler(device, amp_dtype)
    start = 0
    log_path = out / "metrics.jsonl"
    if resume:
        state_dir = latest_training_state(out)
        if state_dir is not None:
            # Loaded from CPU tensors into the model and optimizer where they are: a run
            # checkpointed on one device resumes on another.
            doc = load_training_state(state_dir, model, optimizer)
            if EstimatorConfig.from_dict(doc["est_config"]) != est_cfg:
                raise ValueError(
                    f"{state_dir} was trained with another EstimatorConfig; refusing to resume"
                )
            start = int(doc["step"])
            if "grad_scaler" in doc and scaler.is_enabled():
                scaler.load_state_dict(doc["grad_scaler"])
            if rank == 0:
                truncate_log(log_path, start)
    elif rank == 0 and log_path.exists():
        log_path.unlink()
    if rank == 0:
        doc = {
            "train": train_cfg.to_dict(),
            "estimator": est_cfg.to_dict(),
            "world": world,
            "device": str(device),
            "amp_dtype": None if amp_dtype is None else str(amp_dtype).removeprefix("torch."),
            "backend": ctx.backend,
        }
        atomic_write_bytes(
            out / "train_config.json", json.dumps(doc, indent=2, sort_keys=True).encode()
        )
    net: torch.nn.Module = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    depth_anchor = model.depth_anchor_m()

    batches = _StepBatches(
        train_data, train_cfg.batch_size, world, rank, train_cfg.seed, train_cfg.augment
    )
    loader = DataLoader(
        batches,
        batch_size=None,
        sampler=range(start, train_cfg.steps),
        num_workers=train_cfg.num_workers,
        collate_fn=_identity,  # type: ignore[arg-type]  # batch_size=None: one Batch per item
        pin_memory=device.type == "cuda",
    )
    info = {"train_config": train_cfg.to_dict(), "est_config": est_cfg.to_dict()}

    def checkpoint(step: int) -> None:
        if rank == 0:
            extra = {"grad_scaler": scaler.state_dict()} if scaler.is_enabled() else {}
            save_training_state(out, step, model, optimizer, {**info, **extra})

    last_val: dict[str, float] = {}

    def validate(step: int) -> None:
        nonlocal last_val
        if rank == 0 and val_data is not None and train_cfg.val_images > 0:
            sched = _schedule(train_cfg, step, est_cfg.num_hypotheses)
            last_val = evaluate(model, val_data, train_cfg.val_images, sched, train_cfg)
            append_jsonl(log_path, {"kind": "val", "step": step, **last_val})
        if world > 1:
            dist.barrier()

    bar = tqdm(
        total=train_cfg.steps,
        initial=start,
        disable=not progress or rank != 0,
        desc=f"train M={est_cfg.num_hypotheses}",
        dynamic_ncols=True,
    )
    t0 = time.perf_counter()
    images = 0
    step = start
    interrupted = False
    window: dict[str, Any] = {}
    model.train()
    with _StopFlag() as stop:
        for batch in loader:
            sched = _schedule(train_cfg, step, est_cfg.num_hypotheses)
            for group in optimizer.param_groups:
                group["lr"] = _lr_at(train_cfg, step)
            gen = torch.Generator().manual_seed(_seed_int(train_cfg.seed, 3, step, rank))
            encoded = _encoded_to(
                encode_targets(batch.targets, anchors_cpu, depth_anchor_cpu, est_cfg), device
            )
            x = preprocess(batch.images.to(device, non_blocking=True))
            with autocast(device, amp_dtype):
                output = net(x, pose_index=encoded.pose_index())
            if amp_dtype is not None:
                output = _float32(output)
            terms = multi_hypothesis_loss(
                output,
                batch.targets,
                model.anchors,
                depth_anchor,
                est_cfg,
                sched,
                wta=train_cfg.wta,
                alpha=train_cfg.alpha,
                lam=train_cfg.lam,
                dropout_p=train_cfg.dropout_p,
                generator=gen,
                encoded=encoded,
            )
            loss = terms.total
            if world > 1:
                # The loss is a sum over positives divided by their count; DDP averages the
                # gradients of the ranks. Dividing by the global count instead (times the
                # world size, which DDP's average divides out) makes it the gradient of one
                # process on the global batch, whatever the positives of each shard.
                n_local = terms.num_positives
                count = torch.tensor([float(n_local)], device=device)
                n_global = float(all_reduce_sum(count).item())
                loss = loss * (max(n_local, 1) * world / max(n_global, 1.0))
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            if train_cfg.grad_clip_norm > 0:
                scaler.unscale_(optimizer)
                torch.nn.utils.clip_grad_norm_(model.parameters(), train_cfg.grad_clip_norm)
            scaler.step(optimizer)
            scaler.update()
            step += 1
            images += batch.images.shape[0]
            for key, value in (
                ("loss", terms.total.detach()),
                ("loss_class", terms.classification),
                ("loss_fit", terms.fit),
                ("loss_pose", terms.pose),
                ("best_angle_deg", torch.rad2deg(terms.best_angle_rad)),
            ):
                # Summed where they are (on a GPU: no transfer per step), read at log time.
                window[key] = window.get(key, 0.0) + value.detach().double()
            window["n"] = window.get("n", 0) + 1
            bar.update(1)
            if step % train_cfg.log_interval == 0 or step == train_cfg.steps:
                n = window.pop("n")
                record = {k: float(v) / n for k, v in window.items()}
                window = {}
                rate = images / max(time.perf_counter() - t0, 1e-9)
                bar.set_postfix(loss=f"{record['loss']:.3f}", img_s=f"{rate:.0f}")
                if rank == 0:
                    append_jsonl(
                        log_path,
                        {
                            "kind": "train",
                            "step": step,
                            "lr": _lr_at(train_cfg, step - 1),
                            "epsilon": sched.epsilon,
                            "beta": sched.beta,
                            "top_k": sched.top_k,
                            "images_per_s": rate,
                            **record,
                        },
                    )
            stop_now = stop.raised
            if world > 1:
                flag = all_reduce_sum(torch.tensor([int(stop_now)], device=device))
                stop_now = bool(flag.item())
            if step % train_cfg.eval_interval == 0 or step == train_cfg.steps:
                validate(step)
            if stop_now:
                interrupted = True
                checkpoint(step)
                break
            if step % train_cfg.checkpoint_interval == 0 or step == train_cfg.steps:
                checkpoint(step)
    bar.close()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    elapsed = time.perf_counter() - t0
    result: dict[str, Any] = {
        "step": step,
        "interrupted": interrupted,
        "elapsed_s": elapsed,
        "images_per_s": images / max(elapsed, 1e-9),
        "global_images_per_s": images * world / max(elapsed, 1e-9),
        "world_size": world,
        "rank": rank,
        "device": str(device),
        **{f"val_{k}": v for k, v in last_val.items()},
    }
    if rank == 0 and not interrupted and step == train_cfg.steps:
        save_estimator(model, est_cfg, out / "estimator", metrics=result, command=command)
    if world > 1:
        dist.barrier()
    return result


def train_samples_per_second(
    est_cfg: EstimatorConfig,
    samples: Sequence[Sample],
    steps: int = 5,
    threads: int = 2,
    device: str = "cpu",
    amp: str = "off",
) -> float:
    """Measured training throughput (images/s) on ``samples`` as one batch, for reports: the
    step of :func:`train` (targets encoded on the CPU, forward under ``amp`` autocast on
    ``device``, float32 loss, backward, Adam), without data loading; median of ``steps``
    after two warm-up steps."""
    torch.set_num_threads(threads)
    dev = resolve_device(device)
    amp_dtype = resolve_amp(amp, dev)
    model = MultiHypothesisSSD(est_cfg)
    anchors_cpu, depth_anchor_cpu = model.anchors.clone(), model.depth_anchor_m()
    model = model.to(dev).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    scaler = grad_scaler(dev, amp_dtype)
    batch = collate(samples)
    depth_anchor = model.depth_anchor_m()
    sched = loss_schedule(0.0, est_cfg.num_hypotheses)
    times = []
    for _ in range(steps + 2):
        t = time.perf_counter()
        enc = _encoded_to(
            encode_targets(batch.targets, anchors_cpu, depth_anchor_cpu, est_cfg), dev
        )
        with autocast(dev, amp_dtype):
            out = model(preprocess(batch.images.to(dev)), pose_index=enc.pose_index())
        if amp_dtype is not None:
            out = _float32(out)
        terms = multi_hypothesis_loss(
            out, batch.targets, model.anchors, depth_anchor, est_cfg, sched, encoded=enc
        )
        optimizer.zero_grad()
        scaler.scale(terms.total).backward()
        scaler.step(optimizer)
        scaler.update()
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)
        times.append(time.perf_counter() - t)
    return len(samples) / float(np.median(times[2:]))
