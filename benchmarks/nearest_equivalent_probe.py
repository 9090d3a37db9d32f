"""Do the crops carry a symmetric object's pose modulo its symmetries? (issue 15; not a test)

A probe, not a training protocol: it fine-tunes an exported M = 1 pose stage with the rotation
loss taken to the *nearest* of each view's equivalent poses (the training shards rendered with
``--ground-truth``). That loss reads the symmetry annotation, which the paper's method must not
need; what it tells is whether the network can read the pose modulo the symmetries from the
crops at all, and how fast. It reports the validation views' share with the one hypothesis
within 15 deg of an equivalent pose (mean over views), at the start and every
``--eval-interval`` steps.

Usage (the class-only shards of issue 15's part_multi_sym measurement)::

    ambigrasp render-dataset --split train --num-images 4000 --seed 0 \\
        --objects part_multi_sym --ground-truth --out /tmp/pms/train
    ambigrasp render-dataset --split val --num-images 300 --seed 0 \\
        --objects part_multi_sym --out /tmp/pms/val
    MUJOCO_GL=egl python benchmarks/nearest_equivalent_probe.py --data /tmp/pms/train \\
        --val /tmp/pms/val --init-from assets/checkpoints/single --steps 500
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="training shards rendered with --ground-truth")
    p.add_argument("--val", required=True, help="validation shards")
    p.add_argument("--init-from", required=True, help="export whose M = 1 pose stage starts")
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--eval-interval", type=int, default=250)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="write the curve here (atomically)")
    args = p.parse_args(argv)
    for name in ("steps", "batch_size", "eval_interval"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")

    import numpy as np
    import torch

    from ambigrasp.perception.atomic_write import atomic_write_bytes
    from ambigrasp.perception.checkpoint import load_estimator
    from ambigrasp.perception.collapse import collapse_stats
    from ambigrasp.perception.loss import rotation_angle
    from ambigrasp.perception.pose_stage import allocentric_targets
    from ambigrasp.perception.train_pose_stage import (
        CropSet,
        _inputs,
        _photometric,
        predict_crops,
    )

    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    train, val = CropSet(args.data), CropSet(args.val)
    if not train.has_ground_truth:
        p.error(f"--data {args.data} has no equivalent poses; render it with --ground-truth")
    net = load_estimator(args.init_from).pose_stage
    if net is None or net.config.num_hypotheses != 1:
        p.error(f"--init-from {args.init_from} needs an M = 1 pose stage")
    arch = net.config
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    gen = torch.Generator().manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)

    def right_share() -> float:
        idx = np.arange(len(val))
        q, _ = predict_crops(net, val, idx)
        return float(
            np.mean([collapse_stats(q[i], val.equivalents(int(i))).valid_fraction for i in idx])
        )

    curve: dict[str, Any] = {"steps": [0], "right_share": [right_share()]}
    print(f"step 0: {curve['right_share'][0]:.1%} of the views right", flush=True)
    t0 = time.perf_counter()
    for step in range(1, args.steps + 1):
        net.train()
        index = rng.integers(0, len(train), args.batch_size)
        x, cls, _, _ = _inputs(train, index, arch, 0.08, gen)
        q, _ = net(_photometric(x, gen), cls)
        K = torch.from_numpy(train.K[train.image[index]])
        centers = torch.from_numpy(train.centers_px[index].astype(np.float32))
        losses = []
        for j, i in enumerate(index):
            eq = torch.from_numpy(train.equivalents(int(i)).astype(np.float32))
            n = len(eq)
            eq_allo = allocentric_targets(
                K[j : j + 1].expand(n, 3, 3), centers[j : j + 1].expand(n, 2), eq, arch.allocentric
            ).float()
            losses.append(rotation_angle(q[j, 0][None], eq_allo).min())
        loss = torch.stack(losses).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step % args.eval_interval == 0 or step == args.steps:
            curve["steps"].append(step)
            curve["right_share"].append(right_share())
            print(
                f"step {step}: {curve['right_share'][-1]:.1%} of the views right "
                f"({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
    if args.json:
        curve["command"] = "python benchmarks/nearest_equivalent_probe.py " + " ".join(argv)
        atomic_write_bytes(args.json, (json.dumps(curve, indent=2) + "\n").encode())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
