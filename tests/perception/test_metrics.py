"""BOP metrics on hand-computed cases and on a symmetric box."""

from __future__ import annotations

import numpy as np
import pytest

from ambigrasp.perception import metrics as M

K = np.array([[100.0, 0.0, 32.0], [0.0, 100.0, 32.0], [0.0, 0.0, 1.0]])


def _rz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _box_points(n: int = 12) -> np.ndarray:
    """Surface samples of a 4 x 4 x 12 cm box (metres), symmetric under 180 deg about x, y, z."""
    g = np.linspace(-1, 1, n)
    a, b = np.meshgrid(g, g)
    half = np.array([0.02, 0.02, 0.06])
    faces = []
    for ax in range(3):
        for sign in (-1, 1):
            p = np.zeros((a.size, 3))
            o = [i for i in range(3) if i != ax]
            p[:, ax] = sign
            p[:, o[0]], p[:, o[1]] = a.ravel(), b.ravel()
            faces.append(p * half)
    return np.unique(np.concatenate(faces).round(12), axis=0)


BOX_INFO = {
    "diameter": float(np.linalg.norm([0.04, 0.04, 0.12])),
    "symmetries_discrete": [np.diag([-1.0, -1.0, 1.0, 1.0]).ravel().tolist()],
}


def test_hand_computed_translation_only() -> None:
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    t = np.array([0.0, 0.0, 5.0])
    assert M.add(np.eye(3), t + [0.3, 0.4, 0], np.eye(3), t, pts) == pytest.approx(0.5)
    assert M.te([0.3, 0.4, 0], [0, 0, 0]) == pytest.approx(0.5)
    assert M.re(_rz(0.3), np.eye(3)) == pytest.approx(np.degrees(0.3))
    assert M.re(np.eye(3), np.eye(3)) == 0.0
    # projection of a 0.1 shift in x at depth 5 with f = 100: 2 px
    assert M.proj(np.eye(3), t + [0.1, 0, 0], np.eye(3), t, K, pts) == pytest.approx(2.0)
    syms = M.symmetry_transformations({})
    assert M.mspd(np.eye(3), t + [0.1, 0, 0], np.eye(3), t, K, pts, syms) == pytest.approx(2.0)
    assert M.mssd(np.eye(3), t + [0.1, 0, 0], np.eye(3), t, pts, syms) == pytest.approx(0.1)


def test_add_rotation_hand_computed() -> None:
    pts = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    # 90 deg about z moves both points by sqrt(2)
    assert M.add(_rz(np.pi / 2), np.zeros(3), np.eye(3), np.zeros(3), pts) == pytest.approx(
        np.sqrt(2)
    )
    # 180 deg: points swap, ADD = 2, ADI = 0
    assert M.add(_rz(np.pi), np.zeros(3), np.eye(3), np.zeros(3), pts) == pytest.approx(2.0)
    assert M.adi(_rz(np.pi), np.zeros(3), np.eye(3), np.zeros(3), pts) == pytest.approx(
        0.0, abs=1e-12
    )


def test_symmetric_box_turned_180() -> None:
    pts = _box_points()
    syms = M.symmetry_transformations(BOX_INFO)
    assert len(syms) == 2
    t = np.array([0.0, 0.0, 0.5])
    r_est = _rz(np.pi)
    assert M.adi(r_est, t, np.eye(3), t, pts) == pytest.approx(0.0, abs=1e-9)
    assert M.mssd(r_est, t, np.eye(3), t, pts, syms) == pytest.approx(0.0, abs=1e-9)
    assert M.mspd(r_est, t, np.eye(3), t, K, pts, syms) == pytest.approx(0.0, abs=1e-6)
    assert M.add(r_est, t, np.eye(3), t, pts) > 0.1 * BOX_INFO["diameter"]
    # 90 deg about x swaps the 4 and 12 cm sides: no symmetry can undo that
    rx = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    assert M.mssd(rx, t, np.eye(3), t, pts, syms) > 0.05


def test_continuous_symmetry_discretisation() -> None:
    info = {"diameter": 0.1, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    syms = M.symmetry_transformations(info)
    angles = [np.arctan2(s["R"][1, 0], s["R"][0, 0]) for s in syms]
    steps = np.diff(np.unwrap(angles))
    assert steps.max() <= 0.01 + 1e-12
    np.testing.assert_allclose(syms[0]["R"], np.eye(3))
    assert syms[0]["t"].shape == (3, 1)
    # a cylinder turned by any angle has MSSD ~ 0 up to the discretisation
    g = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    pts = np.stack([0.05 * np.cos(g), 0.05 * np.sin(g), np.zeros(60)], axis=1)
    assert M.mssd(_rz(1.234), np.zeros(3), np.eye(3), np.zeros(3), pts, syms) < 0.05 * 0.006
    # offset axis: the symmetry keeps points on the shifted axis fixed
    info_off = {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0.1, 0, 0]}]}
    s = M.symmetry_transformations(info_off, max_sym_disc_step=np.pi / 2)
    for sym in s:
        np.testing.assert_allclose(sym["R"] @ [0.1, 0, 0] + sym["t"][:, 0], [0.1, 0, 0], atol=1e-12)


def test_vss_iou_f1_recall() -> None:
    a = np.zeros((10, 10), bool)
    b = np.zeros((10, 10), bool)
    a[:5] = True
    b[:, :5] = True
    assert M.vss(a, b) == pytest.approx(25 / 75)
    assert M.vss(a, a) == 1.0
    assert M.iou([0, 0, 2, 2], [1, 1, 3, 3]) == pytest.approx(1 / 7)
    assert M.iou([0, 0, 2, 2], [5, 5, 6, 6]) == 0.0
    mat = M.iou(np.array([[0, 0, 2, 2], [1, 1, 3, 3]]), np.array([[0, 0, 2, 2]] * 3))
    assert mat.shape == (2, 3)
    np.testing.assert_allclose(mat[:, 0], [1.0, 1 / 7])
    res = M.detection_f1(
        [[0, 0, 10, 10], [20, 20, 30, 30], [0, 0, 10, 10]],
        [[0, 0, 10, 11], [50, 50, 60, 60]],
        pred_scores=[0.9, 0.8, 0.7],
    )
    assert (res["tp"], res["fp"], res["fn"]) == (1.0, 2.0, 1.0)
    assert res["precision"] == pytest.approx(1 / 3) and res["recall"] == pytest.approx(0.5)
    assert res["f1"] == pytest.approx(0.4)
    wrong_class = M.detection_f1([[0, 0, 10, 10]], [[0, 0, 10, 10]], pred_labels=[1], gt_labels=[2])
    assert wrong_class["tp"] == 0.0
    assert M.recall_at([0.001, 0.02, np.inf, 0.01], 0.0145) == pytest.approx(0.5)
    np.testing.assert_allclose(M.recall_at([0.001, 0.02], [0.01, 0.03]), [0.5, 1.0])


def test_errors() -> None:
    with pytest.raises(ValueError, match="R must be"):
        M.add(np.eye(2), np.zeros(3), np.eye(3), np.zeros(3), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="pts"):
        M.add(np.eye(3), np.zeros(3), np.eye(3), np.zeros(3), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="same shape"):
        M.vss(np.zeros((2, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="x2 >= x1"):
        M.iou([2, 0, 0, 2], [0, 0, 1, 1])
