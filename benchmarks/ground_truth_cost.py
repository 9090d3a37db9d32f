"""What the per-view ambiguity ground truth costs an env reset, and that its windowed candidate
renders give the labels of full-image renders (not a test).

For an object with a view-dependent feature (the cup's handle, the marked cylinder's mark)
whose feature is hidden, :func:`~ambigrasp.envs.ground_truth.view_ground_truth` draws every
shape-symmetric candidate pose (36 about the cup's axis, 72 for the marked cylinder with its
flip) to see whether the feature stays hidden there. It draws them in scratch states, each in
the window its bounding box projects to, side by side in the offscreen buffer with one
read-back per full buffer. The reference here is the same function with one full-image
segmentation render and read-back per candidate (:func:`full_render_poser`), as the ground
truth was computed before (which also moved the object in ``scene.data`` and ran a full
``mj_forward`` per candidate, so it cost more than this reference).

On fresh ``Grasp-v0`` scenes of each object (``reset(seed=...)``, as the env perceives), the
two are timed in the same loop iteration, alternating which goes first, and their labels
compared: the ambiguity flag, the equivalent poses and the feature's visible pixels. With
``--env-episodes`` the default ``Grasp-v0`` (8 objects) is also timed, reset + one step of a
random action, under ``oracle`` and ``multi`` with either ground truth, interleaved.

Usage::

    MUJOCO_GL=egl python benchmarks/ground_truth_cost.py --views 200 --env-episodes 40 \\
        --json benchmarks/results/ground_truth_cost.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

OBJECTS = ("cup", "marked_cylinder")
"""The library's objects with a view-dependent feature: the ones whose ground truth renders."""


def full_render_poser(scene: Any, renderer: Any) -> Any:
    """A :class:`~ambigrasp.envs.scene_poser.ScenePoser` whose windowed silhouettes are one
    full-image segmentation render and read-back per pose: given to ``view_ground_truth`` it is
    the reference (the same algorithm, the candidates drawn one by one, as before)."""
    from ambigrasp.envs.scene_poser import ModeSilhouette, ScenePoser

    class FullRenderPoser(ScenePoser):
        def windowed_silhouettes(  # type: ignore[override]
            self, name, q_world, t_world, margin_px, wanted=None, movable_only=True
        ):
            ids = self.geom_ids(name) if wanted is None else list(wanted)
            h, w = self.renderer.height, self.renderer.width
            out = []
            for q, t in zip(q_world, t_world, strict=True):
                seg = self.renderer.segmentation(self.place(name, q, t))
                out.append(ModeSilhouette((0, 0, h, w), np.isin(seg, ids)))
            return out

    return FullRenderPoser(scene, renderer)


def measure(name: str, views: int, seed: int) -> dict[str, Any]:
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.envs.ground_truth import FEATURE_MIN_PIXELS, view_ground_truth
    from ambigrasp.envs.scene_poser import ScenePoser
    from ambigrasp.perception.rotations import geodesic_distance

    env = GraspEnv(object=name, ground_truth=False)
    poser = ScenePoser(env.scene, env.renderer)
    ref_poser = full_render_poser(env.scene, env.renderer)
    hidden: dict[str, list[float]] = {"shipped": [], "reference": []}
    every: dict[str, list[float]] = {"shipped": [], "reference": []}
    differ = flag_differ = hidden_views = 0
    for i in range(views):
        env.reset(seed=seed + i)
        t, gt = {}, {}
        order = ("shipped", "reference") if i % 2 == 0 else ("reference", "shipped")
        for which in order:
            t0 = time.perf_counter()
            gt[which] = view_ground_truth(
                env.scene, env.renderer, name, poser if which == "shipped" else ref_poser
            )
            t[which] = time.perf_counter() - t0
        a, b = gt["shipped"], gt["reference"]
        is_hidden = b.feature_pixels < FEATURE_MIN_PIXELS
        hidden_views += is_hidden
        for which in t:
            every[which].append(t[which])
            if is_hidden:
                hidden[which].append(t[which])
        same = (
            a.ambiguous == b.ambiguous
            and a.equivalent_quats.shape == b.equivalent_quats.shape
            and float(np.max(geodesic_distance(a.equivalent_quats, b.equivalent_quats))) < 1e-9
            and a.feature_pixels == b.feature_pixels
        )
        differ += not same
        flag_differ += a.ambiguous != b.ambiguous
    env.close()

    def ms(v: list[float]) -> float | None:
        return round(1e3 * float(np.median(v)), 2) if v else None

    out: dict[str, Any] = {
        "views": views,
        "hidden_feature_views": hidden_views,
        "labels_differ": differ,
        "ambiguity_flag_differs": flag_differ,
        "median_ms_all_views": {k: ms(v) for k, v in every.items()},
        "median_ms_hidden_feature_views": {k: ms(v) for k, v in hidden.items()},
    }
    if hidden["shipped"]:
        ratio = np.asarray(hidden["reference"]) / np.asarray(hidden["shipped"])
        out["speedup_hidden_feature_views"] = round(float(np.median(ratio)), 2)
    return out


