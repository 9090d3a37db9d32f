"""The ActiveGrasp-v0 demo picture: first view, its hypotheses, the next best view, the fused
set, the outcome.

    MUJOCO_GL=egl python benchmarks/active_demo.py --out docs/active/active_demo.png

Runs ``multi`` perception with the ``nbv`` policy on the ``handle`` task and picks the first
episode (from ``--seed`` on) whose first view hides the handle and in which nbv looks. Panels:
(1) the first view with its 30 hypotheses drawn as axes (thin; robust pose thick; truth white),
(2) the viewpoint nbv chose, with the set fused from both views, (3) the overview camera after
the act, titled with the outcome.
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/active/active_demo.png")
    ap.add_argument("--seed", type=int, default=2_000_000)
    ap.add_argument("--tries", type=int, default=60, help="episodes searched for a hidden handle")
    args = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ambigrasp.envs.active import ActiveGraspEnv
    from ambigrasp.envs.overlay import draw_pose_set
    from ambigrasp.fileio import write_bytes_atomic
    from ambigrasp.policies.active import ActivePolicy

    env = ActiveGraspEnv(task="handle", perception="multi", render_mode="rgb_array")
    pol = ActivePolicy("nbv")
    for seed in range(args.seed, args.seed + args.tries):
        obs, info = env.reset(seed=seed)
        pol.reset(seed)
        if not info["first_view_hides_task"] or env.pose_set is None:
            continue
        view = pol.next_view(obs, env)
        if view is None:
            continue
        truth = env.scene.object_pose(env.object_name)
        cam = env.renderer.camera_pose(env.scene.data)
        first = draw_pose_set(env.last_image, env.pose_set, env.renderer.K, cam, truth=truth)
        first_modes = env.pose_set.num_modes
        obs, *_ = env.step(pol.look_action(env, view))
        cam = env.renderer.camera_pose(env.scene.data)
        second = draw_pose_set(env.last_image, env.pose_set, env.renderer.K, cam, truth=truth)
        fused = env.pose_set
        while True:
            obs, _, term, trunc, info = env.step(pol.predict(obs, env))
            if term or trunc:
                break
        outcome = env.render()
        break
    else:
        raise SystemExit(f"no hidden-handle episode with a look in {args.tries} seeds")

    fig, axes = plt.subplots(1, 3, figsize=(12, 4.6))
    axes[0].imshow(first)
    axes[0].set_title(
        f"first view (seed {seed}): handle hidden\n30 hypotheses, {first_modes} mode(s)"
    )
    axes[1].imshow(second)
    assert fused is not None
    axes[1].set_title(
        f"next best view {view} of 8, fused set\nambiguous={fused.ambiguous}, "
        f"spread {np.degrees(fused.rotation_std_rad):.1f} deg"
    )
    axes[2].imshow(outcome)
    axes[2].set_title(
        f"outcome: {'held by the handle' if info['is_success'] else 'missed'}"
        f"\n{info['looks']} look(s)"
    )
    for ax in axes:
        ax.axis("off")
        ax.title.set_fontsize(10)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.02, top=0.86, wspace=0.04)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(out, buf.getvalue())
    print(f"wrote {out} (seed {seed}, view {view}, success {info['is_success']})")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
