"""A/B of Mesa llvmpipe's rasteriser threads (``LP_NUM_THREADS``): the envs' perception per
frame and Grasp-v0 env steps per second with llvmpipe's own default (one worker thread per
core) against ``0`` (rasterise in the calling thread, what ``import ambigrasp`` sets when the
variable is unset); issue 15's 15 ms per frame and issue 17's throughput; not a test.

llvmpipe reads the variable once, when a process makes its first GL context, so each arm runs
in its own child process, the arms alternating for ``--rounds`` rounds (a busy machine then
slows both alike). Each child, on one thread: :func:`ambigrasp.bench.perception_breakdown`
(``--repeats`` frames of the box scene: a 128 px render + ``EstimatorPerceiver.perceive``, and
its stages), then oracle and ``multi`` Grasp-v0 (box) env steps per second, the two envs
interleaved (``--env-repeats`` x ``--env-steps`` random-action steps, medians). The report
gives each arm's medians over the rounds and the new default's over the old one's.

Usage::

    MUJOCO_GL=egl python benchmarks/llvmpipe_threads_ab.py [--rounds 3] \\
        [--json benchmarks/results/llvmpipe_threads_ab.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

CHILD_FIGURES = (
    "perception_ms_per_frame",
    "perception_render_ms",
    "perception_detect_ms",
    "perception_pose_stage_ms",
    "perception_analysis_ms",
    "perception_floor_ms",
    "perception_over_floor",
    "oracle_steps_per_s",
    "multi_steps_per_s",
    "multi_over_oracle",
)


def child(repeats: int, env_steps: int, env_repeats: int) -> dict[str, float]:
    """The figures of one arm, in this process (its LP_NUM_THREADS as inherited)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import gymnasium as gym
    import numpy as np
    import torch

    import ambigrasp  # noqa: F401  (registers the envs, sets the renderer's defaults)
    from ambigrasp.bench import perception_breakdown

    torch.set_num_threads(1)
    env = gym.make("ambigrasp/Grasp-v0", object="box", perception="multi")
    env.reset(seed=0)
    base = env.unwrapped
    out = perception_breakdown(base._perceiver, base, repeats)
    envs = {
        "oracle": gym.make("ambigrasp/Grasp-v0", object="box", perception="oracle"),
        "multi": env,
    }
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (env_steps, *env.action_space.shape)).astype(np.float32)
    rates: dict[str, list[float]] = {k: [] for k in envs}
    for rep in range(env_repeats + 1):
        for name in envs if rep % 2 == 0 else reversed(envs):
            e = envs[name]
            e.reset(seed=1000 + rep)
            t0 = time.perf_counter()
            for a in actions:
                _, _, terminated, truncated, _ = e.step(a)
                if terminated or truncated:
                    e.reset()
            if rep:  # the first round warms up
                rates[name].append(env_steps / (time.perf_counter() - t0))
    out["oracle_steps_per_s"] = float(np.median(rates["oracle"]))
    out["multi_steps_per_s"] = float(np.median(rates["multi"]))
    out["multi_over_oracle"] = out["multi_steps_per_s"] / out["oracle_steps_per_s"]
    for e in envs.values():
        e.close()
    return out


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds of the two arms")
    p.add_argument("--repeats", type=int, default=200, help="perception frames per child")
    p.add_argument("--env-steps", type=int, default=20, help="env steps per timed run")
    p.add_argument("--env-repeats", type=int, default=5, help="timed runs per env and child")
    p.add_argument("--json", default=None, help="write the figures here")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    for name in ("rounds", "repeats", "env_steps", "env_repeats"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.child:
        print(json.dumps(child(args.repeats, args.env_steps, args.env_repeats)))
        return 0

    import numpy as np

    from ambigrasp.bench import machine_description
    from ambigrasp.cli_common import check_output_paths
    from ambigrasp.fileio import write_json_atomic

    check_output_paths(args)
    cores = os.cpu_count() or 1
    # llvmpipe's default is one thread per core; naming it keeps ambigrasp's default out.
    arms = {"llvmpipe_default": str(cores), "calling_thread": "0"}
    runs: dict[str, list[dict[str, float]]] = {a: [] for a in arms}
    cmd = [
        sys.executable,
        os.path.abspath(__file__),
        "--child",
        "--repeats",
        str(args.repeats),
        "--env-steps",
        str(args.env_steps),
        "--env-repeats",
        str(args.env_repeats),
    ]
    for r in range(args.rounds):
        for arm in arms if r % 2 == 0 else list(arms)[::-1]:
            env = {**os.environ, "LP_NUM_THREADS": arms[arm], "MUJOCO_GL": "egl"}
            res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
            if res.returncode != 0:
                sys.stderr.write(res.stderr)
                return res.returncode
            runs[arm].append(json.loads(res.stdout.strip().splitlines()[-1]))
            print(
                f"round {r + 1} {arm} (LP_NUM_THREADS={arms[arm]}): "
                f"{runs[arm][-1]['perception_ms_per_frame']:.2f} ms/frame, "
                f"multi/oracle {runs[arm][-1]['multi_over_oracle']:.2f}",
                flush=True,
            )
    medians = {
        a: {k: float(np.median([x[k] for x in runs[a]])) for k in CHILD_FIGURES} for a in arms
    }
    new, old = medians["calling_thread"], medians["llvmpipe_default"]
    result: dict[str, Any] = {
        "command": "python benchmarks/llvmpipe_threads_ab.py " + " ".join(argv),
        "arms": arms,
        "medians": medians,
        "calling_thread_over_default": {
            k: new[k] / old[k]
            for k in ("perception_ms_per_frame", "oracle_steps_per_s", "multi_steps_per_s")
        },
        "runs": runs,
        "machine": machine_description(),
    }
    print(
        json.dumps(
            {k: result[k] for k in ("arms", "medians", "calling_thread_over_default")}, indent=1
        )
    )
    if args.json:
        write_json_atomic(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
