"""Training: smoke preset end to end, deterministic resume after a signal, the multi-hypothesis
advantage on a 4-fold ambiguous toy object, and torchrun (DDP, gloo) with two processes."""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from toy import toy_config, toy_sample

from ambigrasp.perception import load_estimator
from ambigrasp.perception.data import OnTheFlyDataset
from ambigrasp.perception.train import PRESETS, TrainConfig, _StepBatches, preset, train

HERE = Path(__file__).resolve().parent


def _data(n: int, seed: int, **kw: Any) -> OnTheFlyDataset:
    return OnTheFlyDataset(lambda rng: toy_sample(rng, **kw), n, seed)


def _log(out: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_train_config_validation() -> None:
    with pytest.raises(ValueError, match=r"steps=0; allowed: >= 1"):
        TrainConfig(steps=0)
    with pytest.raises(ValueError, match="wta='hard'"):
        TrainConfig(wta="hard")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="preset 'huge' is unknown"):
        preset("huge")
    smoke, default = PRESETS["smoke"], PRESETS["default"]
    assert smoke.steps * smoke.batch_size <= 400 and smoke.threads == 1
    # The default budget (issue 4: <= 90 minutes on the 2-core machine): at >= 100 images/s on
    # one core per model, the M = 30 model and its M = 1 twin train side by side in time.
    assert default.steps * default.batch_size / 100.0 <= 90 * 60
    assert TrainConfig.from_dict(PRESETS["smoke"].to_dict()) == PRESETS["smoke"]


def test_step_batches_deterministic_and_rank_disjoint() -> None:
    data = _data(20, 0)
    r0 = _StepBatches(data, 3, world=2, rank=0, seed=1, augment=True)
    r1 = _StepBatches(data, 3, world=2, rank=1, seed=1, augment=True)
    again = _StepBatches(data, 3, world=2, rank=0, seed=1, augment=True)
    assert torch.equal(r0[5].images, again[5].images)
    assert not torch.equal(r0[5].images, r1[5].images)
    # One epoch (20 samples / 6 per global step) visits each index once before repeating.
    seen = [r._index(p) for p in range(20) for r in [r0]]
    assert sorted(seen) == list(range(20))


def test_smoke_preset_end_to_end(tmp_path: Path) -> None:
    cfg = toy_config(3)
    result = train(
        preset("smoke", threads=1),
        cfg,
        _data(200, 1),
        _data(16, 2),
        tmp_path,
        progress=False,
        command="pytest smoke",
    )
    assert result["step"] == PRESETS["smoke"].steps and not result["interrupted"]
    assert result["images_per_s"] > 0
    for key in ("val_loss", "val_best_angle_deg", "val_recall", "val_precision"):
        assert np.isfinite(result[key])
    log = _log(tmp_path)
    assert {r["kind"] for r in log} == {"train", "val"}
    assert [r["step"] for r in log if r["kind"] == "val"] == [10, 20]
    est = load_estimator(tmp_path / "estimator")
    assert est.config == cfg
    assert json.loads((tmp_path / "estimator.json").read_text())["command"] == "pytest smoke"
    dets = est.detect(toy_sample(np.random.default_rng(0))["image"])
    assert isinstance(dets, list) and len(dets) == 1


class _SignalAfter(OnTheFlyDataset):
    """Sends SIGINT to this process once ``calls`` samples have been loaded."""

    def __init__(self, base: OnTheFlyDataset, calls: int) -> None:
        super().__init__(base.sample_fn, base.length, base.seed)
        self.remaining = calls

    def __getitem__(self, index: int) -> dict[str, Any]:
        self.remaining -= 1
        if self.remaining == 0:
            os.kill(os.getpid(), signal.SIGINT)
        return super().__getitem__(index)


def test_resume_after_signal_equals_uninterrupted_run(tmp_path: Path) -> None:
    cfg = toy_config(3)
    tcfg = preset(
        "smoke",
        threads=1,
        steps=8,
        batch_size=4,
        checkpoint_interval=4,
        eval_interval=4,
        log_interval=1,
        val_images=8,
    )
    train_data, val_data = _data(50, 1), _data(8, 2)
    a, b = tmp_path / "a", tmp_path / "b"
    full = train(tcfg, cfg, train_data, val_data, a, progress=False)
    # The signal arrives while step 3's batch loads: step 3 completes, is checkpointed, and
    # train returns.
    part = train(tcfg, cfg, _SignalAfter(train_data, 2 * 4 + 2), val_data, b, progress=False)
    assert part["interrupted"] and part["step"] == 3
    assert not (b / "estimator.safetensors").exists()
    assert json.loads((b / "checkpoints" / "latest.json").read_text())["step"] == 3
    resumed = train(tcfg, cfg, train_data, val_data, b, resume=True, progress=False)
    assert resumed["step"] == 8 and not resumed["interrupted"]
    wa = load_file(str(a / "estimator.safetensors"))
    wb = load_file(str(b / "estimator.safetensors"))
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k
    la = [(r["kind"], r["step"], r["loss"]) for r in _log(a)]
    lb = [(r["kind"], r["step"], r["loss"]) for r in _log(b)]
    assert la == lb
    assert full["val_loss"] == resumed["val_loss"]


