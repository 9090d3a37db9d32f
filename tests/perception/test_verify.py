"""Edge score: agreement of Sobel gradient directions at rendered edges."""

from __future__ import annotations

import numpy as np
import pytest

from ambigrasp.perception.verify import edge_score, sobel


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
