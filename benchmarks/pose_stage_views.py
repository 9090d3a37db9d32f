"""Per-view accuracy of an exported pose stage on a validation shard (issue 15): for each
object and ground-truth ambiguity class, over the objects' crops around their true boxes (no
jitter; the crops the checkpoint's training validates on, window renders for a
``roi_size`` checkpoint):

* ``best_deg`` / ``median_hyp_deg``: medians over the views of the best hypothesis's and the
  median hypothesis's angle to the nearest pose equivalent to the truth;
* ``valid_mean`` / ``valid_median``: the share of hypotheses within 15 deg of such a pose, mean
  and median over the views (M = 1: the share of views right);
* ``axis_side_right``: the share of hypotheses whose object z axis points to the true one's
  side (for the marked cylinder with its mark in view: the marked cap identified).

Usage::

    python benchmarks/pose_stage_views.py --checkpoint runs/pose_m1_roi96_cw3/export \\
        --val ~/.cache/ambigrasp/dataset-seed0/val-roi96 --objects marked_cylinder,cup \\
        --json benchmarks/results/pose_stage_views_single_roi96.json
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

TOLERANCE_DEG = 15.0


def view_stats(hyps: np.ndarray, equivalent: np.ndarray) -> tuple[float, float, float, float]:
    """(best angle, median angle, share within tolerance, share on the true z side) of one
    view's ``(M, 4)`` hypotheses against its ``(E, 4)`` equivalent poses (first = truth)."""
    from ambigrasp.perception.rotations import quat_to_matrix

    dots = np.abs(hyps @ equivalent.T).clip(0.0, 1.0)
    angles = np.degrees(2.0 * np.arccos(dots)).min(axis=1)
    z_true = quat_to_matrix(equivalent[0])[:, 2]
    z_hyp = np.stack([quat_to_matrix(h)[:, 2] for h in hyps])
    side = float(((z_hyp @ z_true) > 0).mean())
    return (
        float(angles.min()),
        float(np.median(angles)),
        float((angles <= TOLERANCE_DEG).mean()),
        side,
    )


def evaluate(checkpoint: str, val: str, objects: list[str] | None) -> dict[str, Any]:
    from ambigrasp.perception.checkpoint import load_estimator
    from ambigrasp.perception.train_pose_stage import CropSet, check_roi_data, predict_crops

    net = load_estimator(checkpoint).pose_stage
    if net is None:
        raise ValueError(f"{checkpoint!r} has no crop pose stage")
    crops = CropSet(val)
    if not crops.has_ground_truth:
        raise ValueError(f"{val!r} has no ambiguity ground truth; render it as val/test")
    if net.config.roi_size:
        check_roi_data(crops, net.config, 0.0, val)
    names = objects or list(crops.class_names)
    unknown = sorted(set(names) - set(crops.class_names))
    if unknown:
        raise ValueError(f"objects {unknown} are not in {val!r}; allowed: {crops.class_names}")
    out: dict[str, Any] = {}
    for name in names:
        c = crops.class_names.index(name)
        for label, amb in (("unambiguous", False), ("ambiguous", True)):
            idx = np.where((crops.classes == c) & (crops.ambiguous == amb))[0]
            if len(idx) == 0:
                continue
            q, _ = predict_crops(net, crops, idx)
            rows = np.array(
                [view_stats(q[k], crops.equivalents(int(i))) for k, i in enumerate(idx)]
            )
            out.setdefault(name, {})[label] = {
                "views": len(idx),
                "best_deg": float(np.median(rows[:, 0])),
                "median_hyp_deg": float(np.median(rows[:, 1])),
                "valid_mean": float(rows[:, 2].mean()),
                "valid_median": float(np.median(rows[:, 2])),
                "axis_side_right": float(rows[:, 3].mean()),
            }
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="an exported estimator stem")
    p.add_argument("--val", required=True, help="a validation shard directory (ground truth)")
    p.add_argument("--objects", default="", help="comma list (default: every class)")
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args(argv)
    objects = [o for o in args.objects.split(",") if o] or None
    try:
        result = evaluate(args.checkpoint, args.val, objects)
    except (ValueError, FileNotFoundError) as exc:
        print(f"pose_stage_views: {exc}", file=sys.stderr)
        return 2
    for name, per in result.items():
        for label, r in per.items():
            print(
                f"{name:16s} {label:11s} views {r['views']:3d}  best {r['best_deg']:5.1f} deg  "
                f"median hyp {r['median_hyp_deg']:5.1f} deg  valid mean {100 * r['valid_mean']:3.0f}%"
                f"  median {100 * r['valid_median']:3.0f}%  z side right {100 * r['axis_side_right']:3.0f}%"
            )
    if args.json:
        from ambigrasp.fileio import write_json_atomic

        doc = {"command": "python benchmarks/pose_stage_views.py " + " ".join(argv or sys.argv[1:])}
        write_json_atomic(
            args.json, {**doc, "checkpoint": args.checkpoint, "val": args.val, "objects": result}
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