def test_multiple_hypotheses_capture_ambiguity_single_cannot(tmp_path: Path) -> None:
    """The plain square looks the same every 90 deg and the one stored ground truth is any of
    the four: M = 1 can only learn a conditional mean, far from most samples' label, while
    with M = 6 and the relaxed meta-loss one hypothesis lands near each mode."""
    results = {}
    for m in (1, 6):
        tcfg = preset(
            "smoke",
            threads=1,
            steps=300,
            batch_size=16,
            lr=1e-3,
            augment=False,
            eval_interval=300,
            checkpoint_interval=300,
            val_images=64,
            log_interval=50,
        )
        results[m] = train(
            tcfg,
            toy_config(m),
            _data(100_000, 1, classes=(0,)),
            _data(64, 2, classes=(0,)),
            tmp_path / f"m{m}",
            progress=False,
        )
    assert results[1]["val_best_angle_deg"] > 60.0
    assert results[6]["val_best_angle_deg"] < 35.0
    assert results[6]["val_recall"] > 0.5


_DDP_SCRIPT = """
import sys
sys.path.insert(0, {here!r})
from toy import toy_config, toy_sample
from ambigrasp.perception.data import OnTheFlyDataset
from ambigrasp.perception.train import preset, train
data = OnTheFlyDataset(toy_sample, 64, seed=1)
val = OnTheFlyDataset(toy_sample, 8, seed=2)
r = train(preset("smoke", threads=1, steps=4, batch_size=2, eval_interval=2,
                 checkpoint_interval=2, val_images=8), toy_config(2), data, val,
          sys.argv[1], progress=False)
assert r["world_size"] == 2, r
"""


def test_torchrun_two_processes(tmp_path: Path) -> None:
    torchrun = shutil.which("torchrun") or str(Path(sys.executable).parent / "torchrun")
    script = tmp_path / "ddp_smoke.py"
    script.write_text(textwrap.dedent(_DDP_SCRIPT.format(here=str(HERE))))
    out = tmp_path / "out"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [torchrun, "--standalone", "--nproc_per_node", "2", str(script), str(out)],
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "estimator.safetensors").exists()
    cfg = json.loads((out / "train_config.json").read_text())
    assert cfg["world"] == 2
    assert json.loads((out / "checkpoints" / "latest.json").read_text())["step"] == 4
    load_estimator(out / "estimator")


def test_learning_rate_schedules() -> None:
    from ambigrasp.perception.train import _lr_at

    const = TrainConfig(steps=100, lr=1e-4)
    assert [_lr_at(const, s) for s in (0, 50, 99)] == [1e-4] * 3
    cos = TrainConfig(steps=1000, lr=1e-3, lr_schedule="cosine")
    lrs = [_lr_at(cos, s) for s in range(1000)]
    assert lrs[0] == pytest.approx(1e-3 / 20) and lrs[19] == pytest.approx(1e-3)
    assert lrs[-1] == pytest.approx(5e-5, rel=1e-2)
    assert all(a >= b for a, b in itertools.pairwise(lrs[19:]))


def test_epsilon_endpoints_validated_and_logged(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"epsilon_start=0.6; allowed: \[0, 0.5\]"):
        TrainConfig(epsilon_start=0.6)
    with pytest.raises(ValueError, match=r"epsilon_end=-0.1; allowed: \[0, 0.5\]"):
        TrainConfig(epsilon_end=-0.1)
    cfg = preset("smoke", threads=1, epsilon_start=0.4, epsilon_end=0.2)
    train(cfg, toy_config(2), _data(64, 1), None, tmp_path, progress=False)
    eps = {r["step"]: r["epsilon"] for r in _log(tmp_path) if r["kind"] == "train"}
    # Logged at steps 5, 10, 15, 20 with the schedule of step - 1 (linear 0.4 -> 0.2 over 20).
    assert eps == pytest.approx({s: 0.4 - 0.2 * (s - 1) / cfg.steps for s in (5, 10, 15, 20)})


def test_init_from_copies_weights_and_checks_the_architecture(tmp_path: Path) -> None:
    cfg = toy_config(3)
    train(preset("smoke", threads=1), cfg, _data(64, 1), None, tmp_path / "a", progress=False)
    donor = load_estimator(tmp_path / "a" / "estimator")
    # Zero steps are not allowed, so fine-tune one step at lr ~0 and compare: the run starts
    # from the donor's weights, not from the seed's random initialisation.
    tuned = preset(
        "smoke", threads=1, steps=1, lr=1e-12, init_from=str(tmp_path / "a" / "estimator")
    )
    train(tuned, cfg, _data(64, 1), None, tmp_path / "b", progress=False)
    after = dict(load_estimator(tmp_path / "b" / "estimator").model.named_parameters())
    # Parameters only: one training step moves the batch-norm running statistics.
    for name, tensor in donor.model.named_parameters():
        assert torch.allclose(after[name], tensor, atol=1e-6), name
    fresh = preset("smoke", threads=1, steps=1, lr=1e-12)
    train(fresh, cfg, _data(64, 1), None, tmp_path / "c", progress=False)
    scratch = dict(load_estimator(tmp_path / "c" / "estimator").model.named_parameters())
    assert any(not torch.allclose(scratch[k], v, atol=1e-3) for k, v in after.items())
    with pytest.raises(ValueError, match=r"another architecture: num_hypotheses=3 \(this run: 5\)"):
        train(tuned, toy_config(5), _data(64, 1), None, tmp_path / "d", progress=False)
