"""Env throughput of Grasp-v0 in vector envs, batched and unbatched perception (issue 17; not
a test).

For each vector env (SB3's ``DummyVecEnv`` and ``SubprocVecEnv``) and ``n_envs`` (2 and 4):
env steps per second of ``oracle`` perception and of ``multi`` perception with the unbatched
envs (every env runs its own networks) and with the batched ones
(``ambigrasp.policies.vec_perception``: ``BatchedDummyVecEnv`` takes the envs one at a time
in one process and runs the networks once for the envs that perceive in a step;
``BatchedSubprocVecEnv`` keeps one process per env and runs the networks once, in the main
process, for the workers that wait). Grasp-v0 perceives at every reset, i.e. at every step
(one grasp attempt per episode), so every env perceives in every vector step.

Each figure is the median over ``--repeats`` runs of ``--steps`` vector steps with random
actions, after a warm-up, the three arms of a row interleaved run by run in rotating order (a
shared machine's load then slows them alike); every process runs on one thread (``torch.set_num_threads(1)``,
``OMP_NUM_THREADS=1``). ``multi_over_oracle`` is multi's rate over oracle's in the same
vector env and ``n_envs``; ``batched_speedup`` the batched multi rate over the unbatched one.

Usage::

    MUJOCO_GL=egl python benchmarks/vec_throughput.py [--quick] [--json PATH]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy/torch load; the workers inherit it
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

ENV_ID = "ambigrasp/Grasp-v0"


ARMS = (("oracle", False), ("multi", False), ("multi", True))
"""(perception, batched) of each vector env of a cell; oracle never detects, so it is
measured unbatched only."""


def measure_cell(
    vec_env_cls: str,
    n_envs: int,
    steps: int,
    repeats: int,
    warmup: int,
    env_kwargs: dict[str, Any],
) -> dict[str, Any]:
    """One row: the :data:`ARMS` of one vector env class and ``n_envs``, their repeats
    interleaved (oracle, unbatched, batched; then unbatched, batched, oracle; ...) so that
    all three see the same machine load; medians of env steps/s and the ratios."""
    from ambigrasp.policies.vec_perception import make_batched_vec_env

    venvs = []
    try:
        for perception, batched in ARMS:
            venvs.append(
                make_batched_vec_env(
                    ENV_ID,
                    n_envs,
                    vec_env_cls,
                    batched=batched,
                    seed=0,
                    env_kwargs={**env_kwargs, "perception": perception},
                )
            )
        rng = np.random.default_rng(0)
        shape = (n_envs, *venvs[0].action_space.shape)
        for venv in venvs:
            venv.reset()
            for _ in range(warmup):
                venv.step(rng.uniform(-1, 1, shape).astype(np.float32))
        service = getattr(venvs[2], "service", None)
        before = (service.batches, service.images) if service is not None else (0, 0)
        rates: list[list[float]] = [[] for _ in venvs]
        for r in range(repeats):
            for j in range(len(venvs)):
                k = (j + r) % len(venvs)  # each arm goes first, second, third in turn
                venv = venvs[k]
                t0 = time.perf_counter()
                for _ in range(steps):
                    venv.step(rng.uniform(-1, 1, shape).astype(np.float32))
                rates[k].append(steps * n_envs / (time.perf_counter() - t0))
        oracle, unbatched, batched_rate = (float(np.median(r)) for r in rates)
        cell: dict[str, Any] = {
            "vec_env": vec_env_cls,
            "n_envs": n_envs,
            "oracle_steps_per_s": oracle,
            "multi_unbatched_steps_per_s": unbatched,
            "multi_batched_steps_per_s": batched_rate,
            "multi_unbatched_over_oracle": unbatched / oracle,
            "multi_batched_over_oracle": batched_rate / oracle,
            "batched_speedup": batched_rate / unbatched,
        }
        if service is not None and service.batches > before[0]:
            cell["images_per_batch"] = (service.images - before[1]) / (service.batches - before[0])
        return cell
    finally:
        for venv in venvs:
            venv.close()


def run(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    env_kwargs: dict[str, Any] = {"object": args.object}
    rows = []
    for vec in args.vec:
        for n in args.n_envs:
            cell = measure_cell(vec, n, args.steps, args.repeats, args.warmup, env_kwargs)
            rows.append(cell)
            print(_row(cell), flush=True)
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(x for x in fh if x.startswith("model name")).split(":", 1)[1].strip()
    except (OSError, StopIteration):
        pass
    return {
        "rows": rows,
        "settings": {
            "env": ENV_ID,
            "env_kwargs": env_kwargs,
            "steps": args.steps,
            "repeats": args.repeats,
            "warmup": args.warmup,
            "threads_per_process": 1,
        },
        "machine": {"cpu": cpu, "cores": os.cpu_count()},
    }


HEADER = (
    "| vec env | n_envs | oracle steps/s | multi steps/s (unbatched) | multi steps/s (batched) "
    "| multi/oracle (unbatched) | multi/oracle (batched) | batched speedup |"
)


def _row(c: dict[str, Any]) -> str:
    return (
        f"| {c['vec_env']} | {c['n_envs']} | {c['oracle_steps_per_s']:.1f} "
        f"| {c['multi_unbatched_steps_per_s']:.1f} | {c['multi_batched_steps_per_s']:.1f} "
        f"| {c['multi_unbatched_over_oracle']:.2f} | {c['multi_batched_over_oracle']:.2f} "
        f"| {c['batched_speedup']:.2f}x |"
    )


def format_table(result: dict[str, Any]) -> str:
    lines = [HEADER, "|---|---:|---:|---:|---:|---:|---:|---:|"]
    lines += [_row(c) for c in result["rows"]]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer steps and repeats (smoke run)")
    p.add_argument("--steps", type=int, default=None, help="vector steps per repeat")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats (median)")
    p.add_argument("--warmup", type=int, default=2, help="untimed vector steps first")
    p.add_argument("--object", default="box", help="Grasp-v0's object kwarg (default: box)")
    p.add_argument("--vec", nargs="+", default=["dummy", "subproc"], choices=["dummy", "subproc"])
    p.add_argument("--n-envs", nargs="+", type=int, default=[2, 4])
    p.add_argument("--json", default=None, help="write the rows and settings here")
    args = p.parse_args(argv)
    if args.steps is None:
        args.steps = 3 if args.quick else 8
    if args.repeats is None:
        args.repeats = 1 if args.quick else 7
    for name in ("steps", "repeats"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if any(n < 1 for n in args.n_envs):
        p.error(f"--n-envs must be >= 1, got {args.n_envs}")
    print(HEADER + "\n|---|---:|---:|---:|---:|---:|---:|---:|", flush=True)
    result = run(args)
    if args.json:
        from ambigrasp.fileio import write_json_atomic

        write_json_atomic(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
