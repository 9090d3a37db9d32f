"""A/B in one process: renders and the envs' perception per frame with and without the
renderer's culling of draws no pixel shows (``SceneRenderer(cull_hidden_sky=...)``: the skybox
behind the floor, the floor's shadow-map draw), which changes no pixel (issue 15's 15 ms,
issue 17's floor ratio; not a test).

Each loop iteration times, on one thread and one Grasp-v0 scene per object, in both arms (the
order alternating every iteration, so that a busy machine slows both alike): a 128 px render,
a 96 px region-of-interest window render, and a frame (a 128 px render +
``EstimatorPerceiver.perceive``, as the env perceives). Medians over ``--repeats`` iterations
and the culled arm's median over the full arm's from the same loop.

Usage::

    MUJOCO_GL=egl python benchmarks/perception_cull_ab.py [--objects box,asym_bracket] \\
        [--repeats 200] [--json benchmarks/results/perception_cull_ab.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from typing import Any

ARMS = ("full", "culled")
PARTS = ("render_128", "window_96", "frame")


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", default="box,asym_bracket", help="comma list of objects")
    p.add_argument("--repeats", type=int, default=200, help="loop iterations (medians)")
    p.add_argument("--checkpoint", default="assets/checkpoints/multi", help="estimator stem")
    p.add_argument("--json", default=None, help="write the figures here")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")

    import numpy as np
    import torch

    from ambigrasp.cli_common import check_output_paths
    from ambigrasp.envs.estimator_perception import EstimatorPerceiver
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.envs.objects import OBJECT_NAMES
    from ambigrasp.fileio import write_json_atomic
    from ambigrasp.perception.checkpoint import load_estimator

    objects = [o.strip() for o in args.objects.split(",") if o.strip()]
    bad = [o for o in objects if o not in OBJECT_NAMES]
    if bad or not objects:
        p.error(f"--objects {args.objects!r}: unknown {bad}; allowed: {list(OBJECT_NAMES)}")
    check_output_paths(args)
    torch.set_num_threads(1)
    est = load_estimator(args.checkpoint)
    result: dict[str, Any] = {"repeats": args.repeats, "checkpoint": args.checkpoint, "objects": {}}
    pc = time.perf_counter
    for obj in objects:
        env = GraspEnv(object=obj, ground_truth=False)
        env.reset(seed=0)
        renderer, data = env.renderer, env.scene.data
        K, cam = renderer.K, renderer.camera_pose(data)
        perceiver = EstimatorPerceiver(est, env, mode_check="contour")
        det = max(perceiver.detect(renderer.rgb(data), K), key=lambda d: d.score)
        x0, y0, x1, y1 = (float(v) for v in det.box_xyxy)
        side = 1.4 * max(x1 - x0, y1 - y0)
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        window = np.array([[cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2]])
        t: dict[str, list[float]] = {f"{a}_{k}": [] for a in ARMS for k in PARTS}
        for i in range(5 + args.repeats):
            for arm in ARMS if i % 2 else ARMS[::-1]:
                renderer.cull_hidden_sky = arm == "culled"
                s0 = pc()
                renderer.rgb(data)
                s1 = pc()
                renderer.rgb_windows(data, window, 96)
                s2 = pc()
                perceiver.perceive(renderer.rgb(data), K, cam, obj)
                s3 = pc()
                if i >= 5:
                    for k, v in zip(PARTS, (s1 - s0, s2 - s1, s3 - s2), strict=True):
                        t[f"{arm}_{k}"].append(v)
        renderer.cull_hidden_sky = True
        ms = {k: 1e3 * float(np.median(v)) for k, v in t.items()}
        ratios = {f"{k}_culled_over_full": ms[f"culled_{k}"] / ms[f"full_{k}"] for k in PARTS}
        result["objects"][obj] = {**{f"{k}_ms": v for k, v in ms.items()}, **ratios}
        env.close()
    result["machine"] = {"python": platform.python_version()}
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(x for x in fh if x.startswith("model name")).split(":")[1].strip()
        result["machine"]["cpu"] = cpu
    except (OSError, StopIteration):
        pass
    print(json.dumps(result, indent=1))
    if args.json:
        write_json_atomic(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
