"""Where training and inference run: device names, mixed precision and DDP under ``torchrun``.

Device names are ``"auto"`` (CUDA when torch sees a GPU, else the CPU), ``"cpu"``, ``"cuda"``
(the current GPU; under ``torchrun`` the one of ``LOCAL_RANK``) and ``"cuda:N"``.
:func:`check_device_name` checks the spelling only (configs are written on one machine and
run on another); :func:`resolve_device` also checks that the device exists here.

Mixed precision (:func:`resolve_amp`): ``"auto"`` is bf16 autocast on a CUDA GPU that supports
it and off on the CPU; ``"bf16"`` and ``"fp16"`` ask for one (fp16 only on CUDA, with a
``GradScaler``); ``"off"`` trains in float32. Weights, optimizer state and checkpoints stay
float32 whatever the setting (autocast changes the precision of the operations only).

Distributed data parallel (:func:`setup_distributed`): ``torchrun`` sets ``RANK``,
``WORLD_SIZE`` and ``LOCAL_RANK``; with ``WORLD_SIZE`` > 1 the process group is initialised
with NCCL on CUDA and gloo on the CPU. :func:`convert_sync_batchnorm` makes batch-norm
statistics those of the global batch (``torch.nn.SyncBatchNorm`` on CUDA; on the CPU, where
torch's SyncBatchNorm does not run, :class:`GlooSyncBatchNorm2d`), so that N processes train
as one process with an N times larger batch.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal, cast, get_args

import torch
import torch.distributed as dist
from torch import nn

__all__ = [
    "AMP_MODES",
    "DEVICE_NAMES",
    "AmpMode",
    "DistributedContext",
    "GlooSyncBatchNorm2d",
    "all_reduce_sum",
    "autocast",
    "available_devices",
    "check_amp",
    "check_device_name",
    "convert_sync_batchnorm",
    "resolve_amp",
    "resolve_device",
    "setup_distributed",
    "teardown_distributed",
]

AmpMode = Literal["auto", "off", "bf16", "fp16"]
AMP_MODES: tuple[str, ...] = get_args(AmpMode)
DEVICE_NAMES = ("auto", "cpu", "cuda", "cuda:N")
"""The device names accepted (``N`` a GPU index)."""

_DEVICE_RE = re.compile(r"^(auto|cpu|cuda)(?::(\d+))?$")


def check_device_name(name: object, what: str = "device") -> str:
    """``name`` if it is spelled as a device name (:data:`DEVICE_NAMES`), else ValueError.

    Only the spelling is checked: whether the device exists is :func:`resolve_device`'s
    business, on the machine that runs."""
    if isinstance(name, str):
        match = _DEVICE_RE.match(name)
        if match is not None and (match.group(2) is None or match.group(1) == "cuda"):
            return name
    raise ValueError(f"{what}={name!r}; allowed: 'auto', 'cpu', 'cuda' or 'cuda:N'")


def available_devices() -> list[str]:
    """The devices this process can use: ``"cpu"`` and ``"cuda:0"`` ... ``"cuda:{n-1}"``."""
    n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    return ["cpu", *(f"cuda:{i}" for i in range(n))]


def _no_cuda_reason() -> str:
    if torch.version.cuda is None:
        return f"this torch ({torch.__version__}) is built without CUDA"
    return f"torch {torch.__version__} (CUDA {torch.version.cuda}) sees no GPU"


def resolve_device(name: str, local_rank: int | None = None) -> torch.device:
    """The ``torch.device`` of a device name.

    Args:
        name: ``"auto"``, ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
        local_rank: under ``torchrun``, this process's GPU for ``"auto"`` and ``"cuda"``
            (``LOCAL_RANK``); None = the current GPU (``torch.cuda.current_device()``).

    Raises:
        ValueError: the name is misspelt, or names a GPU this process does not have (the
            message says what is available).
    """
    check_device_name(name)
    kind, _, index = name.partition(":")
    cuda = torch.cuda.is_available()
    if kind == "auto":
        if not cuda:
            return torch.device("cpu")
        kind = "cuda"
    if kind == "cpu":
        return torch.device("cpu")
    if not cuda:
        raise ValueError(
            f"device={name!r}, but {_no_cuda_reason()}; allowed here: 'auto' or 'cpu' "
            f"(available: {available_devices()})"
        )
    count = torch.cuda.device_count()
    if index:
        i = int(index)
    elif local_rank is not None:
        i = local_rank
    else:
        i = torch.cuda.current_device()
    if not 0 <= i < count:
        origin = f"device={name!r}" if index else f"device={name!r} with LOCAL_RANK={i}"
        raise ValueError(f"{origin}: no such GPU; available: {available_devices()}")
    return torch.device("cuda", i)


def check_amp(amp: object) -> AmpMode:
    """``amp`` if it is one of :data:`AMP_MODES`, else ValueError."""
    if amp not in AMP_MODES:
        raise ValueError(f"amp={amp!r}; allowed: {list(AMP_MODES)}")
    return cast(AmpMode, amp)


def _bf16_supported(device: torch.device) -> bool:
    if device.type != "cuda":
        return True
    with torch.cuda.device(device):
        return bool(torch.cuda.is_bf16_supported())


def resolve_amp(amp: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of an ``amp`` setting on ``device`` (None = float32 throughout).

    ``"auto"``: bfloat16 on a CUDA GPU that supports it (Ampere and later; fp16 needs loss
    scaling and bf16 does not), else off: on the CPU the presets, the shipped checkpoints and
    the tests' figures are float32, and what bf16 gains there depends on the CPU's bf16 units
    (training 128 px, M = 30, batch 32, one thread: 134-151 -> 194-203 images/s on an Intel
    Xeon with AMX-BF16; not measured on a CPU without them, which emulates bf16). ``"bf16"``
    asks for it on the CPU too. ``"fp16"`` needs CUDA.

    Raises:
        ValueError: an unknown setting, fp16 off CUDA, or bf16 on a GPU without it.
    """
    check_amp(amp)
    if amp == "off":
        return None
    if amp == "auto":
        ok = device.type == "cuda" and _bf16_supported(device)
        return torch.bfloat16 if ok else None
    if amp == "fp16":
        if device.type != "cuda":
            raise ValueError(
                f"amp='fp16' on device {str(device)!r}; fp16 autocast with loss scaling needs "
                "CUDA; allowed here: 'auto', 'off', 'bf16'"
            )
        return torch.float16
    if not _bf16_supported(device):
        raise ValueError(
            f"amp='bf16' on {str(device)!r}, which does not support bfloat16; allowed here: "
            "'auto', 'off', 'fp16'"
        )
    return torch.bfloat16


