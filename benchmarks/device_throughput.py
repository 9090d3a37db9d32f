"""Training and perception throughput on every device this machine has (not a test).

For each device (the CPU, and each CUDA GPU torch sees) and precision (float32; training also
with bf16 autocast: ``amp="auto"`` on CUDA, ``amp="bf16"`` on the CPU):

* ``train_images_per_s``: the estimator's training step (``perception.train``'s: targets
  encoded on the CPU, forward/backward/Adam on the device) at the shipped architecture
  (``assets/checkpoints/multi.json``: 128 px, M = 30) on one batch of rendered training
  scenes; median over steps after warm-up, data loading and rendering excluded;
* ``detect_ms``: ``Estimator.detect`` of one Grasp-v0 frame with the shipped two-stage
  ``multi`` (SSD + crop pose stage), median;
* ``perceive_ms``: the envs' whole perception of that frame (``EstimatorPerceiver.perceive``:
  networks, Algorithm 1, the contour mode check's renders), median; the frame itself is
  rendered once, outside the timing.

CPU figures use one intra-op thread (what the envs and the training presets run with) unless
``--threads`` says otherwise.

Usage::

    MUJOCO_GL=egl python benchmarks/device_throughput.py [--quick] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "assets" / "checkpoints" / "multi"


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    import numpy as np

    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000.0 * float(np.median(times))


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            return next(x for x in fh if x.startswith("model name")).split(":")[1].strip()
    except (OSError, StopIteration):
        return platform.processor() or "unknown"


def settings(devices: list[str]) -> list[tuple[str, str]]:
    """(device, amp) pairs to measure: float32 everywhere, plus ``amp="auto"`` on CUDA (bf16
    where the GPU has it) and ``amp="bf16"`` on the CPU (training only)."""
    out = []
    for d in devices:
        out.append((d, "off"))
        out.append((d, "auto" if d.startswith("cuda") else "bf16"))
    return out


def sync(device: str) -> None:
    import torch

    if device.startswith("cuda"):
        torch.cuda.synchronize(torch.device(device))


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    parser.add_argument("--batch-size", type=int, default=32, help="training images per step")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU intra-op threads")
    parser.add_argument(
        "--devices", default=None, help="comma list (default: every available device)"
    )
    args = parser.parse_args(argv)

    import torch

    from ambigrasp.envs.dataset import DatasetConfig, SceneSampler
    from ambigrasp.envs.estimator_perception import EstimatorPerceiver
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.fileio import write_json_atomic
    from ambigrasp.perception.checkpoint import load_estimator
    from ambigrasp.perception.device import available_devices, resolve_amp, resolve_device
    from ambigrasp.perception.model import EstimatorConfig
    from ambigrasp.perception.train import train_samples_per_second

    devices = args.devices.split(",") if args.devices else available_devices()
    for d in devices:
        resolve_device(d)  # a missing device fails here, before any work
    torch.set_num_threads(args.threads)
    train_steps = 3 if args.quick else 10
    frames = 10 if args.quick else 60

    est_cfg = EstimatorConfig.from_dict(
        json.loads(CHECKPOINT.with_suffix(".json").read_text())["config"]
    )
    sampler = SceneSampler(DatasetConfig(image_size=est_cfg.image_size))
    samples = [sampler.sample(0, "train", i) for i in range(args.batch_size)]
    sampler.close()

    env = GraspEnv(object="box", ground_truth=False)
    env.reset(seed=0)
    K = env.renderer.K
    cam = env.renderer.camera_pose(env.scene.data)
    image = env.renderer.rgb(env.scene.data)

    load_before = os.getloadavg()[0]
    rows: list[dict[str, Any]] = []
    for device, amp in settings(devices):
        dev = resolve_device(device)
        dtype = resolve_amp(amp, dev)
        row: dict[str, Any] = {
            "device": str(dev),
            "amp": amp,
            "autocast_dtype": None if dtype is None else str(dtype).removeprefix("torch."),
        }
        row["train_images_per_s"] = train_samples_per_second(
            est_cfg, samples, steps=train_steps, threads=args.threads, device=device, amp=amp
        )
        if amp == "off":  # perception runs in float32 (PerceptionConfig has no amp)
            est = load_estimator(CHECKPOINT, device=device)
            perceiver = EstimatorPerceiver(est, env, mode_check="contour")

            def detect(est: Any = est, device: str = device) -> None:
                est.detect(image, K)
                sync(device)

            def perceive(p: Any = perceiver) -> None:
                p.perceive(image, K, cam, "box")

            row["detect_ms"] = median_ms(detect, frames)
            row["perceive_ms"] = median_ms(perceive, frames)
        rows.append(row)
    env.close()

    gpus = [
        torch.cuda.get_device_name(i)
        for i in range(torch.cuda.device_count() if torch.cuda.is_available() else 0)
    ]
    result = {
        "machine": {
            "cpu": cpu_model(),
            "gpus": gpus,
            "torch": torch.__version__,
            "cuda": torch.version.cuda,
            "threads": args.threads,
            # Other jobs share these machines: the load says how quiet it was.
            "load_average_1min": [load_before, os.getloadavg()[0]],
        },
        "settings": {
            "checkpoint": str(CHECKPOINT.relative_to(ROOT)),
            "image_size": est_cfg.image_size,
            "num_hypotheses_ssd": est_cfg.num_hypotheses,
            "batch_size": args.batch_size,
            "train_steps_timed": train_steps,
            "frames_timed": frames,
        },
        "rows": rows,
    }
    print(f"{'device':<8} {'amp':<5} {'train img/s':>12} {'detect ms':>10} {'perceive ms':>12}")
    for r in rows:
        det = f"{r['detect_ms']:.2f}" if "detect_ms" in r else "-"
        per = f"{r['perceive_ms']:.2f}" if "perceive_ms" in r else "-"
        print(
            f"{r['device']:<8} {r['amp']:<5} {r['train_images_per_s']:>12.1f} {det:>10} {per:>12}"
        )
    print(f"CPU: {result['machine']['cpu']}; GPUs: {gpus or 'none'}; torch {torch.__version__}")
    if args.json:
        write_json_atomic(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
