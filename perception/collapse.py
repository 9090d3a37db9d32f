"""Does the hypothesis distribution explain the ambiguity? Per-view collapse measures.

The paper's central claim (Sec. 3.3-3.4): the M hypotheses collapse to one outcome when the
view identifies one valid pose, and spread over the equivalent poses when it does not. Per view
these measures say how far a pose set is from that:

* ``valid_fraction``: share of the hypotheses within ``tolerance_deg`` (15 deg) of *some* pose
  equivalent to the ground truth (the truth itself included);
* ``covered_fraction``: share of the equivalent poses that some hypothesis lies within the
  tolerance of (meaningful for finite symmetry sets; a continuous symmetry is represented by
  its sampled equivalent poses);
* ``spread_deg``: the hypotheses' rotation standard deviation about their Karcher mean
  (``rotations.rotation_std``), degrees;
* ``sigma2``: the normalised second singular value of the paper's PCA test
  (``ambiguity.singular_values``; about 0.51 for a uniform spread over SO(3)).

Pure numpy; quaternions w-x-y-z, either hemisphere.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .ambiguity import singular_values
from .rotations import rotation_std

__all__ = ["VALID_TOLERANCE_DEG", "CollapseStats", "collapse_stats", "summarize_collapse"]

VALID_TOLERANCE_DEG = 15.0
"""A hypothesis is *valid* within this rotation angle of an equivalent true pose."""


class CollapseStats(NamedTuple):
    """Collapse measures of one view (see the module docstring)."""

    valid_fraction: float
    covered_fraction: float
    spread_deg: float
    sigma2: float


def _angles_deg(q: np.ndarray, refs: np.ndarray) -> np.ndarray:
    """``(M, 4)`` x ``(E, 4)`` -> ``(M, E)`` rotation angles, degrees, antipodal-aware."""
    dot = np.abs(q @ refs.T).clip(0.0, 1.0)
    return np.degrees(2.0 * np.arccos(dot))


def collapse_stats(
    hypotheses: np.ndarray,
    equivalent: np.ndarray,
    tolerance_deg: float = VALID_TOLERANCE_DEG,
) -> CollapseStats:
    """Collapse measures of one view.

    Args:
        hypotheses: ``(M, 4)`` unit quaternions, w-x-y-z.
        equivalent: ``(E, 4)`` the ground truth and every pose equivalent to it (E >= 1).
        tolerance_deg: the validity tolerance, degrees.

    Returns:
        :class:`CollapseStats`.
    """
    q = np.asarray(hypotheses, dtype=np.float64).reshape(-1, 4)
    e = np.asarray(equivalent, dtype=np.float64).reshape(-1, 4)
    if q.shape[0] == 0 or e.shape[0] == 0:
        raise ValueError(
            f"collapse_stats got {q.shape[0]} hypotheses and {e.shape[0]} equivalent poses; "
            "allowed: at least one of each"
        )
    if not 0.0 < tolerance_deg < 180.0:
        raise ValueError(f"tolerance_deg={tolerance_deg!r}; allowed: (0, 180)")
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    e = e / np.linalg.norm(e, axis=1, keepdims=True)
    ang = _angles_deg(q, e)
    within = ang <= tolerance_deg
    spread = float(np.degrees(rotation_std(q))) if q.shape[0] > 1 else 0.0
    sigma2 = float(singular_values(q)[1]) if q.shape[0] > 1 else 0.0
    return CollapseStats(
        valid_fraction=float(within.any(axis=1).mean()),
        covered_fraction=float(within.any(axis=0).mean()),
        spread_deg=spread,
        sigma2=sigma2,
    )


def summarize_collapse(
    stats: Sequence[CollapseStats], ambiguous: Sequence[bool] | np.ndarray
) -> dict[str, dict[str, float]]:
    """Medians of the collapse measures per ground-truth ambiguity class.

    Returns:
        ``{"all" | "ambiguous" | "unambiguous": {"views", "valid_fraction",
        "covered_fraction", "spread_deg", "sigma2_median"}}``; a class without views is left
        out.
    """
    amb = np.asarray(ambiguous, dtype=bool).reshape(-1)
    if len(stats) != amb.shape[0]:
        raise ValueError(
            f"summarize_collapse got {len(stats)} views and {amb.shape[0]} labels; allowed: "
            "one label per view"
        )
    arr = np.array([list(s) for s in stats], dtype=np.float64).reshape(-1, 4)
    out: dict[str, dict[str, float]] = {}
    for name, sel in (("all", np.ones_like(amb)), ("ambiguous", amb), ("unambiguous", ~amb)):
        if not sel.any():
            continue
        med = np.median(arr[sel], axis=0)
        out[name] = {
            "views": float(sel.sum()),
            "valid_fraction": float(med[0]),
            "covered_fraction": float(med[1]),
            "spread_deg": float(med[2]),
            "sigma2_median": float(med[3]),
        }
    return out