def autocast(
    device: torch.device, dtype: torch.dtype | None
) -> contextlib.AbstractContextManager[Any]:
    """``torch.autocast`` on ``device`` with ``dtype``; a no-op context when ``dtype`` is None
    (the float32 path stays exactly what it was without mixed precision)."""
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


def grad_scaler(device: torch.device, dtype: torch.dtype | None) -> torch.amp.GradScaler:
    """A ``GradScaler``, enabled for fp16 only (bf16 has float32's range; float32 needs none).
    A disabled scaler passes ``backward`` and ``step`` straight through."""
    return torch.amp.GradScaler(device.type, enabled=dtype == torch.float16)


@dataclass(frozen=True)
class DistributedContext:
    """This process's place in a (possibly one-process) run."""

    rank: int
    """Global rank (``RANK``), 0 in a single process."""
    world_size: int
    """Processes in the run (``WORLD_SIZE``), 1 in a single process."""
    local_rank: int
    """Rank on this node (``LOCAL_RANK``): the GPU index of ``"auto"``/``"cuda"``."""
    device: torch.device
    """The device this process computes on."""
    backend: str | None
    """``"nccl"`` or ``"gloo"``; None in a single process."""
    owns_group: bool
    """Whether :func:`setup_distributed` initialised the process group (and
    :func:`teardown_distributed` destroys it)."""

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that logs, validates and writes files."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def _env_int(name: str, default: int, minimum: int) -> int:
    raw = os.environ.get(name)
    if raw is None or raw == "":
        return default
    try:
        value = int(raw)
    except ValueError:
        value = minimum - 1
    if value < minimum:
        raise ValueError(f"environment {name}={raw!r}; allowed: an integer >= {minimum}")
    return value


def setup_distributed(device: str = "auto") -> DistributedContext:
    """Read ``torchrun``'s environment and, with ``WORLD_SIZE`` > 1, join the process group.

    The backend is NCCL when this process computes on CUDA, gloo on the CPU. A process group
    already initialised by the caller is used as it is (and left to the caller to destroy).
    Without ``WORLD_SIZE`` (or with 1) nothing is initialised.

    Raises:
        ValueError: a bad ``device`` name or GPU, or ``RANK``/``WORLD_SIZE``/``LOCAL_RANK``
            that are not integers in range.
    """
    world = _env_int("WORLD_SIZE", 1, 1)
    rank = _env_int("RANK", 0, 0)
    local_rank = _env_int("LOCAL_RANK", 0 if world == 1 else rank, 0)
    if rank >= world:
        raise ValueError(f"environment RANK={rank}; allowed: [0, WORLD_SIZE={world})")
    if world == 1:
        return DistributedContext(0, 1, 0, resolve_device(device), None, False)
    dev = resolve_device(device, local_rank=local_rank)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if dist.is_initialized():
        if dist.get_world_size() != world or dist.get_rank() != rank:
            raise ValueError(
                f"the initialised process group has rank {dist.get_rank()} of "
                f"{dist.get_world_size()}, the environment RANK={rank} of WORLD_SIZE={world}"
            )
        return DistributedContext(rank, world, local_rank, dev, dist.get_backend(), False)
    if dev.type == "cuda":
        # device_id binds the NCCL communicator (and barrier()) to this process's GPU.
        dist.init_process_group(backend="nccl", device_id=dev)
        backend = "nccl"
    else:
        dist.init_process_group(backend="gloo")
        backend = "gloo"
    return DistributedContext(rank, world, local_rank, dev, backend, True)


