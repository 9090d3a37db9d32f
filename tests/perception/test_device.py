"""Devices, mixed precision and DDP (perception.device) as far as a CPU-only machine allows:
device-name and amp errors, the torchrun environment, device runs equal to default runs,
checkpoints that resume and load anywhere, and two gloo processes training exactly as one
process with the whole batch."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from toy import TOY_CLASSES, toy_config, toy_sample

from ambigrasp.cli import main
from ambigrasp.perception import load_estimator
from ambigrasp.perception.checkpoint import read_safetensors, save_estimator
from ambigrasp.perception.data import OnTheFlyDataset, write_shard
from ambigrasp.perception.device import (
    GlooSyncBatchNorm2d,
    available_devices,
    check_device_name,
    convert_sync_batchnorm,
    resolve_amp,
    resolve_device,
    setup_distributed,
)
from ambigrasp.perception.inference import Estimator
from ambigrasp.perception.model import MultiHypothesisSSD
from ambigrasp.perception.pose_stage import PoseStageConfig
from ambigrasp.perception.train import TrainConfig, preset, train
from ambigrasp.perception.train_pose_stage import PoseStageTrainConfig, train_pose_stage

HERE = Path(__file__).resolve().parent
TORCHRUN_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


@pytest.fixture
def no_cuda(monkeypatch: pytest.MonkeyPatch) -> None:
    """This process sees no GPU (whatever machine runs the test)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)


@pytest.fixture
def single_process(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in TORCHRUN_ENV:
        monkeypatch.delenv(name, raising=False)


def _data(n: int, seed: int) -> OnTheFlyDataset:
    return OnTheFlyDataset(toy_sample, n, seed)


def _weights(path: Path, prefix: str = "") -> dict[str, torch.Tensor]:
    return {k[len(prefix) :]: v for k, v in read_safetensors(path).items() if k.startswith(prefix)}


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a if a[k].numel())


# ----------------------------------------------------------------- device names and amp
def test_device_names_resolve_and_bad_ones_say_what_is_allowed(no_cuda: None) -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cpu")
    assert available_devices() == ["cpu"]
    for bad in ("gpu", "cuda:x", "cpu:0", "CUDA", "", "cuda:-1"):
        with pytest.raises(ValueError, match=r"allowed: 'auto', 'cpu', 'cuda' or 'cuda:N'"):
            resolve_device(bad)
    with pytest.raises(ValueError, match=r"device=3; allowed"):
        check_device_name(3)
    for name in ("cuda", "cuda:0"):
        with pytest.raises(
            ValueError,
            match=rf"device='{name}', but .*allowed here: 'auto' or 'cpu' "
            r"\(available: \['cpu'\]\)",
        ):
            resolve_device(name)


def test_gpu_index_out_of_range_names_the_available_ones(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    assert resolve_device("auto", local_rank=1) == torch.device("cuda", 1)
    with pytest.raises(ValueError, match=r"device='cuda:2': no such GPU; available: "):
        resolve_device("cuda:2")
    with pytest.raises(ValueError, match=r"LOCAL_RANK=3: no such GPU; available: .*'cuda:1'\]"):
        resolve_device("cuda", local_rank=3)


def test_amp_settings_per_device(monkeypatch: pytest.MonkeyPatch) -> None:
    cpu, gpu = torch.device("cpu"), torch.device("cuda", 0)
    assert resolve_amp("off", cpu) is None and resolve_amp("auto", cpu) is None
    assert resolve_amp("bf16", cpu) == torch.bfloat16
    assert resolve_amp("off", gpu) is None and resolve_amp("fp16", gpu) == torch.float16
    with pytest.raises(ValueError, match=r"amp='fp16' on device 'cpu'.*allowed here: 'auto'"):
        resolve_amp("fp16", cpu)
    with pytest.raises(ValueError, match=r"amp='fp8'; allowed: \['auto', 'off', 'bf16', 'fp16'\]"):
        resolve_amp("fp8", cpu)
    # auto on a GPU: bf16 where the GPU has it, else float32 (fp16 needs an explicit ask).
    monkeypatch.setattr(torch.cuda, "device", lambda d: contextlib.nullcontext())
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: True)
    assert resolve_amp("auto", gpu) == torch.bfloat16
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: False)
    assert resolve_amp("auto", gpu) is None
    with pytest.raises(ValueError, match=r"amp='bf16' on 'cuda:0', which does not support"):
        resolve_amp("bf16", gpu)


