"""Where a Lift-v0 policy's grasps fail (issue 17): per resting pose of one object, how often
the policy lifts it and how far its hand yaw is from the planned grasp's when the jaw closes,
beside the yaw window in which that grasp holds (geometry of the object and the 8 cm jaw).

For each of ``--episodes`` episodes (seeds ``--seed``, ``--seed`` + 1, ...; the registered
task, oracle perception unless ``--perception`` says otherwise) it records

* ``rest_height_m``: the object's resting height (its stable pose: the box lies flat at 2 cm,
  on its side at 3 cm, upright at 6 cm);
* ``tolerance_deg``: the half-width of the yaw window around the planner's grasp
  (:func:`ambigrasp.envs.planner.plan_top_down_grasp` on the true pose) in which the grasp is
  valid (:func:`ambigrasp.envs.planner.grasp_validity_over_yaws`, at the planned centre);
* ``low_yaw_error_deg``: the angle, modulo a half turn, between the hand yaw and the planned
  grasp yaw where the TCP came lowest before the object first rose 1 cm (the hand at the
  grasp; the closing jaw can still turn the object a little), and ``low_tcp_above_m``, the
  TCP's height there above the planned grasp's;
* ``lift_m`` (highest rise of the object) and ``success``.

Usage::

    MUJOCO_GL=egl python benchmarks/lift_grasp_probe.py \\
        --policy runs/rl_curves_lift_pose_oracle/Lift-v0__oracle__world__sac/seed_1/final_model.zip \\
        --object box --episodes 60 --json benchmarks/results/lift_her/grasp_probe_box_oracle_seed1.json

``--policy scripted`` runs the scripted controller
(:func:`ambigrasp.policies.scripted.scripted_lift_action`) instead: the same episodes solved
by the planner, for comparison.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

RISEN_M = 0.01  # the object has left the table (the grasp is made) once it rose this much
_YAW_GRID_DEG = 0.5


def yaw_tolerance_deg(obj: Any, R: np.ndarray, t: np.ndarray) -> tuple[float, float, float]:
    """(planned grasp yaw, half-width of the valid yaw window about it), degrees, and the
    planned TCP height (m)."""
    from ambigrasp.envs.planner import grasp_validity_over_yaws, plan_top_down_grasp

    grasp = plan_top_down_grasp(obj, R, t)
    offsets = np.radians(np.arange(0.0, 90.0 + _YAW_GRID_DEG, _YAW_GRID_DEG))
    ok_plus = grasp_validity_over_yaws(obj, R, t, grasp.position_m, grasp.yaw_rad + offsets)
    ok_minus = grasp_validity_over_yaws(obj, R, t, grasp.position_m, grasp.yaw_rad - offsets)
    ok = ok_plus & ok_minus
    half = float(np.degrees(offsets[np.argmin(ok)])) if not ok.all() else 90.0
    return float(np.degrees(grasp.yaw_rad)), half, float(grasp.position_m[2])


def run_episodes(
    act: Callable[[dict[str, np.ndarray]], np.ndarray],
    env: Any,
    object_name: str,
    episodes: int,
    seed: int,
) -> list[dict[str, Any]]:
    """One row per episode (module docstring)."""
    from ambigrasp.envs.lift import split_observation
    from ambigrasp.envs.objects import load_object
    from ambigrasp.envs.planner import wrap_half_turn
    from ambigrasp.perception.rotations import quat_to_matrix

    obj = load_object(object_name)
    rows = []
    base = env.unwrapped
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        t, q = base.scene.object_pose(base.object_name)
        R = quat_to_matrix(q)
        grasp_yaw, tol, grasp_z = yaw_tolerance_deg(obj, R, t)
        z0 = float(obs["achieved_goal"][2])
        lift, success, low_z, low_err = 0.0, False, np.inf, float("nan")
        done = False
        while not done:
            a = np.asarray(act(obs))
            o = split_observation(obs["observation"])
            tcp_z = float(o["tcp_position_m"][2])
            if lift < RISEN_M and tcp_z < low_z:
                hand = np.degrees(np.arctan2(o["yaw_sin_cos"][0], o["yaw_sin_cos"][1]))
                low_z = tcp_z
                low_err = float(abs(np.degrees(wrap_half_turn(np.radians(grasp_yaw - hand)))))
            obs, _, terminated, truncated, info = env.step(a)
            lift = max(lift, float(obs["achieved_goal"][2]) - z0)
            success = success or bool(info["is_success"])
            done = terminated or truncated
        rows.append(
            {
                "seed": seed + ep,
                "rest_height_m": round(z0, 4),
                "grasp_yaw_deg": grasp_yaw,
                "tolerance_deg": tol,
                "low_yaw_error_deg": low_err,
                "low_tcp_above_m": float(low_z - grasp_z),
                "lift_m": lift,
                "success": success,
            }
        )
    return rows


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per resting height: episodes, success and lift rates, the median yaw window, the median
    yaw error and height above the grasp where the hand came lowest, and how many episodes
    had the hand inside the window there (of the failures, how many came within 1 cm above
    the grasp)."""
    out = []
    for h in sorted({r["rest_height_m"] for r in rows}):
        group = [r for r in rows if abs(r["rest_height_m"] - h) < 0.003]
        if not group or any(abs(s["rest_height_m"] - h) < 0.003 for s in out):
            continue
        inside = [r for r in group if r["low_yaw_error_deg"] <= r["tolerance_deg"]]
        failed = [r for r in group if not r["success"]]
        out.append(
            {
                "rest_height_m": h,
                "episodes": len(group),
                "success_rate": float(np.mean([r["success"] for r in group])),
                "lifted_rate": float(np.mean([r["lift_m"] > 0.02 for r in group])),
                "tolerance_deg_median": float(np.median([r["tolerance_deg"] for r in group])),
                "low_yaw_error_deg_median": float(
                    np.median([r["low_yaw_error_deg"] for r in group])
                ),
                "low_tcp_above_m_median": float(np.median([r["low_tcp_above_m"] for r in group])),
                "inside_window": len(inside),
                "failures": len(failed),
                "failures_inside_window": sum(r in inside for r in failed),
                "failures_reached_grasp_height": sum(r["low_tcp_above_m"] <= 0.01 for r in failed),
            }
        )
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", required=True, help="a Lift-v0 policy zip, or 'scripted'")
    p.add_argument("--object", default="box")
    p.add_argument("--perception", default="oracle", choices=("oracle", "single", "multi"))
    p.add_argument("--episodes", type=int, default=60)
    p.add_argument("--seed", type=int, default=200_000)
    p.add_argument(
        "--hand-frame-axes",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the env's hand_frame_axes, as the policy was trained (default: the env's, on; "
        "--no-hand-frame-axes for policies trained without the key)",
    )
    p.add_argument("--json", default="")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")

    import gymnasium as gym

    import ambigrasp  # noqa: F401  (registers the envs)
    from ambigrasp.envs.objects import OBJECT_NAMES

    if args.object not in OBJECT_NAMES:
        p.error(f"--object {args.object!r}; allowed: {list(OBJECT_NAMES)}")
    if args.policy != "scripted" and not Path(args.policy).is_file():
        p.error(f"--policy {args.policy!r} is not a file; allowed: a policy zip or 'scripted'")
    env = gym.make(
        "ambigrasp/Lift-v0",
        object=args.object,
        perception=args.perception,
        **({} if args.hand_frame_axes is None else {"hand_frame_axes": args.hand_frame_axes}),
    )
    axes_on = "object_axes_hand" in env.observation_space.spaces
    try:
        if args.policy == "scripted":
            from ambigrasp.policies.scripted import scripted_lift_action

            names = env.unwrapped.class_names

            def act(obs: dict[str, np.ndarray]) -> np.ndarray:
                return scripted_lift_action(obs, names)
        else:
            from ambigrasp.policies.rl import load_policy_for_env

            act = load_policy_for_env(args.policy, env)
        rows = run_episodes(act, env, args.object, args.episodes, args.seed)
    finally:
        env.close()
    summary = summarise(rows)
    doc = {
        "command": " ".join(["python", "benchmarks/lift_grasp_probe.py", *(argv or sys.argv[1:])]),
        "policy": args.policy,
        "object": args.object,
        "perception": args.perception,
        "hand_frame_axes": axes_on,
        "success_rate": float(np.mean([r["success"] for r in rows])),
        "by_rest_height": summary,
        "episodes": rows,
    }
    print(f"{args.object}: success {doc['success_rate']:.2f} over {len(rows)} episodes")
    for s in summary:
        print(
            f"  rest {s['rest_height_m'] * 100:.1f} cm: {s['episodes']} ep, success "
            f"{s['success_rate']:.2f}, window +-{s['tolerance_deg_median']:.1f} deg; hand at its "
            f"lowest: yaw off {s['low_yaw_error_deg_median']:.1f} deg, "
            f"{s['low_tcp_above_m_median'] * 100:.1f} cm above the grasp, inside the window "
            f"{s['inside_window']}; failures {s['failures']} (inside the window "
            f"{s['failures_inside_window']}, down to the grasp {s['failures_reached_grasp_height']})"
        )
    if args.json:
        from ambigrasp.perception.atomic_write import atomic_write_bytes

        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(Path(args.json), json.dumps(doc, indent=2).encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
