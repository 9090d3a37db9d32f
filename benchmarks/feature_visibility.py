"""How the pose stage's accuracy on the feature-seen views depends on how much of the feature
the camera sees (issue 15; not a test).

The ground truth calls a view of the cup or the marked cylinder unambiguous as soon as its
feature part (handle, mark) covers ``FEATURE_MIN_PIXELS`` (3) pixels of the 128 px image
(:mod:`ambigrasp.envs.ground_truth`). Per such view of a validation shard this re-renders the
scene from its ``(seed, split, index)`` (:class:`~ambigrasp.envs.dataset.ReRenderedShards`),
counts the feature's visible pixels, and runs each exported pose stage on the view's crop
around its true box (``benchmarks/pose_stage_views.py``'s measure: share of hypotheses within
15 deg of the truth, median hypothesis error), binned by those pixels.

Usage::

    MUJOCO_GL=egl python benchmarks/feature_visibility.py \\
        --val ~/.cache/ambigrasp/dataset-seed0/val-roi96 \\
        --checkpoints assets/checkpoints/single,assets/checkpoints/multi \\
        --json benchmarks/results/feature_visibility.json
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pose_stage_views import TOLERANCE_DEG, view_stats

BINS = ((3, 10), (10, 20), (20, 40), (40, None))
"""Visible feature pixels (128 px image), ``[low, high)``."""
OBJECTS = ("marked_cylinder", "cup")


def feature_pixels(val: str, objects: tuple[str, ...]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per object: ``(crop indices, visible feature pixels)`` of its unambiguous views."""
    from ambigrasp.envs.dataset import ReRenderedShards
    from ambigrasp.envs.ground_truth import count_feature_pixels
    from ambigrasp.perception.data import ShardDataset
    from ambigrasp.perception.train_pose_stage import CropSet

    data = ShardDataset(val)
    crops = CropSet(val)
    if not crops.has_ground_truth:
        raise ValueError(f"{val!r} has no ambiguity ground truth; render it as val/test")
    unknown = sorted(set(objects) - set(crops.class_names))
    if unknown:
        raise ValueError(f"objects {unknown} are not in {val!r}; allowed: {crops.class_names}")
    # CropSet keeps the shard's images that hold objects, in order.
    source = [i for i in range(len(data)) if len(data[i]["classes"])]
    redraw = ReRenderedShards(data, max(crops.roi_size, 8))
    out = {}
    try:
        for name in objects:
            c = crops.class_names.index(name)
            idx = np.flatnonzero((crops.classes == c) & ~crops.ambiguous)
            px = []
            for j in idx:
                redraw[source[int(crops.image[j])]]
                s = redraw.sampler
                px.append(count_feature_pixels(s.scene, s.renderer, name))
            out[name] = (idx, np.asarray(px, dtype=np.int64))
    finally:
        redraw.close()
    return out


def binned(px: np.ndarray, valid: np.ndarray, err: np.ndarray) -> list[dict[str, Any]]:
    rows = []
    for lo, hi in BINS:
        m = (px >= lo) & (px < (hi if hi is not None else np.inf))
        rows.append(
            {
                "pixels": [lo, hi],
                "views": int(m.sum()),
                "valid_mean": float(valid[m].mean()) if m.any() else None,
                "median_hyp_deg": float(np.median(err[m])) if m.any() else None,
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--val", required=True, help="a validation shard directory (ground truth)")
    p.add_argument(
        "--checkpoints",
        default="assets/checkpoints/single,assets/checkpoints/multi",
        help="comma list of exported estimators with a crop pose stage (default: %(default)s)",
    )
    p.add_argument("--objects", default=",".join(OBJECTS), help="(default: %(default)s)")
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args(argv)
    import torch

    from ambigrasp.perception.checkpoint import load_estimator
    from ambigrasp.perception.train_pose_stage import CropSet, predict_crops

    torch.set_num_threads(1)
    objects = tuple(o for o in args.objects.split(",") if o)
    try:
        views = feature_pixels(args.val, objects)
        crops = CropSet(args.val)
        result: dict[str, Any] = {}
        for ckpt in [c for c in args.checkpoints.split(",") if c]:
            net = load_estimator(ckpt).pose_stage
            if net is None:
                raise ValueError(f"{ckpt!r} has no crop pose stage")
            for name, (idx, px) in views.items():
                q, _ = predict_crops(net, crops, idx)
                rows = np.array(
                    [view_stats(q[k], crops.equivalents(int(i))) for k, i in enumerate(idx)]
                )
                result.setdefault(name, {"pixels": px.tolist()})[ckpt] = {
                    "views": len(idx),
                    "valid_mean": float(rows[:, 2].mean()),
                    "bins": binned(px, rows[:, 2], rows[:, 1]),
                }
    except (ValueError, FileNotFoundError) as exc:
        print(f"feature_visibility: {exc}", file=sys.stderr)
        return 2
    for name, per in result.items():
        px = np.asarray(per["pixels"])
        print(f"{name}: {len(px)} feature-seen views, visible pixels median {np.median(px):.0f}")
        for ckpt, r in per.items():
            if ckpt == "pixels":
                continue
            print(
                f"  {ckpt}: {100 * r['valid_mean']:.1f}% of hypotheses within {TOLERANCE_DEG:g} deg"
            )
            for b in r["bins"]:
                if b["views"]:
                    lo, hi = b["pixels"]
                    span = f"[{lo}, {hi})" if hi is not None else f">= {lo}"
                    print(
                        f"    pixels {span:>9s}: {b['views']:3d} views  valid "
                        f"{100 * b['valid_mean']:5.1f}%  median hyp {b['median_hyp_deg']:6.1f} deg"
                    )
    if args.json:
        from ambigrasp.fileio import write_json_atomic

        cmd = "python benchmarks/feature_visibility.py " + " ".join(argv or sys.argv[1:])
        write_json_atomic(args.json, {"command": cmd, "val": args.val, "objects": result})
    return 0


if __name__ == "__main__":
    sys.exit(main())