def test_torchrun_environment_is_checked(
    monkeypatch: pytest.MonkeyPatch, single_process: None
) -> None:
    ctx = setup_distributed("cpu")
    assert (ctx.rank, ctx.world_size, ctx.backend, ctx.owns_group) == (0, 1, None, False)
    assert ctx.is_main and not ctx.distributed and ctx.device == torch.device("cpu")
    monkeypatch.setenv("WORLD_SIZE", "two")
    with pytest.raises(ValueError, match=r"environment WORLD_SIZE='two'; allowed: an integer"):
        setup_distributed("cpu")
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(ValueError, match=r"RANK=2; allowed: \[0, WORLD_SIZE=2\)"):
        setup_distributed("cpu")


def test_configs_validate_device_and_amp() -> None:
    assert TrainConfig().device == "auto" and TrainConfig().amp == "auto"
    with pytest.raises(ValueError, match=r"device='gpu'; allowed: 'auto', 'cpu'"):
        TrainConfig(device="gpu")
    with pytest.raises(ValueError, match=r"amp='half'; allowed"):
        TrainConfig(amp="half")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"sync_batchnorm='yes'; allowed: True, False"):
        TrainConfig(sync_batchnorm="yes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"device='cuda:a'; allowed"):
        PoseStageTrainConfig(device="cuda:a")
    with pytest.raises(ValueError, match=r"amp='fp32'; allowed"):
        PoseStageTrainConfig(amp="fp32")  # type: ignore[arg-type]
    # Old train_config.json files (without the fields) still load.
    old = {k: v for k, v in TrainConfig().to_dict().items() if k not in ("device", "amp")}
    assert TrainConfig.from_dict(old).device == "auto"


def test_cli_refuses_a_missing_gpu_before_loading_data(
    no_cuda: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["train-estimator", "--device", "cuda", "--out", str(tmp_path / "e")])
    assert rc == 2
    assert "train-estimator: device='cuda', but" in capsys.readouterr().err
    rc = main(["train-estimator", "--amp", "fp16", "--device", "cpu", "--out", str(tmp_path)])
    assert rc == 2 and "amp='fp16' on device 'cpu'" in capsys.readouterr().err
    args = ["--data", str(tmp_path), "--val", str(tmp_path), "--out", str(tmp_path / "p")]
    assert main(["train-pose-stage", *args, "--device", "cuda:1"]) == 2
    assert "train-pose-stage: device='cuda:1', but" in capsys.readouterr().err
    assert not (tmp_path / "e").exists() and not (tmp_path / "p").exists()


# ------------------------------------------------------------------------ training
_SMALL = dict(
    threads=1, steps=4, batch_size=4, eval_interval=4, checkpoint_interval=2, val_images=8
)


def test_cpu_run_equals_the_default_run(tmp_path: Path, single_process: None) -> None:
    default = preset("smoke", **_SMALL)
    if torch.cuda.is_available():
        # The default then trains on the GPU: compare float32 with float32.
        default = dataclasses.replace(default, amp="off")
    cfg = toy_config(3)
    a = train(default, cfg, _data(64, 1), _data(8, 2), tmp_path / "a", progress=False)
    b = train(
        dataclasses.replace(default, device="cpu"),
        cfg,
        _data(64, 1),
        _data(8, 2),
        tmp_path / "b",
        progress=False,
    )
    assert b["device"] == "cpu" and a["step"] == b["step"] == 4
    wa = _weights(tmp_path / "a" / "estimator.safetensors")
    wb = _weights(tmp_path / "b" / "estimator.safetensors")
    assert _max_diff(wa, wb) < 1e-4
    assert a["val_loss"] == pytest.approx(b["val_loss"], rel=1e-4)
    doc = json.loads((tmp_path / "b" / "train_config.json").read_text())
    assert (doc["device"], doc["amp_dtype"], doc["world"]) == ("cpu", None, 1)


def test_bf16_run_checkpoints_float32_that_resume_and_load_anywhere(
    tmp_path: Path, single_process: None
) -> None:
    """A mixed-precision run writes the same float32 format as any other; its mid-run
    checkpoint resumed under another device name finishes as the uninterrupted run did."""
    cfg = toy_config(3)
    tcfg = preset("smoke", **_SMALL, device="cpu", amp="bf16")
    a = tmp_path / "a"
    result = train(tcfg, cfg, _data(64, 1), _data(8, 2), a, progress=False)
    assert np.isfinite(result["val_loss"])
    assert json.loads((a / "train_config.json").read_text())["amp_dtype"] == "bfloat16"
    exported = _weights(a / "estimator.safetensors")
    reference = MultiHypothesisSSD(cfg).state_dict()
    assert {k: v.dtype for k, v in exported.items()} == {k: v.dtype for k, v in reference.items()}
    fp32 = train(
        dataclasses.replace(tcfg, amp="off"),
        cfg,
        _data(64, 1),
        None,
        tmp_path / "f",
        progress=False,
    )
    assert fp32["step"] == 4
    # Autocast really ran: bf16 products move the weights off the float32 run's.
    assert _max_diff(exported, _weights(tmp_path / "f" / "estimator.safetensors")) > 1e-6
    state = _weights(a / "checkpoints" / "step-00000002" / "state.safetensors")
    assert {k[6:]: v.dtype for k, v in state.items() if k.startswith("model/")} == {
        k: v.dtype for k, v in reference.items()
    }
    assert all(v.device.type == "cpu" for v in state.values())

    # Resume from step 2 as "auto" (the CPU here, a GPU elsewhere): same final weights.
    b = tmp_path / "b"
    shutil.copytree(a, b)
    (b / "checkpoints" / "latest.json").write_text(json.dumps({"step": 2, "dir": "step-00000002"}))
    for name in ("estimator.safetensors", "estimator.json"):
        (b / name).unlink()
    auto = dataclasses.replace(tcfg, device="auto")
    resumed = train(auto, cfg, _data(64, 1), _data(8, 2), b, resume=True, progress=False)
    assert resumed["step"] == 4
    tol = 1e-5 if resumed["device"] == "cpu" else 5e-2
    assert _max_diff(exported, _weights(b / "estimator.safetensors")) < tol

    est = load_estimator(a / "estimator", device="cpu")
    assert est.device == torch.device("cpu")
    image = toy_sample(np.random.default_rng(3))["image"]
    assert isinstance(est.detect(image)[0], list)


def test_estimator_moves_between_devices(no_cuda: None, tmp_path: Path) -> None:
    torch.manual_seed(0)
    cfg = toy_config(3, score_threshold=0.0, max_detections=3)
    est = Estimator(MultiHypothesisSSD(cfg))
    image = toy_sample(np.random.default_rng(0))["image"]
    before = est.detect(image)[0]
    assert est.to("cpu") is est and est.to(torch.device("cpu")).device.type == "cpu"
    after = est.detect(image)[0]
    assert len(before) == len(after) == 3
    for x, y in zip(before, after, strict=True):
        np.testing.assert_array_equal(x.quaternions, y.quaternions)
        assert isinstance(x.quaternions, np.ndarray)
    with pytest.raises(ValueError, match=r"device='cuda', but .*available: \['cpu'\]"):
        est.to("cuda")
    with pytest.raises(ValueError, match=r"device='meta'; allowed"):
        est.to(torch.device("meta"))
    save_estimator(est, cfg, tmp_path / "e")
    assert load_estimator(tmp_path / "e", device="auto").device == torch.device("cpu")
    with pytest.raises(ValueError, match=r"device='cuda:0', but"):
        load_estimator(tmp_path / "e", device="cuda:0")
    assert est.replace(score_threshold=0.5).device == torch.device("cpu")


# ----------------------------------------------------------------------------- DDP
def test_gloo_sync_batchnorm_is_batchnorm_in_one_process() -> None:
    torch.manual_seed(0)
    plain = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4))
    synced = convert_sync_batchnorm(
        torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4)), torch.device("cpu")
    )
    assert isinstance(synced[1], GlooSyncBatchNorm2d)
    synced.load_state_dict(plain.state_dict())
    assert synced.state_dict().keys() == plain.state_dict().keys()
    x = torch.randn(2, 3, 8, 8)
    torch.testing.assert_close(synced(x), plain(x))


