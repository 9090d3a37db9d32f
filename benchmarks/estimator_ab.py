"""Per-frame cost of two estimators on the same views, interleaved in one run (issue 15).

    git show e5b3e23:assets/checkpoints/multi.safetensors > /tmp/old/multi.safetensors
    git show e5b3e23:assets/checkpoints/multi.json > /tmp/old/multi.json
    MUJOCO_GL=egl python benchmarks/estimator_ab.py assets/checkpoints/multi /tmp/old/multi

Renders ``--views`` Grasp-v0 first views (random objects, seeds 0..views-1) once, then times
``Estimator.detect`` (detector + pose stage) and Algorithm 1 (``Estimator.analyze`` of the top
detection) of each estimator on every view, alternating the estimators each round, one
thread. Prints medians in ms and the ratios, so that a slower or busier machine affects both
sides alike. Measured on this 2-core Xeon (the scored 12,000-step ``multi`` against the
unscored one of e5b3e23, 20 views): detect 7.40 vs 6.95 ms, Algorithm 1 1.69 vs 1.87 ms
(5 rounds); in a second run, on a busier machine, 10.37 vs 10.35 and 2.30 vs 2.56 ms (3
rounds): ratios 1.00-1.06 and 0.90.
"""

import argparse
import time

import numpy as np
import torch

from ambigrasp.envs.grasp import GraspEnv
from ambigrasp.perception.checkpoint import load_estimator


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("a", help="checkpoint stem A")
    p.add_argument("b", help="checkpoint stem B")
    p.add_argument("--views", type=int, default=20)
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args()
    torch.set_num_threads(1)
    env = GraspEnv(object="random", perception="oracle")
    images = []
    for seed in range(args.views):
        env.reset(seed=seed)
        images.append(env.last_image.copy())
    K = env.renderer.K
    env.close()
    est = {"A": load_estimator(args.a), "B": load_estimator(args.b)}
    for e in est.values():
        e.num_threads = 1
    t: dict[str, list[float]] = {f"{k}_{s}": [] for k in est for s in ("detect", "analyze")}
    for _ in range(args.rounds):
        for name, e in est.items():
            for im in images:
                t0 = time.perf_counter()
                dets = e.detect(im, K)
                t1 = time.perf_counter()
                if dets[0]:
                    e.analyze(dets[0][0], K)
                t[f"{name}_detect"].append(t1 - t0)
                t[f"{name}_analyze"].append(time.perf_counter() - t1)
    med = {k: 1000.0 * float(np.median(v)) for k, v in t.items()}
    for k, v in med.items():
        print(f"{k}: {v:.2f} ms")
    for s in ("detect", "analyze"):
        print(f"{s} A/B: {med[f'A_{s}'] / med[f'B_{s}']:.3f}")


if __name__ == "__main__":
    main()
