"""How often a Lift-v0 SAC + HER run touched the object: interaction per fifth of its buffer.

Reads the newest replay buffer a train-policy run saved (``checkpoints/*replay_buffer_*.pkl``,
SB3's own pickle: open only buffers your own runs wrote) and prints, per fifth of the
episodes in it, the share that moved the object >= 1 cm in x-y and that lifted it >= 1, 3 and
8 cm (``achieved_goal`` is the true object position), and where the hand was on average.

    python benchmarks/her_buffer_stats.py \
        runs/rl_curves/Lift-v0__oracle__world__sac/seed_0/checkpoints/model_replay_buffer_130000_steps.pkl

The zoo recipe's run (README, *SAC + HER on Lift-v0*): moved 11.6% -> 0.6%, lifted 1 cm
4.0% -> 0.2% from the first fifth to the last; the hand ended 26 cm up.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np


def interaction_by_chunk(
    start_goals: np.ndarray, episode_goals: list[np.ndarray], chunks: int = 5
) -> list[dict[str, float]]:
    """Per consecutive chunk of episodes: the share that moved the object >= 1 cm in x-y and
    lifted it >= 1 / 3 / 8 cm, and the largest lift (m).

    Args:
        start_goals: (E, 3) the object position before each episode's first action.
        episode_goals: E arrays (T_e, 3) of the object position after each step.
        chunks: how many consecutive chunks to split the E episodes into.
    """
    if len(episode_goals) != len(start_goals) or len(start_goals) < chunks:
        raise ValueError(
            f"need one start per episode and >= {chunks} episodes, got {len(start_goals)} "
            f"starts and {len(episode_goals)} episodes"
        )
    lift = np.array([g[:, 2].max() - s[2] for s, g in zip(start_goals, episode_goals, strict=True)])
    move = np.array(
        [
            np.linalg.norm(g[:, :2] - s[:2], axis=1).max()
            for s, g in zip(start_goals, episode_goals, strict=True)
        ]
    )
    out = []
    for k in range(chunks):
        sl = slice(k * len(lift) // chunks, (k + 1) * len(lift) // chunks)
        out.append(
            {
                "moved_1cm": float(np.mean(move[sl] > 0.01)),
                "lifted_1cm": float(np.mean(lift[sl] > 0.01)),
                "lifted_3cm": float(np.mean(lift[sl] > 0.03)),
                "lifted_8cm": float(np.mean(lift[sl] > 0.08)),
                "max_lift_m": float(lift[sl].max()),
            }
        )
    return out


def buffer_episodes(buffer: Any) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """(start goals, per-episode achieved goals, TCP heights of the transitions) of the
    finished episodes of an SB3 ``HerReplayBuffer`` (first env)."""
    n = buffer.buffer_size if buffer.full else buffer.pos
    ag = buffer.observations["achieved_goal"][:n, 0]
    ag_next = buffer.next_observations["achieved_goal"][:n, 0]
    starts, lengths = buffer.ep_start[:n, 0], buffer.ep_length[:n, 0]
    firsts = [int(s) for s in np.unique(starts) if lengths[s] > 0]
    goals = [ag_next[s : s + int(lengths[s])] for s in firsts]
    tcp_z = buffer.observations["observation"][:n, 0, 2]
    return ag[firsts], goals, tcp_z


def main(argv: list[str] | None = None) -> int:
    from stable_baselines3.common.save_util import load_from_pkl

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("buffer", help="a replay buffer .pkl a train-policy run of yours saved")
    ap.add_argument("--chunks", type=int, default=5)
    args = ap.parse_args(argv)
    buffer = load_from_pkl(args.buffer)
    start, goals, tcp_z = buffer_episodes(buffer)
    rows = interaction_by_chunk(start, goals, args.chunks)
    last = tcp_z[-max(1, len(tcp_z) // args.chunks) :]
    print(json.dumps({"episodes": len(goals), "chunks": rows, "tcp_z_mean_last_chunk_m":
                      round(float(last.mean()), 3)}, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