def teardown_distributed(ctx: DistributedContext) -> None:
    """Leave the process group if :func:`setup_distributed` joined it."""
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


@contextlib.contextmanager
def distributed(device: str = "auto") -> Iterator[DistributedContext]:
    """:func:`setup_distributed` ... :func:`teardown_distributed` around a block."""
    ctx = setup_distributed(device)
    try:
        yield ctx
    finally:
        teardown_distributed(ctx)


def all_reduce_sum(value: torch.Tensor) -> torch.Tensor:
    """The sum of ``value`` over the processes (itself in a single process); no gradient."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return value
    out = value.clone()
    dist.all_reduce(out)
    return out


class _AllReduceSum(torch.autograd.Function):
    """Sum over processes whose backward sums the gradients too: every process's output is
    the same sum, so each input's gradient collects every process's loss."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        out = x.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(out)
        return out

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        out = grad.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(out)
        return out


class GlooSyncBatchNorm2d(nn.BatchNorm2d):
    """``BatchNorm2d`` whose training statistics are those of the batch of all processes, for
    CPU (gloo) runs, where ``torch.nn.SyncBatchNorm`` refuses to run.

    Per channel, the processes' sums of ``x - s`` and ``(x - s)^2`` and their element counts
    are added up by one all-reduce (``s`` = the running mean, the same on every process: a
    shift that keeps the one-pass variance accurate); the gradient flows back through the
    same sum. Running statistics follow ``BatchNorm2d`` (unbiased variance, ``momentum``).
    Outside training, or in a single process, it is ``BatchNorm2d``. Same parameters and
    buffers, so its state dict is a ``BatchNorm2d``'s."""

    def forward(self, input: torch.Tensor) -> torch.Tensor:
        if not (
            self.training
            and self.track_running_stats
            and dist.is_available()
            and dist.is_initialized()
            and dist.get_world_size() > 1
        ):
            return super().forward(input)
        assert self.running_mean is not None and self.running_var is not None
        assert self.num_batches_tracked is not None
        x = input.float()
        c = x.shape[1]
        shift = self.running_mean.detach().float().view(1, c, 1, 1)
        xs = x - shift
        count = x.new_full((1,), float(x.numel() // c))
        total = _AllReduceSum.apply(torch.cat([xs.sum((0, 2, 3)), (xs * xs).sum((0, 2, 3)), count]))
        n = total[2 * c]
        mean_s = total[:c] / n
        var = (total[c : 2 * c] / n - mean_s * mean_s).clamp_min(0.0)
        mean = mean_s + shift.view(c)
        with torch.no_grad():
            self.num_batches_tracked.add_(1)
            m = (
                1.0 / float(self.num_batches_tracked)
                if self.momentum is None
                else float(self.momentum)
            )
            unbiased = var.detach() * (n.detach() / (n.detach() - 1.0).clamp_min(1.0))
            self.running_mean.mul_(1.0 - m).add_(mean.detach().to(self.running_mean.dtype), alpha=m)
            self.running_var.mul_(1.0 - m).add_(unbiased.to(self.running_var.dtype), alpha=m)
        y = (x - mean.view(1, c, 1, 1)) * torch.rsqrt(var.view(1, c, 1, 1) + self.eps)
        if self.affine:
            y = y * self.weight.view(1, c, 1, 1) + self.bias.view(1, c, 1, 1)
        return y.to(input.dtype)


def convert_sync_batchnorm(module: nn.Module, device: torch.device) -> nn.Module:
    """``module`` with every ``BatchNorm2d`` computing global-batch statistics under DDP:
    ``torch.nn.SyncBatchNorm`` on CUDA, :class:`GlooSyncBatchNorm2d` on the CPU. Parameters
    and buffers are kept (the same tensors), so optimizers and state dicts are unaffected."""
    if device.type == "cuda":
        return nn.SyncBatchNorm.convert_sync_batchnorm(module)
    for name, child in module.named_children():
        if type(child) is nn.BatchNorm2d:
            new = GlooSyncBatchNorm2d(
                child.num_features,
                child.eps,
                child.momentum,
                child.affine,
                child.track_running_stats,
            )
            new.weight, new.bias = child.weight, child.bias
            new.running_mean, new.running_var = child.running_mean, child.running_var
            new.num_batches_tracked = child.num_batches_tracked
            new.train(child.training)
            setattr(module, name, new)
        else:
            convert_sync_batchnorm(child, device)
    return module
