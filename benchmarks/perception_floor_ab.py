"""A/B in one process: the envs' perception per frame with a baseline ``estimator_perception``
module (e.g. from git history) against the current one, both over the floor measured in the
same loop (issue 17; not a test).

Every loop iteration times, on fresh renders of one Grasp-v0 box scene, one thread: the
floor's parts (a 128 px render, the detection, Algorithm 1's analysis without the mode check),
a frame with the baseline perceiver and a frame with the current one (render + perceive, as
the env perceives). Medians over ``--repeats`` iterations; ``*_over_floor`` is a frame's median
over the floor's.

Usage (the baseline here: the module before the mode check drew windows)::

    git show 028d46f:envs/estimator_perception.py > /tmp/baseline_perception.py
    MUJOCO_GL=egl python benchmarks/perception_floor_ab.py /tmp/baseline_perception.py \\
        [--repeats 300] [--json PATH]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from typing import Any


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("baseline", help="path of the baseline estimator_perception.py")
    p.add_argument("--repeats", type=int, default=300, help="loop iterations (medians)")
    p.add_argument("--json", default=None, help="write the figures here")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")

    import numpy as np
    import torch

    from ambigrasp.envs.estimator_perception import EstimatorPerceiver
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.perception.checkpoint import load_estimator

    spec = importlib.util.spec_from_file_location("baseline_perception", args.baseline)
    if spec is None or spec.loader is None:
        p.error(f"cannot load {args.baseline}")
    baseline = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(baseline)

    torch.set_num_threads(1)
    env = GraspEnv(object="box", ground_truth=False)
    env.reset(seed=0)
    est = load_estimator("assets/checkpoints/multi")
    perceivers = {
        "baseline": baseline.EstimatorPerceiver(est, env, mode_check="contour"),
        "current": EstimatorPerceiver(est, env, mode_check="contour"),
    }
    renderer, data = env.renderer, env.scene.data
    K, cam = renderer.K, renderer.camera_pose(data)
    detector = perceivers["current"].detector
    pc = time.perf_counter
    t: dict[str, list[float]] = {
        k: [] for k in ("render", "detect", "analysis", "baseline", "current")
    }
    for i in range(5 + args.repeats):
        t0 = pc()
        image = renderer.rgb(data)
        t1 = pc()
        det = max(detector.detect(image, K, per_image=1)[0], key=lambda d: d.score)
        t2 = pc()
        est.analyze(det, K, None)
        t3 = pc()
        frames = {}
        for name in ("baseline", "current") if i % 2 else ("current", "baseline"):
            s = pc()
            perceivers[name].perceive(renderer.rgb(data), K, cam, "box")
            frames[name] = pc() - s
        if i < 5:
            continue
        t["render"].append(t1 - t0)
        t["detect"].append(t2 - t1)
        t["analysis"].append(t3 - t2)
        for name, v in frames.items():
            t[name].append(v)
    ms = {k: 1e3 * float(np.median(v)) for k, v in t.items()}
    floor = ms["render"] + ms["detect"] + ms["analysis"]
    result: dict[str, Any] = {
        "floor_ms": floor,
        **{f"{k}_ms": v for k, v in ms.items()},
        "baseline_over_floor": ms["baseline"] / floor,
        "current_over_floor": ms["current"] / floor,
        "repeats": args.repeats,
    }
    try:
        with open("/proc/cpuinfo") as fh:
            result["cpu"] = next(x for x in fh if x.startswith("model name")).split(":")[1].strip()
    except (OSError, StopIteration):
        pass
    print(json.dumps(result, indent=1))
    if args.json:
        from ambigrasp.fileio import write_json_atomic

        write_json_atomic(args.json, result)
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
