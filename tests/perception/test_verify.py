"""Edge score: agreement of Sobel gradient directions at rendered edges."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ambigrasp.perception.verify import ContourVerifier, edge_score, sobel


def _square(offset: int = 0, size: int = 64) -> np.ndarray:
    img = np.zeros((size, size))
    img[16 + offset : 48 + offset, 20:44] = 1.0
    return img


def test_sobel_known_step() -> None:
    img = np.zeros((5, 6))
    img[:, 3:] = 1.0
    gx, gy = sobel(img)
    np.testing.assert_allclose(gx[:, 2], 4.0)
    np.testing.assert_allclose(gy, 0.0)


def test_identical_and_shifted() -> None:
    sq = _square()
    assert edge_score(sq, sq) == pytest.approx(1.0)
    assert edge_score(sq, _square(8)) < 0.6
    assert edge_score(np.zeros_like(sq), sq) == 0.0
    # a rotated-by-90-deg edge pattern: gradients orthogonal everywhere on the edges
    stripes_v = np.tile((np.arange(64) // 4 % 2).astype(float), (64, 1))
    assert edge_score(stripes_v.T, stripes_v) == pytest.approx(0.0, abs=1e-12)


def test_uint8_rgb_and_mask() -> None:
    sq = _square()
    rgb = np.repeat((sq * 200).astype(np.uint8)[..., None], 3, axis=2)
    assert edge_score(rgb, rgb) == pytest.approx(1.0)
    flat = np.zeros_like(sq)  # flat render: the silhouette gives the direction
    assert edge_score(rgb, flat, rendered_mask=sq > 0) == pytest.approx(1.0)
    assert edge_score(rgb, flat, rendered_mask=_square(8) > 0) < 0.6


def test_shape_errors() -> None:
    with pytest.raises(ValueError, match="same size"):
        edge_score(np.zeros((8, 8)), np.zeros((9, 8)))
    with pytest.raises(ValueError, match="RGB"):
        edge_score(np.zeros((8, 8, 2)), np.zeros((8, 8, 2)))
    with pytest.raises(ValueError, match="rendered_mask"):
        edge_score(np.zeros((8, 8)), np.zeros((8, 8)), rendered_mask=np.zeros((4, 4), bool))


def test_contour_verifier_equals_edge_score_on_silhouettes() -> None:
    """The env's per-image verifier gives edge_score(image, mask, mask) for every candidate,
    including silhouettes touching the border and empty ones."""
    rng = np.random.default_rng(0)
    image = (rng.random((64, 72, 3)) * 60).astype(np.uint8)
    image[10:40, 15:50] += 150  # an observed object
    verifier = ContourVerifier(image)
    masks = [np.zeros((64, 72), bool) for _ in range(4)]
    masks[0][10:40, 15:50] = True  # the right pose
    masks[1][20:50, 30:65] = True  # shifted
    masks[2][0:12, 60:72] = True  # cut by the image border
    yy, xx = np.mgrid[:64, :72]
    masks[3] = (yy - 30) ** 2 + (xx - 33) ** 2 < 15**2
    scores = [verifier.score(m) for m in masks]
    for m, s in zip(masks, scores, strict=True):
        assert s == pytest.approx(edge_score(image, m.astype(float), m), abs=1e-12)
    assert scores[0] > 0.9 and scores[0] > max(scores[1:])
    assert verifier.score(np.zeros((64, 72), bool)) == 0.0
    with pytest.raises(ValueError, match=r"mask must have shape \(64, 72\)"):
        verifier.score(np.zeros((8, 8), bool))


@given(
    arrays(np.float64, st.tuples(st.integers(1, 9), st.integers(1, 9)), elements=st.floats(-5, 5))
)
def test_pad_edge_equals_numpy_pad(a: np.ndarray) -> None:
    from ambigrasp.perception.verify import _pad_edge

    np.testing.assert_array_equal(_pad_edge(a), np.pad(a, 1, mode="edge"))
    np.testing.assert_array_equal(_pad_edge(a > 0), np.pad(a > 0, 1, mode="edge"))