def _toy_shards(directory: Path, n: int, seed: int) -> None:
    directory.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    samples = [toy_sample(rng, num_objects=2) for _ in range(n)]
    write_shard(directory / "s_0000.npz", samples, {"class_names": list(TOY_CLASSES), "seed": seed})


_POSE_ARCH = dict(num_classes=2, num_hypotheses=3, crop_size=32, widths=(8, 8, 16, 16), hidden=32)


def _pose_cfg(batch_size: int) -> PoseStageTrainConfig:
    # Hypotheses dropout on: its masks are drawn for the whole batch, as one process would.
    return PoseStageTrainConfig(
        num_hypotheses=3,
        steps=3,
        batch_size=batch_size,
        lr=1e-3,
        log_interval=1,
        eval_interval=100,
        checkpoint_interval=100,
        val_objects=4,
        device="cpu",
    )


def _estimator_cfg(batch_size: int) -> TrainConfig:
    # Hypotheses dropout off: its masks are drawn per rank (seeded by (seed, step, rank)).
    return preset(
        "smoke",
        threads=1,
        steps=3,
        batch_size=batch_size,
        lr=1e-3,
        dropout_p=0.0,
        eval_interval=100,
        checkpoint_interval=100,
        log_interval=1,
        val_images=0,
        device="cpu",
    )


