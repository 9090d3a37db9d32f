"""Edge-agreement score between an observed image and a rendering of a candidate pose.

The seed paper picks the best mean-shift cluster "with simple contour checks" (Sec. 3.4), using
``verify_6D_poses`` from SSD-6D (Kehl et al., ICCV 2017, ``rendering/utils.py``): Sobel
gradients of both images are normalised to unit vectors and the score is the mean, over the
rendered edge pixels, of ``|cos|`` of the angle between rendered and observed gradients.
Perception computes the score; the environments supply the renders (``mode_scorer`` in
``analyze_hypotheses``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

_LUMA = np.array([0.299, 0.587, 0.114])  # ITU-R BT.601, as OpenCV's BGR2GRAY
_OBS_EPS = 1e-3  # observed gradient magnitudes below this count as "no edge" (contribute 0)


def _gray(image: ArrayLike, name: str) -> FloatArray:
    """``(H, W)`` float grayscale in [0, 1] from uint8 RGB ``(H, W, 3)`` or float ``(H, W)``."""
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 3:
        rgb = arr.astype(np.float64)
        if arr.dtype == np.uint8:
            rgb /= 255.0
        gray = rgb @ _LUMA
    elif arr.ndim == 2:
        gray = arr.astype(np.float64) / (255.0 if arr.dtype == np.uint8 else 1.0)
    else:
        raise ValueError(
            f"{name} must be an RGB image (H, W, 3) or a grayscale image (H, W), got {arr.shape}"
        )
    if gray.shape[0] < 3 or gray.shape[1] < 3:
        raise ValueError(f"{name} must be at least 3x3 pixels, got {gray.shape}")
    if not np.all(np.isfinite(gray)):
        raise ValueError(f"{name} contains non-finite values")
    return gray


def _pad_edge(a: NDArray[Any]) -> NDArray[Any]:
    """``np.pad(a, 1, mode="edge")`` for 2-D ``a`` without ``np.pad``'s generic overhead
    (~10x faster on the mode check's small crops)."""
    h, w = a.shape
    p = np.empty((h + 2, w + 2), dtype=a.dtype)
    p[1:-1, 1:-1] = a
    p[0, 1:-1] = a[0]
    p[-1, 1:-1] = a[-1]
    p[:, 0] = p[:, 1]
    p[:, -1] = p[:, -2]
    return p


def sobel(gray: FloatArray) -> tuple[FloatArray, FloatArray]:
    """3x3 Sobel gradients ``(gx, gy)`` of ``gray (H, W)``, edge-replicated borders.

    Separable smoothing and differencing with array slicing (no per-pixel loops).
    """
    p = _pad_edge(gray)
    smooth_v = p[:-2, :] + 2.0 * p[1:-1, :] + p[2:, :]  # (H, W + 2): vertical [1, 2, 1]
    smooth_h = p[:, :-2] + 2.0 * p[:, 1:-1] + p[:, 2:]  # (H + 2, W): horizontal [1, 2, 1]
    gx = smooth_v[:, 2:] - smooth_v[:, :-2]
    gy = smooth_h[2:, :] - smooth_h[:-2, :]
    return gx, gy


def _mask_contour(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Pixels on either side of the mask boundary (4-neighbourhood)."""
    p = _pad_edge(mask)
    nb = (p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:])
    differs = np.zeros_like(mask)
    for n in nb:
        differs |= n != mask
    return differs


def edge_score(
    observed: ArrayLike,
    rendered: ArrayLike,
    rendered_mask: ArrayLike | None = None,
    *,
    edge_threshold: float = 0.1,
) -> float:
    """Agreement in ``[0, 1]`` of image gradients at the rendered edges (SSD-6D verification).

    Args:
        observed: camera image, uint8 RGB ``(H, W, 3)`` or float grayscale ``(H, W)`` in [0, 1].
        rendered: rendering of the candidate pose, same size, same conventions.
        rendered_mask: optional boolean ``(H, W)`` silhouette of the rendering. When given, the
            edge pixels are the silhouette contour (the paper's contour check) and, where the
            rendered image is flat there, the silhouette normal gives the rendered direction.
        edge_threshold: without a mask, rendered pixels whose 3x3 Sobel magnitude exceeds this
            (on [0, 1] intensities; a step of height h gives 4h) are edge pixels.

    Returns:
        Mean over edge pixels of ``|cos(angle(g_rendered, g_observed))|``; pixels where the
        observed gradient is ~0 contribute 0. 0.0 if the rendering has no edge pixels.
    """
    obs = _gray(observed, "observed")
    ren = _gray(rendered, "rendered")
    if obs.shape != ren.shape:
        raise ValueError(
            f"observed and rendered must have the same size, got {obs.shape} and {ren.shape}"
        )
    ox, oy = sobel(obs)
    rx, ry = sobel(ren)
    r_mag = np.hypot(rx, ry)
    if rendered_mask is not None:
        mask = np.asarray(rendered_mask).astype(bool)
        if mask.shape != obs.shape:
            raise ValueError(
                f"rendered_mask must have shape {obs.shape} (the image size), got {mask.shape}"
            )
        edges = _mask_contour(mask)
        mx, my = sobel(mask.astype(np.float64))
        flat = r_mag <= edge_threshold
        rx = np.where(flat, mx, rx)
        ry = np.where(flat, my, ry)
        r_mag = np.hypot(rx, ry)
        edges &= r_mag > 0
    else:
        edges = r_mag > edge_threshold
    count = int(np.count_nonzero(edges))
    if count == 0:
        return 0.0
    o_mag = np.hypot(ox, oy)[edges]
    dot = np.abs(rx[edges] * ox[edges] + ry[edges] * oy[edges])
    cos = np.divide(dot, r_mag[edges] * o_mag, out=np.zeros(count), where=o_mag > _OBS_EPS)
    return float(np.clip(cos, 0.0, 1.0).sum() / count)


class ContourVerifier:
    """The contour check for many candidate silhouettes against one observed image.

    ``ContourVerifier(image).score(mask)`` equals ``edge_score(image, mask, mask)`` (a
    silhouette-only rendering: its gradients are the silhouette's), but the observed image's
    grayscale and Sobel gradients are computed once per image, not once per candidate, and each
    candidate is scored on the box around its silhouette only. This is the env's mode check,
    where every candidate pose of a detection is scored against the same camera image.

    Args:
        observed: camera image, uint8 RGB ``(H, W, 3)`` or float grayscale ``(H, W)`` in [0, 1].
    """

    _MARGIN = 3  # >= 2: the contour's Sobel window then never reaches the crop border

    def __init__(self, observed: ArrayLike):
        ox, oy = sobel(_gray(observed, "observed"))
        self.shape: tuple[int, int] = (int(ox.shape[0]), int(ox.shape[1]))
        self._ox, self._oy = ox, oy
        self._omag = np.hypot(ox, oy)

    def score(self, mask: ArrayLike) -> float:
        """Mean ``|cos|`` between silhouette normals and observed gradients on the contour of
        ``mask`` (boolean ``(H, W)``, the image size); 0.0 for an empty silhouette."""
        m = np.asarray(mask).astype(bool, copy=False)
        if m.shape != self.shape:
            raise ValueError(f"mask must have shape {self.shape} (the image size), got {m.shape}")
        rows = np.flatnonzero(m.any(axis=1))
        if rows.size == 0:
            return 0.0
        cols = np.flatnonzero(m.any(axis=0))
        r0, r1 = max(rows[0] - self._MARGIN, 0), rows[-1] + self._MARGIN + 1
        c0, c1 = max(cols[0] - self._MARGIN, 0), cols[-1] + self._MARGIN + 1
        crop = m[r0:r1, c0:c1]
        rx, ry = sobel(crop.astype(np.float64))
        r_mag = np.hypot(rx, ry)
        edges = _mask_contour(crop) & (r_mag > 0)
        count = int(np.count_nonzero(edges))
        if count == 0:
            return 0.0
        ox, oy = self._ox[r0:r1, c0:c1][edges], self._oy[r0:r1, c0:c1][edges]
        o_mag = self._omag[r0:r1, c0:c1][edges]
        dot = np.abs(rx[edges] * ox + ry[edges] * oy)
        cos = np.divide(dot, r_mag[edges] * o_mag, out=np.zeros(count), where=o_mag > _OBS_EPS)
        return float(np.clip(cos, 0.0, 1.0).sum() / count)


def _rgb(image: ArrayLike, name: str) -> NDArray[np.float32]:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise ValueError(f"{name} must be a uint8 RGB image (H, W, 3), got {arr.dtype} {arr.shape}")
    return arr.astype(np.float32)


def appearance_agreement(a: ArrayLike, b: ArrayLike, region: ArrayLike) -> float:
    """Photometric agreement in ``[0, 1]`` of two RGB images over ``region``:
    ``1 - mean |a - b| / 255`` over the region's pixels and the three channels.

    The photometric mode check (``mode_check="photometric"``) compares the camera image with
    a render of the *whole scene* with the object at each mode, over one region shared by all
    modes (the box around the union of their silhouettes), so the scores rank the modes on the
    same pixels; the render-equivalence ambiguity test compares two modes' renders with each
    other over the union of their silhouettes. Unlike the contour check it sees the object's
    inside (a cup's opening, a handle in front of the body, a painted mark), which the
    silhouette alone cannot tell apart from an upside-down or turned pose.

    Args:
        a, b: uint8 RGB images ``(H, W, 3)`` of the same size.
        region: boolean ``(H, W)`` mask of the pixels to compare.

    Returns:
        The agreement; 0.0 for an empty region.
    """
    x, y = _rgb(a, "a"), _rgb(b, "b")
    if x.shape != y.shape:
        raise ValueError(f"a and b must have the same size, got {x.shape} and {y.shape}")
    m = np.asarray(region).astype(bool, copy=False)
    if m.shape != x.shape[:2]:
        raise ValueError(f"region must have shape {x.shape[:2]} (the image size), got {m.shape}")
    n = int(np.count_nonzero(m))
    if n == 0:
        return 0.0
    return float(1.0 - np.abs(x[m] - y[m]).mean() / 255.0)


def box_region(masks: ArrayLike, margin: int = 0) -> NDArray[np.bool_]:
    """Boolean ``(H, W)`` box around the union of ``masks (K, H, W)``, grown by ``margin``
    pixels on every side and clipped to the image (all False if the union is empty): the
    shared region of the photometric mode check (``margin=0``) and of the refinement."""
    m = np.asarray(masks).astype(bool, copy=False)
    if m.ndim != 3:
        raise ValueError(f"masks must be (K, H, W) booleans, got shape {m.shape}")
    if not isinstance(margin, int) or margin < 0:
        raise ValueError(f"margin={margin!r}; allowed: an int >= 0 (pixels)")
    union: NDArray[np.bool_] = np.any(m, axis=0)
    out = np.zeros_like(union)
    rows, cols = np.flatnonzero(union.any(axis=1)), np.flatnonzero(union.any(axis=0))
    if rows.size:
        out[
            max(rows[0] - margin, 0) : rows[-1] + margin + 1,
            max(cols[0] - margin, 0) : cols[-1] + margin + 1,
        ] = True
    return out


def photometric_check(
    observed: ArrayLike, renders: ArrayLike, masks: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """The photometric mode check of K candidate poses against one camera image.

    Args:
        observed: the camera image, uint8 RGB ``(H, W, 3)``.
        renders: ``(K, H, W, 3)`` uint8 renders of the scene with the object at each pose.
        masks: ``(K, H, W)`` boolean silhouettes of the object in each render.

    Returns:
        ``scores (K,)``: :func:`appearance_agreement` of the image with each render over
        :func:`box_region` of all silhouettes; ``similarity (K, K)``: the agreement of each
        pair of renders over the union of their two silhouettes (1 on the diagonal).
    """
    obs = np.asarray(observed)
    if obs.ndim != 3 or obs.shape[2] != 3 or obs.dtype != np.uint8:
        raise ValueError(
            f"observed must be a uint8 RGB image (H, W, 3), got {obs.dtype} {obs.shape}"
        )
    ren = np.asarray(renders)
    m = np.asarray(masks).astype(bool, copy=False)
    if ren.ndim != 4 or ren.shape[1:] != obs.shape or ren.dtype != np.uint8:
        raise ValueError(
            f"renders must be uint8 (K, {obs.shape[0]}, {obs.shape[1]}, 3), got {ren.dtype} "
            f"{ren.shape}"
        )
    if m.shape != ren.shape[:3]:
        raise ValueError(f"masks must have shape {ren.shape[:3]}, got {m.shape}")
    k = ren.shape[0]
    sim = np.eye(k)
    union: NDArray[np.bool_] = np.any(m, axis=0)
    rows, cols = np.flatnonzero(union.any(axis=1)), np.flatnonzero(union.any(axis=0))
    if rows.size == 0:
        return np.zeros(k), sim
    # Everything below happens in the box (box_region): no pixel outside it is ever compared.
    box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    r = ren[:, box[0], box[1]].astype(np.int16)
    diff = np.abs(r - obs[box].astype(np.int16)[None])
    scores = 1.0 - diff.reshape(k, -1).sum(axis=1) / (255.0 * diff[0].size)
    mc = m[:, box[0], box[1]]
    for i in range(k):
        for j in range(i + 1, k):
            u = mc[i] | mc[j]
            n = int(np.count_nonzero(u))
            s_ij = 1.0 - np.abs(r[i][u] - r[j][u]).sum() / (255.0 * 3 * n) if n else 0.0
            sim[i, j] = sim[j, i] = s_ij
    return scores.astype(np.float64), sim
