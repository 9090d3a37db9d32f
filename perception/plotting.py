"""The seed paper's Bingham figure (Fig. 4 / supplement): four equatorial projections.

Quaternions are w-x-y-z. For projection ``j`` (j = w, x, y, z) one coordinate of S^3 is
singled out and the sphere S^2 shows the remaining three: a direction ``u`` on that sphere
stands for the half great circle ``q(a) = cos(a) e_j + sin(a) u``, a in [0, pi], i.e. every
quaternion whose other three coordinates point along ``u``, and is coloured by the density
integrated along it. For ``j = w`` this is exactly SebastianRiedel/bingham's
``plot_bingham_3d`` (``q = (cos(a/2), sin(a/2) u)``: the marginal of the rotation axis); the
other three apply the same equatorial projection with x, y or z in the role of w. Hypotheses,
the ground truth and the single-hypothesis estimate are drawn at ``u = q_{-j} / |q_{-j}|``,
with the sign that faces the viewer (the density is antipodally symmetric).

matplotlib (Agg backend) is imported lazily; files are written atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .atomic_write import atomic_write
from .bingham import fit_bingham
from .rotations import (
    FloatArray,
    axis_angle_to_quat,
    quat_exp,
    quat_multiply,
    validate_quaternion_set,
)

_NAMES = "wxyz"
_VIEW = np.array([1.0, -1.2, 0.9]) / np.linalg.norm([1.0, -1.2, 0.9])  # matches view_init below


def _sphere_density(bing, j: int, n: int = 60, n_angle: int = 48) -> tuple[FloatArray, ...]:
    th, ph = np.meshgrid(np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, 2 * n))
    u = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    a = (np.arange(n_angle) + 0.5) * np.pi / n_angle
    others = [i for i in range(4) if i != j]
    q = np.zeros((*u.shape[:2], n_angle, 4))
    q[..., j] = np.cos(a)
    q[..., others] = np.sin(a)[:, None] * u[:, :, None, :]
    dens = bing.pdf(q).sum(axis=-1)
    return u[..., 0], u[..., 1], u[..., 2], dens / dens.max()


def _project(q: FloatArray, j: int) -> FloatArray:
    v = q[:, [i for i in range(4) if i != j]]
    n = np.linalg.norm(v, axis=1, keepdims=True)
    v = np.divide(v, n, out=np.zeros_like(v), where=n > 1e-12)
    return v * np.where(v @ _VIEW < 0, -1.0, 1.0)[:, None] * 1.02


def plot_bingham(
    hypotheses: ArrayLike,
    *,
    ground_truth: ArrayLike | None = None,
    single: ArrayLike | None = None,
    path: str | os.PathLike[str],
    title: str | None = None,
) -> Path:
    """Fit a Bingham to ``hypotheses (M, 4)`` and draw its four equatorial projections.

    Args:
        hypotheses: ``(M, 4)`` w-x-y-z quaternions (blue dots).
        ground_truth: optional ``(4,)`` or ``(G, 4)`` quaternions (green stars).
        single: optional ``(4,)`` single-hypothesis (M = 1) estimate (red cross).
        path: output image; written to a temporary file and moved into place.
        title: optional figure title.

    Returns:
        The path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    q = validate_quaternion_set(hypotheses, "hypotheses")
    gt = (
        None
        if ground_truth is None
        else validate_quaternion_set(np.atleast_2d(ground_truth), "ground_truth")
    )
    sg = None if single is None else validate_quaternion_set(np.atleast_2d(single), "single")
    bing = fit_bingham(q)
    fig = plt.figure(figsize=(12, 3.4))
    for j in range(4):
        ax = fig.add_subplot(1, 4, j + 1, projection="3d")
        x, y, z, c = _sphere_density(bing, j)
        ax.plot_surface(
            x,
            y,
            z,
            facecolors=plt.cm.viridis(c),
            rstride=1,
            cstride=1,
            linewidth=0,
            antialiased=False,
            shade=False,
        )
        for pts, style in (
            (q, dict(c="tab:blue", s=10, marker="o")),
            (gt, dict(c="lime", s=90, marker="*", edgecolors="k")),
            (sg, dict(c="red", s=70, marker="X", edgecolors="k")),
        ):
            if pts is not None:
                p = _project(pts, j)
                ax.scatter(p[:, 0], p[:, 1], p[:, 2], depthshade=False, **style)
        ax.view_init(elev=35, azim=-50)
        ax.set_box_aspect((1, 1, 1))
        ax.set_axis_off()
        rest = "".join(_NAMES[i] for i in range(4) if i != j)
        ax.set_title(f"projection along {_NAMES[j]} ({rest})", fontsize=9)
    fig.suptitle(title or f"Bingham fit, Z = {np.round(bing.Z[:3], 1).tolist()}", fontsize=10)
    out = Path(path)
    fmt = (out.suffix or ".png").lstrip(".")
    try:
        atomic_write(
            out,
            lambda f: fig.savefig(f, format=fmt, dpi=90, bbox_inches="tight"),
            durable=False,
            parents=True,
        )
    finally:
        plt.close(fig)
    return out


def make_docs_figures(out_dir: str | os.PathLike[str] = "docs", seed: int = 0) -> list[Path]:
    """Write ``bingham_arc.png`` (a cup-like arc of hypotheses) and ``bingham_four_modes.png``
    (four modes 90 deg apart, like the cube) with a ground truth and a single-hypothesis
    estimate (the conditional mean the M = 1 model learns)."""
    rng = np.random.default_rng(seed)
    q0 = axis_angle_to_quat(np.array([0.2, 0.9, 0.3]), 0.8)
    noise = quat_exp(rng.normal(scale=0.03, size=(30, 3)))
    arc = quat_multiply(
        noise,
        quat_multiply(axis_angle_to_quat(np.array([0.0, 0, 1]), rng.uniform(-1.2, 1.2, 30)), q0),
    )
    four_c = quat_multiply(axis_angle_to_quat(np.array([0.0, 0, 1]), np.arange(4) * np.pi / 2), q0)
    four = quat_multiply(noise, four_c[np.arange(30) % 4])
    d = Path(out_dir)
    return [
        plot_bingham(
            arc,
            ground_truth=q0,
            single=q0,
            path=d / "bingham_arc.png",
            title="Arc ambiguity (self-occlusion): M = 30 hypotheses",
        ),
        plot_bingham(
            four,
            ground_truth=four_c[1],
            single=quat_multiply(axis_angle_to_quat(np.array([0.0, 0, 1]), 0.75 * np.pi), q0),
            path=d / "bingham_four_modes.png",
            title="Four modes (cube-like 4-fold symmetry): M = 30 hypotheses",
        ),
    ]
