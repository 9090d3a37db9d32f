"""A/B in one process: the envs' perception per frame with the shipped ``multi`` loaded in
channels-last memory (``load_estimator``'s default) against contiguous (NCHW) memory (not a
test; the figures behind ``load_estimator(channels_last=...)``).

Every loop iteration, on one thread and fresh renders of one Grasp-v0 box scene, times the
detection (detector + crop pose stage) and a whole frame (render + ``perceive``, as the env
perceives, the paper's contour mode check included) with each layout, in alternating order,
so that a busy machine slows both alike. Medians over ``--repeats`` iterations; the ratios are
of medians measured in the same run. It also checks that the two layouts agree: the largest
difference of the top detection's hypotheses and score.

Usage::

    MUJOCO_GL=egl python benchmarks/perception_memory_format.py [--repeats 300] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=300, help="loop iterations (medians)")
    p.add_argument("--checkpoint", default="assets/checkpoints/multi", help="estimator stem")
    p.add_argument("--json", default=None, help="write the figures here")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")

    import numpy as np
    import torch

    from ambigrasp.bench import machine_description
    from ambigrasp.envs.estimator_perception import EstimatorPerceiver
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.perception.checkpoint import load_estimator

    torch.set_num_threads(1)
    env = GraspEnv(object="box", ground_truth=False)
    env.reset(seed=0)
    layouts = ("channels_last", "contiguous")
    perceivers = {
        name: EstimatorPerceiver(
            load_estimator(args.checkpoint, channels_last=name == "channels_last"),
            env,
            mode_check="contour",
        )
        for name in layouts
    }
    renderer, data = env.renderer, env.scene.data
    K, cam = renderer.K, renderer.camera_pose(data)
    pc = time.perf_counter
    t: dict[str, list[float]] = {f"{k}_{n}": [] for k in ("detect", "frame") for n in layouts}
    for i in range(5 + args.repeats):
        image = renderer.rgb(data)
        for name in layouts if i % 2 else layouts[::-1]:
            per = perceivers[name]
            s = pc()
            per.detector.detect(image, K, per_image=1)
            d = pc() - s
            s = pc()
            per.perceive(renderer.rgb(data), K, cam, "box")
            f = pc() - s
            if i >= 5:
                t[f"detect_{name}"].append(d)
                t[f"frame_{name}"].append(f)
    ms = {f"{k}_ms": 1e3 * float(np.median(v)) for k, v in t.items()}
    image = renderer.rgb(data)
    tops = [
        max(perceivers[n].detector.detect(image, K, per_image=1)[0], key=lambda d: d.score)
        for n in layouts
    ]
    result: dict[str, Any] = {
        "command": "python benchmarks/perception_memory_format.py " + " ".join(argv),
        "machine": machine_description(),
        "checkpoint": args.checkpoint,
        "repeats": args.repeats,
        **ms,
        "detect_channels_last_over_contiguous": ms["detect_channels_last_ms"]
        / ms["detect_contiguous_ms"],
        "frame_channels_last_over_contiguous": ms["frame_channels_last_ms"]
        / ms["frame_contiguous_ms"],
        "max_abs_quaternion_difference": float(
            np.abs(tops[0].quaternions - tops[1].quaternions).max()
        ),
        "score_difference": abs(tops[0].score - tops[1].score),
    }
    print(json.dumps(result, indent=1))
    if args.json:
        from ambigrasp.fileio import write_json_atomic

        write_json_atomic(args.json, result)
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