_DDP_SCRIPT = """
import sys
sys.path.insert(0, {here!r})
import test_device as t
from toy import toy_config
from ambigrasp.perception.pose_stage import PoseStageConfig
from ambigrasp.perception.train import train
from ambigrasp.perception.train_pose_stage import train_pose_stage
out, which = sys.argv[1], sys.argv[2]
if which == "estimator":
    r = train(t._estimator_cfg(2), toy_config(3), t._data(64, 1), None, out + "/est",
              progress=False)
    assert r["world_size"] == 2 and r["device"] == "cpu", r
else:
    import os
    net, last = train_pose_stage(out + "/train", out + "/val", out + "/pose", t._pose_cfg(4),
                                 PoseStageConfig(**t._POSE_ARCH), log=lambda _m: None)
    assert ("val" in last) == (os.environ["RANK"] == "0"), last
"""


def test_two_gloo_processes_train_as_one_process_with_the_whole_batch(
    tmp_path: Path, single_process: None
) -> None:
    """torchrun, 2 ranks x batch B on the CPU == 1 process x batch 2B, for the estimator (its
    loss normalised by the positives of the global batch) and the pose stage; batch norm
    sees the global batch. One process with batch B (one rank's shard alone) is the control:
    were the gradients not averaged, or the shards not those of the global batch, the DDP
    weights would sit as far from the 2B run as it does."""
    _toy_shards(tmp_path / "train", 12, 0)
    _toy_shards(tmp_path / "val", 4, 1)
    torchrun = shutil.which("torchrun") or str(Path(sys.executable).parent / "torchrun")
    script = tmp_path / "ddp_equivalence.py"
    script.write_text(textwrap.dedent(_DDP_SCRIPT.format(here=str(HERE))))
    env = {k: v for k, v in os.environ.items() if k not in TORCHRUN_ENV}
    # One torchrun per trainer: a second process group in the same processes sometimes hung
    # in DDP's parameter-shape check.
    for which in ("estimator", "pose"):
        proc = subprocess.run(
            [torchrun, "--standalone", "--nproc_per_node", "2", str(script), str(tmp_path), which],
            capture_output=True,
            text=True,
            timeout=240,
            env={**env, "OMP_NUM_THREADS": "1"},
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((tmp_path / "est" / "train_config.json").read_text())["backend"] == "gloo"

    # Estimator: exported weights and batch-norm statistics.
    cfg = toy_config(3)
    for name, batch in (("full", 4), ("half", 2)):
        train(_estimator_cfg(batch), cfg, _data(64, 1), None, tmp_path / name, progress=False)
    ddp = _weights(tmp_path / "est" / "estimator.safetensors")
    full = _weights(tmp_path / "full" / "estimator.safetensors")
    half = _weights(tmp_path / "half" / "estimator.safetensors")
    d_ddp, d_half = _max_diff(ddp, full), _max_diff(half, full)
    # Measured: 1.2e-5 against 0.22 for the control; 8.8e-3 with the loss normalised per
    # rank, 0.22 with per-process batch norm (either fault fails the test).
    assert d_half > 1e-3, d_half
    assert d_ddp < 1e-3 and d_ddp < 0.02 * d_half, (d_ddp, d_half)

    # Pose stage: the final training state's model tensors.
    arch = PoseStageConfig(**_POSE_ARCH)
    nets = {}
    for name, batch in (("pose_full", 8), ("pose_half", 4)):
        nets[name], _ = train_pose_stage(
            tmp_path / "train",
            tmp_path / "val",
            tmp_path / name,
            _pose_cfg(batch),
            arch,
            log=lambda _m: None,
        )
    state = "checkpoints/step-00000003/state.safetensors"
    ddp = _weights(tmp_path / "pose" / state, "model/")
    full = _weights(tmp_path / "pose_full" / state, "model/")
    half = _weights(tmp_path / "pose_half" / state, "model/")
    d_ddp, d_half = _max_diff(ddp, full), _max_diff(half, full)
    assert d_half > 1e-3, d_half
    assert d_ddp < 1e-3 and d_ddp < 0.02 * d_half, (d_ddp, d_half)
    log = [json.loads(x) for x in (tmp_path / "pose" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 3]  # rank 0 alone writes: no duplicate lines
