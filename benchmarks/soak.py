"""Soak test: many Grasp-v0 episodes, RSS sampled along the way, slope printed.

    python benchmarks/soak.py --episodes 10000 --perception multi --json benchmarks/results/soak.json
    python benchmarks/soak.py --episodes 1000 --workers 4      # SubprocVecEnv, concurrent renders

A flat memory profile has a slope of ~0 MiB per 1k episodes after warm-up; a GL context or
renderer leak shows up as a steady climb. ``--recreate-every N`` also closes and re-makes the
env every N episodes, to catch per-env leaks (renderers released in close()); ``--renders``
soaks one renderer and then renderer create/close cycles alone. The JSON keeps every RSS
sample (``rss_samples_mb``: ``[episode, MiB]``).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np


def rss_mb() -> float:
    """Current resident set size of this process in MiB (Linux /proc)."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def soak_single(episodes: int, perception: str, recreate_every: int, sample_every: int) -> dict:
    import gymnasium as gym

    import ambigrasp  # noqa: F401
    from ambigrasp.policies.scripted import ScriptedGraspPolicy

    env = gym.make("ambigrasp/Grasp-v0", perception=perception)
    policy = ScriptedGraspPolicy(env.unwrapped.class_names)
    samples: list[tuple[int, float]] = []
    wins = 0
    t0 = time.perf_counter()
    for ep in range(episodes):
        if recreate_every and ep and ep % recreate_every == 0:
            env.close()
            env = gym.make("ambigrasp/Grasp-v0", perception=perception)
        obs, _ = env.reset(seed=ep)
        _, _, _, _, info = env.step(policy.predict(obs))
        wins += bool(info["is_success"])
        if ep % sample_every == 0:
            samples.append((ep, rss_mb()))
        if ep and ep % 1000 == 0:
            print(
                f"{ep} episodes, {time.perf_counter() - t0:.0f} s, {rss_mb():.1f} MiB",
                file=sys.stderr,
            )
    env.close()
    return _summary(samples, episodes, wins, time.perf_counter() - t0)


def _rss_of(pid: int) -> float:
    with open(f"/proc/{pid}/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def soak_vec(episodes: int, workers: int, perception: str) -> dict:
    """``SubprocVecEnv`` with ``workers`` processes rendering and perceiving concurrently.

    Also checks determinism across processes: worker ``i``'s first observation (seed ``i``)
    must equal an in-process env's ``reset(seed=i)``, bit for bit. Worker RSS is sampled at
    the start (after the first reset) and at the end.
    """
    import gymnasium as gym
    from stable_baselines3.common.vec_env import SubprocVecEnv

    def make() -> gym.Env:
        import ambigrasp  # noqa: F401

        return gym.make("ambigrasp/Grasp-v0", perception=perception)

    venv = SubprocVecEnv([make] * workers)
    venv.seed(0)
    first = venv.reset()
    local = make()
    same = True
    for i in range(workers):
        obs, _ = local.reset(seed=i)
        same &= all(np.array_equal(first[k][i], obs[k]) for k in obs)
    local.close()
    pids = [p.pid for p in venv.processes]
    rss_start = [_rss_of(pid) for pid in pids]
    rng = np.random.default_rng(0)
    done_eps = wins = 0
    t0 = time.perf_counter()
    next_report = 100
    while done_eps < episodes:
        _, _, dones, infos = venv.step(rng.uniform(-1, 1, (workers, 4)).astype(np.float32))
        done_eps += int(dones.sum())
        wins += sum(bool(i.get("is_success")) for i, d in zip(infos, dones, strict=True) if d)
        if done_eps >= next_report:
            print(f"{done_eps} episodes, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
            next_report += 100
    seconds = time.perf_counter() - t0
    rss_end = [_rss_of(pid) for pid in pids]
    venv.close()
    return {
        "episodes": done_eps,
        "workers": workers,
        "random_policy_successes": wins,
        "seconds": seconds,
        "episodes_per_s": done_eps / seconds,
        "first_obs_equal_in_process": bool(same),
        "worker_rss_start_mb": rss_start,
        "worker_rss_end_mb": rss_end,
    }


def soak_renders(renders: int, cycles: int) -> dict:
    """RSS over ``renders`` alternating RGB/segmentation renders of one renderer, then over
    ``cycles`` renderer create/render/close cycles (a GL context leak shows in the second)."""
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.envs.rendering import SceneRenderer

    env = GraspEnv(object="cup", ground_truth=False)
    env.reset(seed=0)
    xs, ys = [], []
    for i in range(renders):
        (env.renderer.rgb if i % 2 == 0 else env.renderer.segmentation)(env.scene.data)
        if i % 500 == 0:
            xs.append(i)
            ys.append(rss_mb())
    x, y = np.array(xs), np.array(ys)
    warm = x >= min(1000, renders // 5)
    slope = float(np.polyfit(x[warm], y[warm], 1)[0] * 10000) if warm.sum() >= 3 else float("nan")
    before = rss_mb()
    for _ in range(cycles):
        r = SceneRenderer(env.scene.model, "perception", 128, 128)
        r.rgb(env.scene.data)
        r.close()
    after = rss_mb()
    env.close()
    return {
        "renders": renders,
        "rss_start_mb": float(y[0]),
        "rss_end_mb": float(y[-1]),
        "rss_slope_mb_per_10k_renders": slope,
        "renderer_cycles": cycles,
        "rss_growth_per_renderer_cycle_kb": (after - before) * 1024 / max(cycles, 1),
    }


def _summary(samples: list[tuple[int, float]], episodes: int, wins: int, seconds: float) -> dict:
    eps = np.array([s[0] for s in samples], dtype=float)
    rss = np.array([s[1] for s in samples])
    warm = eps >= min(500, episodes // 5)  # ignore allocator warm-up
    slope = (
        float(np.polyfit(eps[warm], rss[warm], 1)[0] * 1000) if warm.sum() >= 3 else float("nan")
    )
    return {
        "episodes": episodes,
        "rss_samples_mb": [[int(e), round(float(r), 2)] for e, r in zip(eps, rss, strict=True)],
        "success_rate": wins / episodes,
        "rss_start_mb": float(rss[0]),
        "rss_end_mb": float(rss[-1]),
        "rss_slope_mb_per_1k_episodes": slope,
        "seconds": seconds,
        "episodes_per_s": episodes / seconds,
    }


def main() -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--episodes", type=int, default=10000)
    p.add_argument("--perception", default="multi", choices=["oracle", "single", "multi"])
    p.add_argument(
        "--workers", type=int, default=0, help="> 0: SubprocVecEnv with this many workers"
    )
    p.add_argument(
        "--recreate-every",
        type=int,
        default=0,
        help="close and re-make the env this often (0: never, the default)",
    )
    p.add_argument("--sample-every", type=int, default=100)
    p.add_argument(
        "--renders",
        type=int,
        default=0,
        help="> 0: render soak (this many renders, then 200 renderer cycles) instead",
    )
    p.add_argument("--json", default=None)
    args = p.parse_args()
    if args.renders > 0:
        result = soak_renders(args.renders, 200)
    elif args.workers > 0:
        result = soak_vec(args.episodes, args.workers, args.perception)
    else:
        result = soak_single(args.episodes, args.perception, args.recreate_every, args.sample_every)
    result["perception"] = args.perception
    print(json.dumps(result, indent=2))
    if args.json:
        from ambigrasp.fileio import write_json_atomic

        write_json_atomic(Path(args.json), result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
