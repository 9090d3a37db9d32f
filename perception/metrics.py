"""6D pose and detection metrics with the BOP toolkit's signatures and meaning.

Follows ``bop_toolkit_lib/pose_error.py`` and ``misc.get_symmetry_transformations`` (Hodan et
al., *BOP: Benchmark for 6D Object Pose Estimation*, ECCV 2018 / 2020). Rotations are ``(3, 3)``
matrices mapping model coordinates to camera coordinates, translations ``(3,)`` or ``(3, 1)``,
model points ``(N, 3)``, intrinsics ``K (3, 3)``. Units in = units out (this project uses
metres); ``re`` returns degrees. ADD/ADI follow Hinterstoisser et al. (ACCV 2012), MSSD/MSPD
Hodan et al. (2020), VSS is the seed paper's VSD with ``tau = inf`` (Sec. 4.1, after Kehl et
al. 2017): the IoU of the two rendered masks.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import spatial

FloatArray = NDArray[np.float64]


def _rt(r: ArrayLike, t: ArrayLike, name: str) -> tuple[FloatArray, FloatArray]:
    rr = np.asarray(r, dtype=np.float64)
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    if rr.shape != (3, 3) or tt.shape != (3,):
        raise ValueError(
            f"{name}: R must be (3, 3) and t must have 3 entries, got {rr.shape} and {tt.shape}"
        )
    if not (np.all(np.isfinite(rr)) and np.all(np.isfinite(tt))):
        raise ValueError(f"{name}: R and t must be finite")
    return rr, tt


def _points(pts: ArrayLike) -> FloatArray:
    p = np.asarray(pts, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
        raise ValueError(f"pts must be (N, 3) model points with N >= 1, got {p.shape}")
    return p


def _intrinsics(k: ArrayLike) -> FloatArray:
    kk = np.asarray(k, dtype=np.float64)
    if kk.shape != (3, 3) or not np.all(np.isfinite(kk)):
        raise ValueError(f"K must be a finite (3, 3) intrinsic matrix, got {kk.shape}")
    return kk


def transform_pts_Rt(pts: ArrayLike, R: ArrayLike, t: ArrayLike) -> FloatArray:
    """``R x + t`` for model points ``(N, 3)`` (as ``misc.transform_pts_Rt``)."""
    rr, tt = _rt(R, t, "transform")
    return _points(pts) @ rr.T + tt


def project_pts(pts: ArrayLike, K: ArrayLike, R: ArrayLike, t: ArrayLike) -> FloatArray:
    """Pixel coordinates ``(N, 2)`` of model points under pose (R, t) (as ``misc.project_pts``)."""
    cam = transform_pts_Rt(pts, R, t) @ _intrinsics(K).T
    return cam[:, :2] / cam[:, 2:3]


def add(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike
) -> float:
    """Average Distance of model points (ADD): mean ``|| (R_e x + t_e) - (R_g x + t_g) ||``."""
    pe = transform_pts_Rt(pts, R_est, t_est)
    pg = transform_pts_Rt(pts, R_gt, t_gt)
    return float(np.linalg.norm(pe - pg, axis=1).mean())


def adi(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike
) -> float:
    """ADD for indistinguishable views (ADI / ADD-S): mean distance from each ground-truth
    point to its nearest estimated point (KD-tree, as the BOP toolkit)."""
    pe = transform_pts_Rt(pts, R_est, t_est)
    pg = transform_pts_Rt(pts, R_gt, t_gt)
    dist, _ = spatial.cKDTree(pe).query(pg, k=1)
    return float(dist.mean())


def re(R_est: ArrayLike, R_gt: ArrayLike) -> float:
    """Rotation error in degrees: ``arccos((tr(R_e R_g^T) - 1) / 2)``."""
    re_, _ = _rt(R_est, np.zeros(3), "R_est")
    rg, _ = _rt(R_gt, np.zeros(3), "R_gt")
    cos = np.clip((np.trace(re_ @ rg.T) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos)))


def te(t_est: ArrayLike, t_gt: ArrayLike) -> float:
    """Translation error ``|| t_e - t_g ||`` in the units of the inputs."""
    _, a = _rt(np.eye(3), t_est, "t_est")
    _, b = _rt(np.eye(3), t_gt, "t_gt")
    return float(np.linalg.norm(a - b))


def _sym_stack(syms: Sequence[Mapping[str, Any]]) -> tuple[FloatArray, FloatArray]:
    if len(syms) == 0:
        raise ValueError("syms must contain at least the identity (see symmetry_transformations)")
    rs = np.stack([np.asarray(s["R"], dtype=np.float64).reshape(3, 3) for s in syms])
    ts = np.stack([np.asarray(s["t"], dtype=np.float64).reshape(3) for s in syms])
    return rs, ts


def _sym_gt_points(
    R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike, syms: Sequence[Mapping[str, Any]]
) -> FloatArray:
    """Ground-truth points under every symmetry: ``(S, N, 3)``."""
    rg, tg = _rt(R_gt, t_gt, "gt")
    p = _points(pts)
    rs, ts = _sym_stack(syms)
    r_sym = rg @ rs  # R_gt S_R
    t_sym = ts @ rg.T + tg  # R_gt S_t + t_gt
    return np.einsum("sij,nj->sni", r_sym, p) + t_sym[:, None, :]


def mssd(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts: ArrayLike,
    syms: Sequence[Mapping[str, Any]],
) -> float:
    """Maximum Symmetry-aware Surface Distance: ``min_S max_x || e(x) - g(S x) ||``."""
    pe = transform_pts_Rt(pts, R_est, t_est)
    pg = _sym_gt_points(R_gt, t_gt, pts, syms)
    return float(np.linalg.norm(pg - pe[None], axis=2).max(axis=1).min())


def mspd(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    K: ArrayLike,
    pts: ArrayLike,
    syms: Sequence[Mapping[str, Any]],
) -> float:
    """Maximum Symmetry-aware Projection Distance (pixels), as MSSD on projected points."""
    kk = _intrinsics(K)
    pe = project_pts(pts, kk, R_est, t_est)
    cam = _sym_gt_points(R_gt, t_gt, pts, syms) @ kk.T
    pg = cam[..., :2] / cam[..., 2:3]
    return float(np.linalg.norm(pg - pe[None], axis=2).max(axis=1).min())


def proj(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    K: ArrayLike,
    pts: ArrayLike,
) -> float:
    """Average 2D projection distance (pixels) of the model points (Brachmann et al. 2016)."""
    pe = project_pts(pts, K, R_est, t_est)
    pg = project_pts(pts, K, R_gt, t_gt)
    return float(np.linalg.norm(pe - pg, axis=1).mean())


def _rodrigues(angle: float, axis: FloatArray) -> FloatArray:
    a = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def symmetry_transformations(
    model_info: Mapping[str, Any], max_sym_disc_step: float = 0.01
) -> list[dict[str, FloatArray]]:
    """Symmetry transformations of an object, as BOP's ``misc.get_symmetry_transformations``.

    Args:
        model_info: BOP ``models_info.json`` fields, lengths in metres: optional
            ``"symmetries_discrete"`` (list of flattened row-major 4x4 transforms) and
            ``"symmetries_continuous"`` (list of ``{"axis": [3], "offset": [3]}``).
        max_sym_disc_step: largest angular step, in radians, used to discretise a continuous
            symmetry. Steps are ``2 pi / ceil(2 pi / max_sym_disc_step)`` (<= 0.01 rad at the
            default). BOP reads this parameter as a fraction of the diameter and takes
            ``ceil(pi / step)`` steps over the full turn (~0.02 rad); ours is twice as fine.

    Returns:
        A list of ``{"R": (3, 3), "t": (3, 1)}``; the first entry is the identity. Every
        discrete symmetry (plus the identity) is combined with every continuous step.
    """
    if not (np.isfinite(max_sym_disc_step) and 0.0 < max_sym_disc_step <= np.pi):
        raise ValueError(f"max_sym_disc_step must be in (0, pi] radians, got {max_sym_disc_step!r}")
    disc = [{"R": np.eye(3), "t": np.zeros((3, 1))}]
    for i, sym in enumerate(model_info.get("symmetries_discrete", [])):
        m = np.asarray(sym, dtype=np.float64)
        if m.size != 16 or not np.all(np.isfinite(m)):
            raise ValueError(f"symmetries_discrete[{i}] must be 16 finite numbers, got {m.size}")
        m = m.reshape(4, 4)
        disc.append({"R": m[:3, :3].copy(), "t": m[:3, 3].reshape(3, 1).copy()})
    cont = []
    for i, sym in enumerate(model_info.get("symmetries_continuous", [])):
        axis = np.asarray(sym["axis"], dtype=np.float64).reshape(-1)
        offset = np.asarray(sym.get("offset", [0.0, 0.0, 0.0]), dtype=np.float64).reshape(3, 1)
        if axis.shape != (3,) or np.linalg.norm(axis) < 1e-12:
            raise ValueError(f"symmetries_continuous[{i}].axis must be a non-zero 3-vector")
        steps = int(np.ceil(2.0 * np.pi / max_sym_disc_step))
        for j in range(steps):
            r = _rodrigues(2.0 * np.pi * j / steps, axis)
            cont.append({"R": r, "t": -r @ offset + offset})
    if not cont:
        return disc
    return [{"R": c["R"] @ d["R"], "t": c["R"] @ d["t"] + c["t"]} for d in disc for c in cont]


def vss(mask_est: ArrayLike, mask_gt: ArrayLike) -> float:
    """Visual Surface Similarity: IoU of two boolean masks ``(H, W)`` (seed paper Sec. 4.1).

    VSD with ``tau = inf`` reduces to mask overlap. Two empty masks agree perfectly: 1.0.
    """
    a = np.asarray(mask_est).astype(bool)
    b = np.asarray(mask_gt).astype(bool)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"masks must be 2-D and the same shape, got {a.shape} and {b.shape}")
    union = np.count_nonzero(a | b)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(a & b) / union)


def iou(box_a: ArrayLike, box_b: ArrayLike) -> float | FloatArray:
    """Intersection over union of axis-aligned boxes ``(x1, y1, x2, y2)``.

    Two ``(4,)`` boxes give a float; ``(N, 4)`` and ``(M, 4)`` give the ``(N, M)`` matrix.
    Degenerate boxes (zero area) have IoU 0 with everything.
    """
    a = np.asarray(box_a, dtype=np.float64)
    b = np.asarray(box_b, dtype=np.float64)
    single = a.ndim == 1 and b.ndim == 1
    a2, b2 = np.atleast_2d(a), np.atleast_2d(b)
    if a2.ndim != 2 or a2.shape[1] != 4 or b2.ndim != 2 or b2.shape[1] != 4:
        raise ValueError(f"boxes must be (4,) or (N, 4) xyxy, got {a.shape} and {b.shape}")
    if np.any(a2[:, 2:] < a2[:, :2]) or np.any(b2[:, 2:] < b2[:, :2]):
        raise ValueError("boxes must satisfy x2 >= x1 and y2 >= y1")
    lo = np.maximum(a2[:, None, :2], b2[None, :, :2])
    hi = np.minimum(a2[:, None, 2:], b2[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=2)
    area_a = np.prod(a2[:, 2:] - a2[:, :2], axis=1)
    area_b = np.prod(b2[:, 2:] - b2[:, :2], axis=1)
    union = area_a[:, None] + area_b[None, :] - inter
    out = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
    return float(out[0, 0]) if single else out


def detection_f1(
    pred_boxes: ArrayLike,
    gt_boxes: ArrayLike,
    *,
    pred_scores: ArrayLike | None = None,
    pred_labels: ArrayLike | None = None,
    gt_labels: ArrayLike | None = None,
    iou_threshold: float = 0.5,
) -> dict[str, float]:
    """Precision, recall and F1 of detections at ``IoU >= iou_threshold`` (seed paper Tab. 3).

    Predictions are matched greedily in descending score order to the unmatched ground-truth
    box of the same label with the highest IoU; each ground truth matches at most once.

    Returns:
        ``{"precision", "recall", "f1", "tp", "fp", "fn"}`` (counts as floats). With no
        predictions and no ground truth all three rates are 1.0.
    """
    pb = np.asarray(pred_boxes, dtype=np.float64).reshape(-1, 4)
    gb = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
    n_p, n_g = pb.shape[0], gb.shape[0]
    scores = np.ones(n_p) if pred_scores is None else np.asarray(pred_scores, float).reshape(-1)
    pl = np.zeros(n_p, int) if pred_labels is None else np.asarray(pred_labels).reshape(-1)
    gl = np.zeros(n_g, int) if gt_labels is None else np.asarray(gt_labels).reshape(-1)
    if scores.shape != (n_p,) or pl.shape != (n_p,) or gl.shape != (n_g,):
        raise ValueError(
            "pred_scores/pred_labels must have one entry per prediction, "
            "gt_labels one per ground-truth box"
        )
    tp = 0
    if n_p and n_g:
        overlaps = np.asarray(iou(pb, gb)) * (pl[:, None] == gl[None, :])
        matched = np.zeros(n_g, dtype=bool)
        for i in np.argsort(-scores, kind="stable"):
            cand = np.where(matched, -1.0, overlaps[i])
            j = int(np.argmax(cand))
            if cand[j] >= iou_threshold:
                matched[j] = True
                tp += 1
    fp, fn = n_p - tp, n_g - tp
    precision = tp / n_p if n_p else (1.0 if n_g == 0 else 0.0)
    recall = tp / n_g if n_g else (1.0 if n_p == 0 else 0.0)
    denom = precision + recall
    f1 = 2.0 * precision * recall / denom if denom > 0 else 0.0
    return {
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "tp": float(tp),
        "fp": float(fp),
        "fn": float(fn),
    }


def recall_at(errors: ArrayLike, threshold: ArrayLike) -> float | FloatArray:
    """Fraction of errors strictly below ``threshold`` (BOP's ``e < tau`` correctness rule).

    For ADD/ADI use ``threshold = 0.1 * diameter`` (Hinterstoisser 2012). Non-finite errors (a
    missed detection may be recorded as ``inf``) count as failures. A scalar threshold gives a
    float, an array of thresholds an array of recalls.
    """
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    if e.size == 0:
        raise ValueError("errors must contain at least one value")
    if np.any(np.isnan(e)):
        raise ValueError("errors must not contain NaN (use inf for failures)")
    thr = np.asarray(threshold, dtype=np.float64)
    out = (e[None, :] < thr.reshape(-1, 1)).mean(axis=1)
    return float(out[0]) if thr.ndim == 0 else out.reshape(thr.shape)
