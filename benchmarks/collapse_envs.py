"""Issue 15's collapse figures read straight from the envs, as a policy sees them.

For each object, ``--episodes`` fresh seeds of ``gym.make("ambigrasp/Grasp-v0",
perception=...)``: the observation's ``pose_hypotheses`` and ``ambiguity`` against the
ground truth in ``info`` (``gt_equivalent_quats`` with ``gt_equivalent_mask``,
``gt_ambiguous``). The quaternion arithmetic here is written independently of
``ambigrasp.perception`` (plain numpy), so the figures check the library rather than repeat it.

Per view: the share of the hypotheses within 15 deg of an equivalent true pose, their RMS angle
to the chordal mean, sigma_2 of the scatter ``(1/M) sum q q^T``; per object and ground-truth
class: medians, the flag's accuracy, and the ROC AUC of sigma_2.

Usage::

    MUJOCO_GL=egl python benchmarks/collapse_envs.py --episodes 40 --seed 1000 \\
        --json benchmarks/results/collapse_envs.json
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

TOLERANCE_DEG = 15.0


def angles_deg(q: np.ndarray, refs: np.ndarray) -> np.ndarray:
    """``(M, 4)`` x ``(E, 4)`` unit quaternions -> ``(M, E)`` rotation angles, degrees."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    refs = refs / np.linalg.norm(refs, axis=1, keepdims=True)
    return np.degrees(2.0 * np.arccos(np.clip(np.abs(q @ refs.T), 0.0, 1.0)))


def view_stats(q: np.ndarray, eq: np.ndarray) -> dict[str, float]:
    """Collapse measures of one view from the observation's hypotheses ``q`` (M, 4)."""
    valid = float((angles_deg(q, eq).min(axis=1) <= TOLERANCE_DEG).mean())
    scatter = (q.T @ q) / len(q)  # sign-invariant
    eigvals, eigvecs = np.linalg.eigh(scatter)
    sigma2 = float(np.sqrt(max(eigvals[-2], 0.0)))
    mean = eigvecs[:, -1]  # chordal mean
    spread = float(np.sqrt(np.mean(angles_deg(q, mean[None])[:, 0] ** 2)))
    return {"valid_fraction": valid, "sigma2": sigma2, "rms_deg": spread}


def roc_auc(scores: Sequence[float], labels: Sequence[bool]) -> float | None:
    """Mann-Whitney ROC AUC of ``scores`` for positive ``labels`` (ties count half)."""
    s, y = np.asarray(scores, float), np.asarray(labels, bool)
    if y.all() or not y.any():
        return None
    pos, neg = s[y], s[~y]
    greater = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return float(greater / (len(pos) * len(neg)))


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"views": len(rows)}
    for cls, keep in (("unambiguous", False), ("ambiguous", True)):
        sel = [r for r in rows if r["gt_ambiguous"] == keep]
        if not sel:
            continue
        out[cls] = {
            "views": len(sel),
            "valid_fraction": float(np.median([r["valid_fraction"] for r in sel])),
            "rms_deg": float(np.median([r["rms_deg"] for r in sel])),
            "sigma2_median": float(np.median([r["sigma2"] for r in sel])),
            "flag_accuracy": float(np.mean([r["flag"] == keep for r in sel])),
        }
    seen = [r for r in rows if not r["gt_ambiguous"] and r.get("feature_pixels", -1) >= 0]
    if seen:  # the feature-seen views of the cup / marked cylinder, by the feature's pixels
        out["feature_seen"] = {
            name: {
                "views": len(sel),
                "valid_fraction": float(np.median([r["valid_fraction"] for r in sel])),
                "flag_accuracy": float(np.mean([not r["flag"] for r in sel])),
            }
            for name, sel in (
                ("3-9 px", [r for r in seen if r["feature_pixels"] < 10]),
                (">= 10 px", [r for r in seen if r["feature_pixels"] >= 10]),
            )
            if sel
        }
    out["sigma2_roc_auc"] = roc_auc([r["sigma2"] for r in rows], [r["gt_ambiguous"] for r in rows])
    return out


def main(argv: Sequence[str] | None = None) -> int:
    import gymnasium as gym

    import ambigrasp
    from ambigrasp.envs.ground_truth import count_feature_pixels
    from ambigrasp.envs.objects import OBJECT_NAMES
    from ambigrasp.fileio import write_json_atomic

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--perception", default="multi", choices=["single", "multi"])
    p.add_argument("--checkpoint", default=None, help="estimator stem (default: the shipped)")
    p.add_argument("--episodes", type=int, default=40, help="fresh seeds per object")
    p.add_argument("--seed", type=int, default=1000, help="first seed (tests use 0..)")
    p.add_argument("--objects", default=",".join(OBJECT_NAMES))
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    del ambigrasp
    objects = [o for o in args.objects.split(",") if o]
    result: dict[str, Any] = {
        "command": "python benchmarks/collapse_envs.py "
        + shlex.join(sys.argv[1:] if argv is None else list(argv)),
        "perception": args.perception,
        "objects": {},
    }
    start = time.perf_counter()
    every: list[dict[str, Any]] = []
    for name in objects:
        kwargs: dict[str, Any] = {"object": name, "perception": args.perception}
        if args.checkpoint:
            kwargs["checkpoint"] = args.checkpoint
        env = gym.make("ambigrasp/Grasp-v0", **kwargs)
        rows = []
        for k in range(args.episodes):
            obs, info = env.reset(seed=args.seed + k)
            mask = obs["hypothesis_mask"] > 0.5
            if not mask.any():
                continue
            q = obs["pose_hypotheses"][mask, 3:].astype(np.float64)
            eq = info["gt_equivalent_quats"][info["gt_equivalent_mask"]]
            row = view_stats(q, eq)
            row.update(
                gt_ambiguous=bool(info["gt_ambiguous"]),
                flag=bool(obs["ambiguity"][0] > 0.5),
                # visible pixels of the handle / mark in the 128 px image (-1 without one)
                feature_pixels=count_feature_pixels(
                    env.unwrapped.scene, env.unwrapped.renderer, name
                ),
            )
            rows.append(row)
        env.close()
        every += rows
        result["objects"][name] = summarize(rows)
        print(name, json.dumps(result["objects"][name]))
    result["all"] = summarize(every)
    result["elapsed_s"] = time.perf_counter() - start
    print("all", json.dumps(result["all"]))
    if args.json:
        write_json_atomic(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
