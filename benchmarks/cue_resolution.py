"""How much of an object's rotation the camera image carries (issue 15; not a test).

Per object, on Grasp-v0 scenes at fresh seeds (oracle perception, no network), the object is
turned by delta about its cue axis, the axis along which a look-alike pose would lie, and
the perception camera renders it again:

* ``changed_px``: pixels of the ``image_size`` RGB render whose largest channel change exceeds
  ``--threshold`` (of 255), the smaller of +delta and -delta (median and 10th/90th percentile
  over the views);
* for objects with a view-dependent feature (the cup's handle, the marked cylinder's mark),
  only the views where the feature is visible (the ground truth's unambiguous views), and
  ``feature_shift_px``: how far the feature's centroid moves in the segmentation render.

The cue axis: the shape's continuous axis where it has one (the feature is what breaks it),
else the axis of its first discrete symmetry (part_multi_sym's 60 deg turn, the cube's), else
the object's z axis (the bracket). A turn of 15 deg, the collapse measure's radius, that moves
a feature by well under a pixel is beyond what any estimator can be asked to see at that
resolution; ``--image-size 256`` tells what a finer camera would carry.

Usage::

    MUJOCO_GL=egl python benchmarks/cue_resolution.py --views 100 --image-size 128 \\
        --json benchmarks/results/cue_resolution_128.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

DELTAS_DEG = (5.0, 15.0, 30.0)


def _axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def cue_axis(obj: Any) -> tuple[np.ndarray, np.ndarray]:
    """(unit axis, point on it), object frame, along which look-alike poses lie."""
    if obj.shape_continuous_axes:
        return np.asarray(obj.shape_continuous_axes[0]), np.asarray(obj.shape_continuous_offsets[0])
    if obj.shape_symmetries_discrete:
        S = np.asarray(obj.shape_symmetries_discrete[0])
        R, t = S[:3, :3], S[:3, 3]
        w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        if np.linalg.norm(w) < 1e-9:  # a half turn: the axis is R + I's dominant column
            M = R + np.eye(3)
            w = M[:, int(np.argmax(np.linalg.norm(M, axis=0)))]
        axis = w / np.linalg.norm(w)
        # A point p on the axis satisfies R p + t = p, i.e. (I - R) p = t (least squares).
        p = np.linalg.lstsq(np.eye(3) - R, t, rcond=None)[0]
        return axis, p
    return np.array([0.0, 0.0, 1.0]), np.zeros(3)


def measure(name: str, views: int, image_size: int, threshold: float, seed: int) -> dict[str, Any]:
    import gymnasium as gym

    import ambigrasp  # noqa: F401  (registers the envs)
    from ambigrasp.envs.ground_truth import feature_geom_ids
    from ambigrasp.perception.rotations import matrix_to_quat, quat_to_matrix

    env = gym.make("ambigrasp/Grasp-v0", object=name, perception="oracle", image_size=image_size)
    u = env.unwrapped
    obj = u.scene.objects[name]
    axis, point = cue_axis(obj)
    feature = bool(obj.feature_parts)
    ids = feature_geom_ids(u.scene, name) if feature else []
    changed: dict[float, list[int]] = {d: [] for d in DELTAS_DEG}
    shift: dict[float, list[float]] = {d: [] for d in DELTAS_DEG}
    feature_px: list[int] = []
    used = 0
    for i in range(views):
        env.reset(seed=seed + i)
        if feature and u._truth.ambiguous:  # the feature is hidden: no cue to measure
            continue
        used += 1
        sc, r = u.scene, u.renderer
        pos, quat = sc.object_pose(name)
        R = np.asarray(quat_to_matrix(quat))

        def render(
            angle: float, sc: Any = sc, r: Any = r, pos: np.ndarray = pos, R: np.ndarray = R
        ) -> tuple[np.ndarray, np.ndarray]:
            Rd = _axis_angle_matrix(axis, angle)
            sc.set_object_pose(name, pos + R @ (point - Rd @ point), matrix_to_quat(R @ Rd))
            sc.forward()
            img = r.rgb(sc.data).astype(np.float32)
            if not feature:
                return img, np.full(2, np.nan)
            yx = np.argwhere(np.isin(r.segmentation(sc.data), ids))
            return img, (yx.mean(axis=0) if len(yx) else np.full(2, np.nan))

        try:
            img0, c0 = render(0.0)
            if feature:
                feature_px.append(int(u._truth.feature_pixels))
            for d in DELTAS_DEG:
                px, mv = [], []
                for sign in (-1.0, 1.0):
                    img, c = render(sign * np.deg2rad(d))
                    px.append(int((np.abs(img - img0).max(axis=-1) > threshold).sum()))
                    mv.append(float(np.linalg.norm(c - c0)))
                changed[d].append(min(px))
                if feature and not np.all(np.isnan(mv)):
                    shift[d].append(float(np.nanmin(mv)))
        finally:
            sc.set_object_pose(name, pos, quat)
            sc.forward()
    env.close()

    def pct(v: list[float]) -> dict[str, float] | None:
        if not v:
            return None
        p10, p50, p90 = np.percentile(np.asarray(v, float), [10, 50, 90])
        return {"p10": float(p10), "median": float(p50), "p90": float(p90)}

    out: dict[str, Any] = {
        "views": used,
        "cue": "feature" if feature else "shape",
        "axis_object_frame": [float(x) for x in axis],
        "changed_px": {f"{d:g}": pct(changed[d]) for d in DELTAS_DEG},
    }
    if feature:
        out["feature_px"] = pct(feature_px)
        out["feature_shift_px"] = {f"{d:g}": pct(shift[d]) for d in DELTAS_DEG}
    return out


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", default="all", help="'all' or a comma list")
    p.add_argument("--views", type=int, default=100, help="scenes per object")
    p.add_argument("--image-size", type=int, default=128, help="perception camera side, px")
    p.add_argument("--threshold", type=float, default=25.0, help="changed-pixel threshold /255")
    p.add_argument("--seed", type=int, default=50_000, help="first scene seed")
    p.add_argument("--json", default=None, help="write the figures here (atomically)")
    args = p.parse_args(argv)
    if args.views < 1:
        p.error(f"--views must be >= 1, got {args.views}")
    if not 0.0 < args.threshold < 255.0:
        p.error(f"--threshold must be in (0, 255), got {args.threshold}")

    from ambigrasp.envs.objects import OBJECT_NAMES
    from ambigrasp.perception.atomic_write import atomic_write_bytes

    names = list(OBJECT_NAMES) if args.objects == "all" else args.objects.split(",")
    unknown = sorted(set(names) - set(OBJECT_NAMES))
    if unknown:
        p.error(f"--objects names {unknown}; allowed: 'all' or names from {list(OBJECT_NAMES)}")
    t0 = time.perf_counter()
    result: dict[str, Any] = {
        "command": "python benchmarks/cue_resolution.py " + " ".join(argv),
        "image_size": args.image_size,
        "threshold": args.threshold,
        "deltas_deg": list(DELTAS_DEG),
        "objects": {},
    }
    for name in names:
        r = measure(name, args.views, args.image_size, args.threshold, args.seed)
        result["objects"][name] = r
        c15 = r["changed_px"]["15"]
        line = (
            f"{name:>16}: {r['views']:3d} views, 15 deg changes {c15['median'] if c15 else '-'} px"
        )
        if r["cue"] == "feature":
            s15 = r["feature_shift_px"]["15"]
            line += f" (median), the feature ({r['feature_px']['median']:.0f} px) moves "
            line += f"{s15['median']:.2f} px" if s15 else "-"
        print(line, flush=True)
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    if args.json:
        atomic_write_bytes(args.json, (json.dumps(result, indent=2) + "\n").encode())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
