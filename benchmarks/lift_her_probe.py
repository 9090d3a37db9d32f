"""Why SAC + HER does not learn Lift-v0 from the hover start, and what the curricula change.

Issue 17 asks for SAC + HER on Lift-v0 from scratch. train-policy's zoo recipe (sparse reward,
HER 'future' k=4, hover start) stays at 0% success to 139k steps: of the episodes it replays,
those that moved the object 1 cm fall from 11.6% to 0.6% (the agent learns to keep away,
because HER's relabelled goals are where the object lay still). This script trains SAC + HER
with the Lift-v0 training curricula (goal heights drawn per episode, in-hand and pregrasp
starts) and observation normalisation (SB3's VecNormalize, as Fetch's HER baselines
normalise), and evaluates the deterministic policy every ``--eval-freq`` steps on the
REGISTERED task (hover start, goal 18 cm above the object; seeds 100000 + i, as train-policy's
curves) and on in-hand starts (how far it has learned the carry).

    MUJOCO_GL=egl python benchmarks/lift_her_probe.py --steps 300000 --goal-low 0 \
        --in-hand 0.5 --normalize --json benchmarks/results/lift_her/recipe_300k_seed0.json
    python benchmarks/lift_her_probe.py --plot docs/lift_her.png \
        --curves benchmarks/results/lift_her/{goals,inhand,recipe}*.json
    python benchmarks/lift_her_probe.py --merge-into benchmarks/results/rl_curves.json \
        --png docs/rl_curves.png --curves benchmarks/results/lift_her/recipe_300k_seed*.json

The setting ``--goal-low 0 --in-hand 0.5 --normalize`` (train-freq 2) is the zoo recipe that
``train-policy --env ambigrasp/Lift-v0 --algo sac`` trains with by default (assets/zoo/sac.yml):
the same model, envs and seed, so the same training, parameter for parameter. ``--merge-into``
adds such curves (the registered task's success) to train-policy's learning-curve file
(``rl_curves.json`` + CSV + PNG, replacing a run of the same arm and seed), as it does
train-policy's own ``curve.json`` of a Lift-v0 SAC run (``benchmarks/rl_curves.py --arms
Lift-v0:sac:oracle:world``; its ``config.json`` beside it must show the recipe); curves of any
other setting are refused.

Figures: AMD EPYC, one core, ~60 env steps/s (one gradient step per 2 env steps).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import ambigrasp  # noqa: F401  (registers the ids)
from ambigrasp.fileio import write_json_atomic


def evaluate(model: Any, env: gym.Env, norm: Any, episodes: int) -> tuple[float, float]:
    """(success rate, median over episodes of the highest lift in cm) of the deterministic
    policy on ``episodes`` episodes reset with seeds 100000 + i."""
    wins, lifts = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=100_000 + i)
        best, info = 0.0, {}
        for _ in range(50):
            action, _ = model.predict(norm.normalize_obs(obs) if norm else obs, deterministic=True)
            obs, _, _, trunc, info = env.step(action)
            best = max(best, float(info["lift_height_m"]))
            if trunc:
                break
        wins.append(float(info["is_success"]))
        lifts.append(best)
    return float(np.mean(wins)), float(np.median(lifts) * 100.0)


def _label(a: dict[str, Any]) -> str:
    parts = [a["perception"], f"seed {a['seed']}"]
    if a.get("in_hand"):
        parts.append(f"in-hand {a['in_hand']:g}")
    if a.get("pregrasp"):
        parts.append(f"pregrasp {a['pregrasp']:g}")
    if a.get("goal_low", 0.18) < 0.18:
        parts.append(f"goals {100 * a['goal_low']:g}-18 cm")
    if a.get("goal_xy_range"):
        parts.append(f"x-y +-{100 * a['goal_xy_range']:g} cm")
    if a.get("normalize"):
        parts.append("normalised")
    return ", ".join(parts)


RECIPE = {"goal_low": 0.0, "in_hand": 0.5, "pregrasp": 0.0, "normalize": True, "train_freq": 2}
"""The probe arguments of the zoo's Lift-v0 recipe (train-policy's defaults)."""
CURVES_TITLE = "deterministic policy, 50 episodes per point; mean and min-max over seeds"


def merge_into(paths: list[str], target: Path, png: Path | None = None) -> list[Path]:
    """Add the recipe curves at ``paths`` to the learning-curve file ``target``
    (:mod:`ambigrasp.policies.curves`: JSON, CSV and PNG beside it) as
    ``ambigrasp/Lift-v0 / sac / <perception> / world`` runs (the PNG at ``png`` when given);
    returns the paths written."""
    from ambigrasp.policies.curves import _run_key, default_paths, write_curves

    runs = json.loads(target.read_text())["runs"] if target.is_file() else []
    new = []
    for path in paths:
        log = json.loads(Path(path).read_text())
        if "args" not in log:
            new.append(_train_policy_run(Path(path), log))
            continue
        a = log["args"]
        off = {k: a.get(k) for k, v in RECIPE.items() if a.get(k) != v}
        if off:
            raise ValueError(
                f"{path} was not trained with the zoo recipe {RECIPE} (differs in {off}); "
                "only recipe curves are train-policy's curves"
            )
        new.append(
            {
                "env": "ambigrasp/Lift-v0",
                "algo": "sac",
                "perception": a["perception"],
                "action_frame": "world",
                "seed": int(a["seed"]),
                "steps": [int(x) for x in log["steps"]],
                "success_rate": [float(x) for x in log["success_rate"]],
            }
        )
    keys = {_run_key(r) for r in new}
    if len(keys) < len(new):
        raise ValueError(f"two of {paths} are the same arm and seed")
    merged = sorted([r for r in runs if _run_key(r) not in keys] + new, key=_run_key)
    csv_path, png_path = default_paths(target)
    return write_curves({"runs": merged}, target, csv_path, png or png_path, title=CURVES_TITLE)


TRAIN_POLICY_RECIPE = {
    "goal_height_low": 0.0,
    "in_hand_start": 0.5,
    "pregrasp_start": 0.0,
    "normalize": True,
    "train_freq": 2,
}
"""The same recipe as train-policy's resolved config fields (its ``config.json``)."""


