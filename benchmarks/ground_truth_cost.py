"""What the per-view ambiguity ground truth costs an env reset, and that its windowed candidate
renders give the labels of full-image renders (not a test).

For an object with a view-dependent feature (the cup's handle, the marked cylinder's mark)
whose feature is hidden, :func:`~ambigrasp.envs.ground_truth.view_ground_truth` draws every
shape-symmetric candidate pose (36 about the cup's axis, 72 for the marked cylinder with its
flip) to see whether the feature stays hidden there. It draws them in scratch states, each in
the window its bounding box projects to, side by side in the offscreen buffer with one
read-back per full buffer. The reference here is the same algorithm with one full-image
segmentation render and read-back per candidate (as the ground truth was computed before).

On fresh ``Grasp-v0`` scenes of each object (``reset(seed=...)``, as the env perceives), the
two are timed in the same loop iteration, alternating which goes first, and their labels
compared: the ambiguity flag, the equivalent poses and the feature's visible pixels.

Usage::

    MUJOCO_GL=egl python benchmarks/ground_truth_cost.py --views 200 \\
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


def reference_ground_truth(env: Any, poser: Any, name: str) -> tuple[bool, np.ndarray, int]:
    """``(ambiguous, equivalent quats, feature pixels)`` from one full-image segmentation
    render per candidate pose (drawn in ``poser``'s scratch state)."""
    from ambigrasp.envs.ground_truth import (
        CANDIDATE_STEP_RAD,
        FEATURE_MIN_PIXELS,
        feature_geom_ids,
    )
    from ambigrasp.perception.rotations import matrix_to_quat, quat_to_matrix, to_upper_hemisphere

    scene, renderer = env.scene, env.renderer
    ids = feature_geom_ids(scene, name)
    visible = int(np.isin(renderer.segmentation(scene.data), ids).sum())
    pos, quat = scene.object_pose(name)
    if visible >= FEATURE_MIN_PIXELS:
        return False, to_upper_hemisphere(quat[None]), visible
    R = quat_to_matrix(quat)
    syms = scene.objects[name].symmetry_transforms(max_step_rad=CANDIDATE_STEP_RAD, shape=True)
    kept = [np.eye(3)]
    for S in syms[1:]:
        d = poser.place(name, matrix_to_quat(R @ S[:3, :3]), pos + R @ S[:3, 3])
        if int(np.isin(renderer.segmentation(d), ids).sum()) < FEATURE_MIN_PIXELS:
            kept.append(S[:3, :3])
    return len(kept) > 1, to_upper_hemisphere(matrix_to_quat(R @ np.stack(kept))), visible


def measure(name: str, views: int, seed: int) -> dict[str, Any]:
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.envs.ground_truth import FEATURE_MIN_PIXELS, view_ground_truth
    from ambigrasp.envs.scene_poser import ScenePoser
    from ambigrasp.perception.rotations import geodesic_distance

    env = GraspEnv(object=name, ground_truth=False)
    poser, ref_poser = ScenePoser(env.scene, env.renderer), ScenePoser(env.scene, env.renderer)
    hidden: dict[str, list[float]] = {"shipped": [], "reference": []}
    every: dict[str, list[float]] = {"shipped": [], "reference": []}
    differ = flag_differ = hidden_views = 0
    for i in range(views):
        env.reset(seed=seed + i)
        t = {}
        order = ("shipped", "reference") if i % 2 == 0 else ("reference", "shipped")
        for which in order:
            t0 = time.perf_counter()
            if which == "shipped":
                gt = view_ground_truth(env.scene, env.renderer, name, poser)
            else:
                ref = reference_ground_truth(env, ref_poser, name)
            t[which] = time.perf_counter() - t0
        is_hidden = ref[2] < FEATURE_MIN_PIXELS
        hidden_views += is_hidden
        for which in t:
            every[which].append(t[which])
            if is_hidden:
                hidden[which].append(t[which])
        same = (
            gt.ambiguous == ref[0]
            and gt.equivalent_quats.shape == ref[1].shape
            and float(np.max(geodesic_distance(gt.equivalent_quats, ref[1]))) < 1e-9
            and gt.feature_pixels == ref[2]
        )
        differ += not same
        flag_differ += gt.ambiguous != ref[0]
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--views", type=int, default=200, help="fresh scenes per object")
    ap.add_argument("--seed", type=int, default=20_000, help="first reset seed")
    ap.add_argument("--objects", default=",".join(OBJECTS), help=f"comma-separated, of {OBJECTS}")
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
    if args.json:
        from ambigrasp.bench import machine_description
        from ambigrasp.fileio import write_json_atomic

        write_json_atomic(
            args.json,
            {
                "command": " ".join(["python", "benchmarks/ground_truth_cost.py", *sys.argv[1:]]),
                "machine": machine_description(),
                "objects": result,
            },
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
