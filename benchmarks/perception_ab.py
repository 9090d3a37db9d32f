"""A/B in one process: a baseline estimator against the shipped multi on the same Grasp-v0
frames, one thread, interleaved: ``detect()`` and the envs' full perception per frame (render +
networks + Algorithm 1, contour check). Medians of 3 x 60 runs.

Usage (the baseline here: the multi shipped before the pose stage, from git history)::

    mkdir -p /tmp/old
    git show ec29c7c:assets/checkpoints/multi.safetensors > /tmp/old/multi.safetensors
    git show ec29c7c:assets/checkpoints/multi.json > /tmp/old/multi.json
    MUJOCO_GL=egl python benchmarks/perception_ab.py /tmp/old/multi [--json PATH]

A region-of-interest checkpoint (``roi_size`` > 0) is timed with its window renders, as the
envs run it; ``baseline_over_shipped_frame`` is the median per-round ratio of the frames.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable


def median_ms(fn: Callable[[], object], n: int) -> float:
    import numpy as np

    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000.0 * float(np.median(times))


def main(argv: list[str]) -> int:
    import numpy as np
    import torch

    from ambigrasp.envs.estimator_perception import EstimatorPerceiver
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.fileio import write_json_atomic
    from ambigrasp.perception.checkpoint import load_estimator

    torch.set_num_threads(1)
    env = GraspEnv(object="box", ground_truth=False)
    env.reset(seed=0)
    K = env.renderer.K
    cam = env.renderer.camera_pose(env.scene.data)
    ests = {
        "baseline": load_estimator(argv[0]).replace(mode_check="contour", ambiguity_test="pca"),
        "shipped": load_estimator("assets/checkpoints/multi"),
    }
    perceivers = {k: EstimatorPerceiver(e, env, mode_check="contour") for k, e in ests.items()}
    samples: dict[str, list[float]] = {}
    for _ in range(3):  # interleaved, so that both see the same machine state
        for name, est in ests.items():
            image = env.renderer.rgb(env.scene.data)
            perceiver = perceivers[name]
            # A region-of-interest checkpoint renders its windows as the envs do.
            roi = perceiver.roi_renderer if est.roi_size else None
            samples.setdefault(f"{name}_detect_ms", []).append(
                median_ms(
                    lambda est=est, image=image, roi=roi: est.detect(image, K, roi_renderer=roi),
                    60,
                )
            )
            samples.setdefault(f"{name}_frame_ms", []).append(
                median_ms(
                    lambda p=perceiver: p.perceive(env.renderer.rgb(env.scene.data), K, cam, "box"),
                    60,
                )
            )
    result: dict[str, object] = {k: float(np.median(v)) for k, v in samples.items()}
    # Same process, same frames, interleaved: the ratio holds on a machine of any speed.
    result["baseline_over_shipped_frame"] = float(
        np.median(np.divide(samples["baseline_frame_ms"], samples["shipped_frame_ms"]))
    )
    with open("/proc/cpuinfo") as fh:
        result["cpu"] = next(x for x in fh if x.startswith("model name")).split(":")[1].strip()
    print(json.dumps(result, indent=1))
    if "--json" in argv:
        write_json_atomic(argv[argv.index("--json") + 1], result)
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