def env_rates(episodes: int, repeats: int, seed: int) -> dict[str, Any]:
    """Median reset + step rates of the default ``Grasp-v0`` (its 8 objects, random actions)
    under ``oracle`` and ``multi``, with the shipped ground truth and the reference; the four
    arms interleaved, each repeat on the same scenes with the same actions."""
    import gymnasium as gym

    import ambigrasp  # noqa: F401  (registers the envs)
    from ambigrasp.envs.scene_poser import ScenePoser

    rates: dict[str, list[float]] = {}
    for mode in ("oracle", "multi"):
        env = gym.make("ambigrasp/Grasp-v0", perception=mode)
        base = env.unwrapped
        posers = {
            "shipped": ScenePoser(base.scene, base.renderer),
            "reference": full_render_poser(base.scene, base.renderer),
        }
        for r in range(repeats + 1):  # the first repeat warms up
            for which, poser in posers.items():
                base._gt_poser = poser
                t0 = time.perf_counter()
                for e in range(episodes):
                    k = seed + r * episodes + e
                    env.reset(seed=k)
                    # The same action for the same scene in every arm: the grasp's length
                    # (physics steps) depends on it.
                    action = np.random.default_rng(k).uniform(-1, 1, 4).astype(np.float32)
                    env.step(action)
                if r:
                    rate = episodes / (time.perf_counter() - t0)
                    rates.setdefault(f"{mode}_{which}", []).append(rate)
        env.close()
    med = {k: round(float(np.median(v)), 3) for k, v in rates.items()}
    return {
        "episodes": episodes,
        "repeats": repeats,
        "steps_per_s": med,
        "speedup": {
            m: round(med[f"{m}_shipped"] / med[f"{m}_reference"], 3) for m in ("oracle", "multi")
        },
        "multi_over_oracle": {
            w: round(med[f"multi_{w}"] / med[f"oracle_{w}"], 3) for w in ("shipped", "reference")
        },
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--views", type=int, default=200, help="fresh scenes per object")
    ap.add_argument("--seed", type=int, default=20_000, help="first reset seed")
    ap.add_argument("--objects", default=",".join(OBJECTS), help=f"comma-separated, of {OBJECTS}")
    ap.add_argument(
        "--env-episodes",
        type=int,
        default=0,
        help="also time Grasp-v0 (8 objects) reset + step, this many episodes per repeat",
    )
    ap.add_argument("--env-repeats", type=int, default=5, help="timed repeats of --env-episodes")
    ap.add_argument("--json", help="write the figures here (atomically)")
    args = ap.parse_args(argv)
    if args.views < 1:
        ap.error(f"--views must be >= 1, got {args.views}")
    objects = [o for o in args.objects.split(",") if o]
    bad = [o for o in objects if o not in OBJECTS]
    if bad or not objects:
        ap.error(
            f"--objects {bad or args.objects!r}; allowed: a comma-separated subset of {OBJECTS}"
        )
    import torch

    torch.set_num_threads(1)
    result = {}
    for name in objects:
        result[name] = measure(name, args.views, args.seed)
        print(name, result[name], flush=True)
    envs = None
    if args.env_episodes > 0:
        envs = env_rates(args.env_episodes, args.env_repeats, args.seed)
        print("Grasp-v0", envs, flush=True)
    if args.json:
        from ambigrasp.bench import machine_description
        from ambigrasp.fileio import write_json_atomic

        write_json_atomic(
            args.json,
            {
                "command": " ".join(["python", "benchmarks/ground_truth_cost.py", *sys.argv[1:]]),
                "machine": machine_description(),
                "objects": result,
                "grasp_env": envs,
            },
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
