"""PoseSet and analyze_hypotheses (the supplement's Algorithm "Pose Inference")."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from quat_helpers import about_axis, noisy

from ambigrasp.perception import poseset as P
from ambigrasp.perception import rotations as R

K = np.array([[120.0, 0.0, 64.0], [0.0, 110.0, 60.0], [0.0, 0.0, 1.0]])


def test_backproject_projects_back() -> None:
    t = P.backproject([80.0, 30.0], 0.7, K)
    assert t[2] == pytest.approx(0.7)
    uvw = K @ t
    np.testing.assert_allclose(uvw[:2] / uvw[2], [80.0, 30.0])
    assert P.backproject([80.0, 30.0], np.array([0.5, 1.0]), K).shape == (2, 3)
    with pytest.raises(ValueError, match="center_px"):
        P.backproject([1.0], 1.0, K)


def test_unambiguous(q0: np.ndarray, rng: np.random.Generator) -> None:
    q = noisy(q0, 30, 0.03, rng)
    d = np.full(30, 0.6)
    d[:3] = [5.0, 0.01, 9.0]  # outlier depths: the median ignores them
    ps = P.analyze_hypotheses(
        q, d, [70.0, 50.0], K, class_id=2, score=0.9, box_xyxy=[60, 40, 80, 60]
    )
    assert not ps.ambiguous and ps.num_modes == 1
    np.testing.assert_allclose(ps.rotation, R.geodesic_median(q), atol=1e-9)
    np.testing.assert_allclose(ps.translation_m, P.backproject([70.0, 50.0], 0.6, K))
    assert ps.rotation_std_rad == pytest.approx(R.rotation_std(q), rel=1e-6)
    assert ps.class_id == 2 and ps.score == pytest.approx(0.9)
    assert np.all(ps.mode_labels == 0) and ps.mode_weights.tolist() == [1.0]
    assert ps.translations_m.shape == (30, 3) and np.all(ps.hypotheses[:, 0] >= 0)


def test_ambiguous_two_modes_and_scorer(q0: np.ndarray, rng: np.random.Generator) -> None:
    centers = about_axis([0, 0, 1], [0.0, np.pi], q0)
    labels = np.array([0] * 18 + [1] * 12)
    q = R.quat_multiply(R.quat_exp(rng.normal(scale=0.03, size=(30, 3))), centers[labels])
    d = np.where(labels == 0, 0.5, 0.8)
    ps = P.analyze_hypotheses(q, d, [64.0, 60.0], K)
    assert ps.ambiguous and ps.num_modes == 2
    np.testing.assert_allclose(ps.mode_weights, [0.6, 0.4])
    assert ps.best_mode == 0 and R.geodesic_distance(ps.rotation, centers[0]) < 0.05
    np.testing.assert_allclose(ps.mode_translations_m[:, 2], [0.5, 0.8])  # members' depths only
    assert abs(ps.axis @ [0, 0, 1]) > 0.999
    for j in range(2):
        np.testing.assert_allclose(
            ps.modes[j], R.geodesic_median(q[ps.mode_labels == j]), atol=1e-8
        )

    seen = {}

    def scorer(rots: np.ndarray, trans: np.ndarray) -> np.ndarray:
        seen["shapes"] = (rots.shape, trans.shape)
        return np.array([0.1, 0.7])

    ps2 = P.analyze_hypotheses(q, d, [64.0, 60.0], K, mode_scorer=scorer)
    assert seen["shapes"] == ((2, 4), (2, 3))
    assert ps2.best_mode == 1 and ps2.translation_m[2] == pytest.approx(0.8)
    with pytest.raises(ValueError, match="mode_scorer"):
        P.analyze_hypotheses(q, d, [64.0, 60.0], K, mode_scorer=lambda r, t: [1.0])


def test_frozen_readonly_matrix_and_transform(q0: np.ndarray, rng: np.random.Generator) -> None:
    q = about_axis([1, 0, 0], np.repeat([0.0, np.pi], 10), q0)
    ps = P.analyze_hypotheses(q, np.full(20, 0.5), [64.0, 60.0], K)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ps.best_mode = 1  # type: ignore[misc]
    with pytest.raises(ValueError):
        ps.hypotheses[0, 0] = 2.0
    t_cam_obj = ps.as_matrix()
    np.testing.assert_allclose(t_cam_obj[:3, :3], R.quat_to_matrix(ps.rotation))
    g = R.to_upper_hemisphere(rng.normal(size=4))
    t_world_cam = np.eye(4)
    t_world_cam[:3, :3] = R.quat_to_matrix(g)
    t_world_cam[:3, 3] = [0.1, -0.2, 1.0]
    w = ps.transformed(t_world_cam)
    assert w.frame == "world"
    np.testing.assert_allclose(w.as_matrix(), t_world_cam @ t_cam_obj, atol=1e-12)
    np.testing.assert_allclose(w.axis, t_world_cam[:3, :3] @ ps.axis, atol=1e-12)
    np.testing.assert_allclose(w.singular_values, ps.singular_values)
    assert R.geodesic_distance(w.hypotheses, R.quat_multiply(g, ps.hypotheses)).max() < 1e-12


def test_validation(q0: np.ndarray) -> None:
    q = np.tile(q0, (5, 1))
    with pytest.raises(ValueError, match="depths_m"):
        P.analyze_hypotheses(q, np.ones(4), [0.0, 0.0], K)
    with pytest.raises(ValueError, match="depths_m"):
        P.analyze_hypotheses(q, -np.ones(5), [0.0, 0.0], K)
    with pytest.raises(ValueError, match="quats"):
        P.analyze_hypotheses(np.zeros((5, 4)), np.ones(5), [0.0, 0.0], K)
    with pytest.raises(ValueError, match="K must"):
        P.analyze_hypotheses(q, np.ones(5), [0.0, 0.0], np.eye(2))
    ps = P.analyze_hypotheses(q, np.ones(5), [0.0, 0.0], K)
    with pytest.raises(ValueError, match="axis"):
        dataclasses.replace(ps, axis=np.zeros(2))
    with pytest.raises(ValueError, match="best_mode"):
        dataclasses.replace(ps, best_mode=3)


@pytest.mark.parametrize("ambiguous_set", [False, True])
def test_analysis_result_is_read_only_and_never_aliases_inputs(
    ambiguous_set: bool, rng: np.random.Generator, q0: np.ndarray
) -> None:
    """analyze_hypotheses builds its PoseSet without __post_init__'s copies (the fast path):
    the result must still be read-only, typed, and independent of the caller's arrays."""
    if ambiguous_set:
        q = about_axis([0, 0, 1], np.where(np.arange(30) % 2 == 0, 0.0, np.pi), q0)
    else:
        q = noisy(q0, 30, 0.02, rng)
    depths = 0.5 + 0.01 * rng.random(30)
    center = np.array([70.0, 50.0])
    box = np.array([60.0, 40.0, 80.0, 60.0])
    ps = P.analyze_hypotheses(q, depths, center, K, box_xyxy=box, class_id=np.int64(3), score=0.9)
    assert ps.ambiguous is ambiguous_set
    assert type(ps.class_id) is int and type(ps.score) is float and type(ps.best_mode) is int
    assert ps.frame == "camera"
    for f in dataclasses.fields(ps):
        value = getattr(ps, f.name)
        if isinstance(value, np.ndarray):
            assert not value.flags.writeable, f.name
            assert value.dtype in (np.float64, np.int64), f.name
    depths[:] = 9.0
    center[:] = 0.0
    box[:] = 0.0
    assert depths.flags.writeable and center.flags.writeable and box.flags.writeable
    assert np.all(ps.depths_m < 1.0)
    np.testing.assert_array_equal(ps.center_px, [70.0, 50.0])
    np.testing.assert_array_equal(ps.box_xyxy, [60.0, 40.0, 80.0, 60.0])
    # Re-validating through the public constructor accepts every field unchanged.
    again = dataclasses.replace(ps)
    np.testing.assert_array_equal(again.rotation, ps.rotation)


def test_analysis_rejects_bad_box(q0: np.ndarray) -> None:
    with pytest.raises(ValueError, match="box_xyxy"):
        P.analyze_hypotheses(q0[None], [0.5], [64.0, 64.0], K, box_xyxy=[0.0, 1.0, np.nan, 2.0])