def _train_policy_run(path: Path, curve: dict[str, object]) -> dict[str, object]:
    """A train-policy ``curve.json`` (its ``config.json`` beside it) as a learning-curve run;
    ValueError unless it is SAC on Lift-v0 trained with the recipe."""
    config_path = path.parent / "config.json"
    if "env" not in curve or not config_path.is_file():
        raise ValueError(
            f"{path} is neither a probe curve (no 'args') nor a train-policy curve.json with "
            "its config.json beside it"
        )
    cfg = json.loads(config_path.read_text())
    off = {k: cfg.get(k) for k, v in TRAIN_POLICY_RECIPE.items() if cfg.get(k) != v}
    if curve["env"] != "ambigrasp/Lift-v0" or curve["algo"] != "sac" or off:
        raise ValueError(
            f"{path} is {curve['env']} / {curve['algo']}, differing from the zoo recipe "
            f"{TRAIN_POLICY_RECIPE} in {off}; only Lift-v0 SAC recipe curves are merged"
        )
    from ambigrasp.policies.curves import read_curve

    return read_curve(path)


def plot(paths: list[str], png: Path) -> None:
    """Success on the registered task against env steps, one line per curve JSON."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ambigrasp.fileio import write_bytes_atomic

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for path in paths:
        log = json.loads(Path(path).read_text())
        if "steps" not in log or "args" not in log:
            raise ValueError(f"{path} is not a probe curve (it has no 'steps' and 'args')")
        ax.plot(log["steps"], log["success_rate"], marker=".", label=_label(log["args"]))
    ax.set_xlabel("env steps")
    ax.set_ylabel("success, registered task (hover start)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("SAC + HER on Lift-v0: deterministic policy, 50 episodes per point")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes_atomic(png, buf.getvalue())


def main(argv: list[str] | None = None) -> int:
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=150_000, help="env steps (default: 150000)")
    ap.add_argument("--perception", default="oracle", choices=["oracle", "single", "multi"])
    ap.add_argument("--goal-low", type=float, default=0.18, help="training goal heights drawn "
                    "in [goal-low, 0.18] m (default 0.18: the registered goal)")  # fmt: skip
    ap.add_argument("--in-hand", type=float, default=0.0, help="in-hand start probability")
    ap.add_argument("--pregrasp", type=float, default=0.0, help="pregrasp start probability")
    ap.add_argument("--normalize", action="store_true", help="VecNormalize the observations")
    ap.add_argument("--train-freq", type=int, default=2, help="env steps per gradient step")
    ap.add_argument("--eval-freq", type=int, default=5000)
    ap.add_argument("--eval-episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="where the curve goes (written atomically)")
    ap.add_argument("--plot", metavar="PNG", help="train nothing: draw the --curves into PNG")
    ap.add_argument("--curves", nargs="+", default=[], help="curve JSONs for --plot")
    ap.add_argument("--merge-into", metavar="JSON", help="train nothing: add the recipe --curves "
                    "to this rl_curves.json (and its CSV, PNG)")  # fmt: skip
    ap.add_argument("--png", help="--merge-into: where the PNG goes (default: beside the JSON)")
    args = ap.parse_args(argv)
    if args.merge_into:
        if not args.curves:
            ap.error("--merge-into needs --curves FILE [FILE ...]")
        try:
            merge_into(args.curves, Path(args.merge_into), Path(args.png) if args.png else None)
        except ValueError as exc:
            ap.error(str(exc))
        return 0
    if args.plot:
        if not args.curves:
            ap.error("--plot needs --curves FILE [FILE ...]")
        try:
            plot(args.curves, Path(args.plot))
        except ValueError as exc:
            ap.error(str(exc))
        return 0
    if not args.json:
        ap.error("--json is required to train (or --plot PNG --curves ... to draw)")
    if not 0.0 <= args.goal_low <= 0.18:
        ap.error(f"--goal-low must be in [0, 0.18] m, got {args.goal_low}")
    torch.set_num_threads(1)
    train_kwargs = dict(
        perception=args.perception,
        goal_height_m=(args.goal_low, 0.18),
        in_hand_start_prob=args.in_hand,
        pregrasp_start_prob=args.pregrasp,
    )
    env = make_vec_env("ambigrasp/Lift-v0", n_envs=1, seed=args.seed, env_kwargs=train_kwargs)
    norm = None
    if args.normalize:
        norm = env = VecNormalize(env, norm_obs=True, norm_reward=False, clip_obs=5.0, gamma=0.95)
    registered = gym.make("ambigrasp/Lift-v0", perception=args.perception)
    in_hand = gym.make("ambigrasp/Lift-v0", perception=args.perception, in_hand_start_prob=1.0)
    # The zoo entry's SAC + HER (assets/zoo/sac.yml), but one gradient step per train_freq steps.
    model = SAC(
        "MultiInputPolicy",
        env,
        buffer_size=400_000,
        learning_starts=1000,
        batch_size=256,
        learning_rate=1e-3,
        gamma=0.95,
        tau=0.05,
        train_freq=args.train_freq,
        gradient_steps=1,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(goal_selection_strategy="future", n_sampled_goal=4),
        policy_kwargs=dict(net_arch=[256, 256, 256]),
        device="cpu",
        seed=args.seed,
    )
    log: dict[str, Any] = {"args": vars(args), "machine_note": "one CPU core", "steps": []}
    for key in ("success_rate", "median_lift_cm", "in_hand_success_rate", "in_hand_lift_cm"):
        log[key] = []
    log["train_success_window"], log["wall_s"] = [], []
    t0 = time.perf_counter()

    class Curve(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.window: list[float] = []

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    self.window = [*self.window, float(info["is_success"])][-100:]
            if self.num_timesteps % args.eval_freq == 0:
                s, lift = evaluate(model, registered, norm, args.eval_episodes)
                hs, hlift = evaluate(model, in_hand, norm, 20)
                for key, v in zip(
                    ("success_rate", "median_lift_cm", "in_hand_success_rate", "in_hand_lift_cm"),
                    (s, lift, hs, hlift),
                    strict=True,
                ):
                    log[key].append(round(v, 4))
                log["steps"].append(self.num_timesteps)
                log["train_success_window"].append(float(np.mean(self.window or [0.0])))
                log["wall_s"].append(round(time.perf_counter() - t0, 1))
                print(json.dumps({k: v[-1] for k, v in log.items() if isinstance(v, list)}))
                sys.stdout.flush()
                write_json_atomic(Path(args.json), log)
            return True

    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    model.learn(args.steps, callback=Curve())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
