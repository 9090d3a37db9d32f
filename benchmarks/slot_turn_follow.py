"""Do a pose stage's slots follow an object's turn about its symmetry axis? (issue 15)

On a class whose equivalent poses are n turns about one axis (part_multi_sym: 6, 60 deg
apart), a slot that follows the object's turn keeps the same offset from the truth, modulo
360/n deg, on every view; a slot that stands at a fixed place about the axis whatever the view
has an offset spread evenly. Per slot this prints the resultant length of its offsets over the
views (as angles on the 360/n circle): 1 = follows the turn, 0 = does not; and per view the
resultant over its slots (1 = all slots at one offset, gathered on the poses or between them).
Raw slots (before the slot scores' draw), crops around the ground-truth boxes of ``--val``.

    python benchmarks/slot_turn_follow.py --run runs/pms_cw20.0 --val ~/.cache/ambigrasp/pms/val
    python benchmarks/slot_turn_follow.py --checkpoint assets/checkpoints/multi --val DIR
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np


def turn_offsets(q: np.ndarray, equivalents: np.ndarray) -> np.ndarray:
    """``(M,)`` offsets in [0, 1) of hypotheses ``q`` ``(M, 4)`` from the truth
    ``equivalents[0]`` about the axis of its equivalent poses (the smallest turn among
    ``equivalents``), as fractions of that turn. ValueError when the view has no equivalent
    pose other than the truth."""
    from ambigrasp.perception.rotations import quat_conjugate, quat_multiply

    truth = equivalents[0]
    rel = quat_multiply(quat_conjugate(truth)[None], equivalents)
    angle = 2.0 * np.arccos(np.clip(np.abs(rel[:, 0]), 0.0, 1.0))
    others = angle > np.radians(1.0)
    if not others.any():
        raise ValueError("the view has no equivalent pose but the truth; allowed: ambiguous views")
    k = int(np.argmin(np.where(others, angle, np.inf)))
    step = float(angle[k])
    axis = rel[k, 1:] / np.linalg.norm(rel[k, 1:])
    # The object-frame axis is the same on every view; fix its sign (a turn of -60 deg is one
    # of +60 about the opposite axis) so that offsets of different views compare.
    axis = axis * np.sign(axis[np.argmax(np.abs(axis))])
    r = quat_multiply(quat_conjugate(truth)[None], q)
    twist = 2.0 * np.arctan2(r[:, 1:] @ axis, r[:, 0])
    return np.mod(twist, step) / step


def follow_stats(offsets: np.ndarray) -> dict[str, float]:
    """Resultant lengths of ``(V, M)`` offsets (fractions of the turn): per slot across views
    (median, min, max) and per view across slots (median)."""
    z = np.exp(2j * np.pi * offsets)
    per_slot = np.abs(z.mean(axis=0))
    return {
        "views": int(offsets.shape[0]),
        "slots": int(offsets.shape[1]),
        "slot_follow_median": float(np.median(per_slot)),
        "slot_follow_min": float(per_slot.min()),
        "slot_follow_max": float(per_slot.max()),
        "view_gather_median": float(np.median(np.abs(z.mean(axis=1)))),
    }


def _load(args: argparse.Namespace) -> Any:
    import torch

    from ambigrasp.perception.checkpoint import latest_training_state, load_estimator
    from ambigrasp.perception.pose_stage import CropPoseNet, PoseStageConfig

    if args.checkpoint:
        stage = load_estimator(args.checkpoint).pose_stage
        if stage is None:
            raise ValueError(f"{args.checkpoint} has no pose stage")
        return stage
    from ambigrasp.perception.checkpoint import read_safetensors

    state_dir = latest_training_state(args.run)
    if state_dir is None:
        raise ValueError(f"{args.run} holds no training checkpoint")
    doc = json.loads((state_dir / "state.json").read_text())
    net = CropPoseNet(PoseStageConfig.from_dict(doc["pose_stage"]))
    tensors = read_safetensors(state_dir / "state.safetensors")
    net.load_state_dict(
        {k[len("model/") :]: v for k, v in tensors.items() if k.startswith("model/")}
    )
    torch.set_num_threads(1)
    return net


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="an exported estimator with a pose stage")
    src.add_argument("--run", help="a train-pose-stage --out folder (its latest checkpoint)")
    ap.add_argument("--val", required=True, help="validation shards (with ground truth)")
    ap.add_argument("--object", default="part_multi_sym", help="class (default: %(default)s)")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args(argv)

    from ambigrasp.fileio import write_json_atomic
    from ambigrasp.perception.train_pose_stage import CropSet, predict_crops

    val = CropSet(args.val)
    if not val.has_ground_truth:
        ap.error(f"{args.val} has no ground truth; render it as val/test")
    if args.object not in val.class_names:
        ap.error(f"--object {args.object!r}; allowed: {val.class_names}")
    try:
        net = _load(args)
    except (ValueError, OSError) as exc:
        ap.error(str(exc))
    cls = val.class_names.index(args.object)
    index = np.flatnonzero((val.classes == cls) & val.ambiguous)
    if not len(index):
        ap.error(f"{args.val} has no ambiguous view of {args.object}")
    q, _ = predict_crops(net, val, index, resample=False)
    offsets = np.stack([turn_offsets(q[j], val.equivalents(int(i))) for j, i in enumerate(index)])
    result = {"object": args.object, "source": args.checkpoint or args.run, **follow_stats(offsets)}
    print(json.dumps(result, indent=2))
    if args.json:
        write_json_atomic(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
