"""Multi-view fusion of world-frame pose sets (ambigrasp.perception.fusion)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ambigrasp.perception import fusion as F
from ambigrasp.perception import poseset as P
from ambigrasp.perception import rotations as R

K = np.array([[120.0, 0.0, 64.0], [0.0, 110.0, 60.0], [0.0, 0.0, 1.0]])
P_OBJ = np.array([0.10, -0.05, 0.02])  # the object's position in the world, metres
DEG = math.pi / 180.0


def camera(rng: np.random.Generator) -> np.ndarray:
    """``T_world_cam`` of a camera at a random orientation with the object ~0.5 m ahead."""
    t = np.eye(4)
    t[:3, :3] = R.quat_to_matrix(R.quat_exp(rng.normal(size=3)))
    t[:3, 3] = P_OBJ - t[:3, :3] @ np.array([0.02, -0.01, 0.5])
    return t


def view(
    q_world: np.ndarray,
    rng: np.random.Generator,
    *,
    class_id: int = 0,
    score: float = 0.9,
    depth_noise_m: float = 0.003,
    depth_bias_m: float = 0.0,
) -> P.PoseSet:
    """A world-frame pose set of hypotheses ``q_world (M, 4)``, seen by a random camera:
    analysed in the camera frame as the envs do, then ``transformed(T_world_cam)``."""
    t_wc = camera(rng)
    q_wc = R.matrix_to_quat(t_wc[:3, :3])
    q_cam = R.quat_multiply(R.quat_conjugate(q_wc), q_world)
    p_cam = t_wc[:3, :3].T @ (P_OBJ - t_wc[:3, 3])
    uv = (K @ p_cam)[:2] / p_cam[2]
    m = q_world.shape[0]
    depths = p_cam[2] + depth_bias_m + rng.normal(scale=depth_noise_m, size=m)
    ps = P.analyze_hypotheses(q_cam, depths, uv, K, class_id=class_id, score=score)
    return ps.transformed(t_wc)


def about(axis: list[float], angles: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``r(theta_i, axis) * q`` for every angle (world-frame turns)."""
    return R.quat_multiply(R.axis_angle_to_quat(np.asarray(axis, float), np.asarray(angles)), q)


def noisy(centers: np.ndarray, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    return R.quat_multiply(R.quat_exp(rng.normal(scale=sigma_rad, size=(len(centers), 3))), centers)


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return R.geodesic_distance(a, b)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(2024)


@pytest.fixture
def q0() -> np.ndarray:
    return R.axis_angle_to_quat(np.array([0.4, -0.2, 0.9]), 0.8)


def cluster(center: np.ndarray, n: int, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    return noisy(np.repeat(center[None, :], n, axis=0), sigma_rad, rng)


def test_arc_and_flip_fuse_to_the_shared_pose(q0: np.ndarray, rng: np.random.Generator) -> None:
    # View 1: a cup with its handle hidden: any turn about the world z axis over 140 deg.
    arc = about([0, 0, 1], np.linspace(-70, 70, 30) * DEG, q0)
    v1 = view(noisy(arc, 1 * DEG, rng), rng)
    # View 2: two poses a half turn about x apart; one of them lies on the arc.
    shared = about([0, 0, 1], 25 * DEG, q0)
    flip = about([1, 0, 0], math.pi, shared)
    v2 = view(
        np.concatenate([cluster(shared, 15, 2 * DEG, rng), cluster(flip, 15, 2 * DEG, rng)]), rng
    )
    assert v1.ambiguous and v2.ambiguous and v2.num_modes == 2

    fused = F.fuse_pose_sets([v1, v2])
    assert fused is not None and fused.frame == "world" and fused.num_hypotheses == 30
    assert not fused.ambiguous and fused.singular_values[1] < 0.1
    assert angle(fused.rotation, shared) < 3 * DEG
    # The flip and the far ends of the arc are gone: every fused hypothesis is near the pose.
    assert np.all(angle(fused.hypotheses, shared) < 30 * DEG)
    assert np.all(angle(fused.hypotheses, flip) > 150 * DEG)
    assert fused.rotation_std_rad < min(v1.rotation_std_rad, v2.rotation_std_rad) / 3
    # Dropping what weighs less than half the best keeps only the core of the shared mode.
    core = F.fuse_pose_sets([v1, v2], min_relative_weight=0.5)
    assert core is not None
    spread = angle(fused.hypotheses, shared).max()
    assert angle(core.hypotheses, shared).max() < min(18 * DEG, 0.85 * spread)
    # The fused set draws from both views' hypotheses.
    from_v1 = np.min(angle(fused.hypotheses[:, None, :], v1.hypotheses[None]), axis=1) < 1e-9
    assert 0 < from_v1.sum() < 30


def test_symmetric_object_stays_ambiguous(q0: np.ndarray, rng: np.random.Generator) -> None:
    poses = about([0, 0, 1], np.arange(4) * math.pi / 2, q0)  # a 4-fold symmetric object
    views = [view(noisy(np.tile(poses, (8, 1)), 2 * DEG, rng), rng) for _ in range(2)]
    fused = F.fuse_pose_sets(views)
    assert fused is not None and fused.ambiguous and fused.num_modes == 4
    err = angle(fused.modes[:, None, :], poses[None])  # (mode, pose)
    assert np.all(err.min(axis=1) < 3 * DEG)  # each mode is one of the poses ...
    assert sorted(err.argmin(axis=1).tolist()) == [0, 1, 2, 3]  # ... and each pose a mode
    np.testing.assert_allclose(fused.mode_weights, 0.25, atol=0.1)
    assert abs(fused.axis @ [0, 0, 1]) > 0.99


def test_an_outlier_view_does_not_wipe_out_the_consensus(
    q0: np.ndarray, rng: np.random.Generator
) -> None:
    a, b = (view(cluster(q0, 30, 2 * DEG, rng), rng) for _ in range(2))
    far = about([0.6, 0.8, 0], 100 * DEG, q0)
    c = view(cluster(far, 30, 2 * DEG, rng), rng)
    fused = F.fuse_pose_sets([a, b, c])
    pair = F.fuse_pose_sets([a, b])
    assert fused is not None and pair is not None
    assert not fused.ambiguous and angle(fused.rotation, q0) < 2 * DEG
    assert np.all(angle(fused.hypotheses, q0) < 10 * DEG)
    assert angle(fused.rotation, pair.rotation) < 0.5 * DEG

    # Why: with the floor the outlier view is a constant factor on the consensus candidates;
    # with (almost) none its kernel's far tail tilts their weights towards it.
    cand = np.concatenate([a.hypotheses, b.hypotheses])

    def tilt(floor: float) -> float:
        three = F.fused_log_density([a.hypotheses, b.hypotheses, c.hypotheses], cand, floor=floor)
        two = F.fused_log_density([a.hypotheses, b.hypotheses], cand, floor=floor)
        return float(np.ptp(three - two))

    assert tilt(F.DEFAULT_FLOOR) < 0.01
    assert tilt(1e-200) > 0.3


def test_views_that_contradict_each_other_keep_both(
    q0: np.ndarray, rng: np.random.Generator
) -> None:
    other = about([1, 0, 0], 90 * DEG, q0)
    fused = F.fuse_pose_sets(
        [view(cluster(q0, 20, 2 * DEG, rng), rng), view(cluster(other, 20, 2 * DEG, rng), rng)]
    )
    assert fused is not None and fused.ambiguous and fused.num_modes == 2
    err = angle(fused.modes[:, None, :], np.stack([q0, other])[None])
    assert np.all(err.min(axis=1) < 3 * DEG) and sorted(err.argmin(axis=1).tolist()) == [0, 1]


@pytest.mark.parametrize("kind", ["one mode", "two modes", "uneven"])
def test_a_single_view_gives_back_its_own_set(
    kind: str, q0: np.ndarray, rng: np.random.Generator
) -> None:
    centers = np.stack([q0, about([0, 1, 0], math.pi, q0)])[: 1 if kind == "one mode" else 2]
    hyps = noisy(np.tile(centers, (12, 1)), 2 * DEG, rng)
    if kind == "uneven":  # a dense mode, a sparse one and stragglers: unequal densities
        centers = np.stack([q0, about([0, 1, 0], math.pi, q0)])
        hyps = np.concatenate(
            [cluster(centers[0], 18, 2 * DEG, rng), cluster(centers[1], 6, 2 * DEG, rng)]
        )
        hyps = np.concatenate([hyps, about([1, 0, 0], [0.6, -0.7], q0)])
    v = view(hyps, rng)
    fused = F.fuse_pose_sets([None, v])
    assert fused is not None
    np.testing.assert_allclose(fused.hypotheses, v.hypotheses, atol=1e-12)
    np.testing.assert_allclose(fused.translations_m, v.translations_m, atol=1e-12)
    np.testing.assert_allclose(fused.depths_m, v.depths_m, atol=1e-12)
    assert fused.ambiguous == v.ambiguous and fused.num_modes == v.num_modes
    assert fused.num_modes >= len(centers)
    np.testing.assert_array_equal(fused.mode_labels, v.mode_labels)
    np.testing.assert_allclose(fused.singular_values, v.singular_values, atol=1e-9)
    assert angle(fused.rotation, v.rotation) < 1e-6
    assert np.all(angle(fused.modes, v.modes) < 1e-6)
    np.testing.assert_allclose(fused.translation_m, v.translation_m, atol=1e-12)
    assert fused.rotation_std_rad == pytest.approx(v.rotation_std_rad, abs=1e-6)
    assert (fused.class_id, fused.score) == (v.class_id, v.score)


def test_none_views_are_skipped(q0: np.ndarray, rng: np.random.Generator) -> None:
    a, b = (view(cluster(q0, 20, 3 * DEG, rng), rng) for _ in range(2))
    with_none = F.fuse_pose_sets([None, a, None, b])
    plain = F.fuse_pose_sets([a, b])
    assert with_none is not None and plain is not None
    np.testing.assert_allclose(with_none.hypotheses, plain.hypotheses, atol=1e-12)
    np.testing.assert_allclose(with_none.rotation, plain.rotation, atol=1e-12)
    assert F.fuse_pose_sets([None, None]) is None


def test_translation_is_the_views_robust_median(q0: np.ndarray, rng: np.random.Generator) -> None:
    good = [view(cluster(q0, 20, 2 * DEG, rng), rng, depth_noise_m=0.002) for _ in range(3)]
    wrong = view(cluster(q0, 20, 2 * DEG, rng), rng, depth_bias_m=0.15)  # 15 cm too deep
    fused = F.fuse_pose_sets([*good, wrong])
    assert fused is not None
    assert np.linalg.norm(fused.translation_m - P_OBJ) < 0.01
    assert np.linalg.norm(wrong.translation_m - P_OBJ) > 0.14
    np.testing.assert_allclose(fused.mode_translations_m, fused.translation_m[None, :])
    np.testing.assert_allclose(fused.as_matrix()[:3, 3], fused.translation_m)
    two = F.fuse_pose_sets(good[:2])
    assert two is not None
    np.testing.assert_allclose(
        two.translation_m, 0.5 * (good[0].translation_m + good[1].translation_m), atol=1e-12
    )


def test_signs_flipped_across_w_zero_fuse_the_same(rng: np.random.Generator) -> None:
    # Half turns: w ~ 0, so the noisy hypotheses straddle the hemisphere boundary.
    half = R.axis_angle_to_quat(np.array([0.2, 0.9, -0.4]), math.pi)
    a = view(cluster(half, 20, 3 * DEG, rng), rng)
    b = view(cluster(half, 20, 3 * DEG, rng), rng)
    assert np.any(np.abs(b.hypotheses[:, 0]) < 0.05)
    signs = np.where(np.arange(20) % 2 == 0, -1.0, 1.0)
    a_flipped = dataclasses.replace(a, hypotheses=a.hypotheses * signs[:, None])
    b_flipped = dataclasses.replace(b, hypotheses=-b.hypotheses)
    ref = F.fuse_pose_sets([a, b])
    flipped = F.fuse_pose_sets([a_flipped, b_flipped])
    assert ref is not None and flipped is not None
    np.testing.assert_allclose(flipped.hypotheses, ref.hypotheses, atol=1e-12)
    assert angle(flipped.rotation, ref.rotation) < 1e-9 and angle(ref.rotation, half) < 3 * DEG
    assert flipped.ambiguous == ref.ambiguous is False


def test_same_input_same_output(q0: np.ndarray, rng: np.random.Generator) -> None:
    poses = about([0, 0, 1], np.arange(2) * math.pi, q0)
    views = [view(noisy(np.tile(poses, (10, 1)), 3 * DEG, rng), rng) for _ in range(3)]
    first, second = F.fuse_pose_sets(views), F.fuse_pose_sets(list(views))
    assert first is not None and second is not None
    for name in ("hypotheses", "modes", "rotation", "translation_m", "mode_weights"):
        np.testing.assert_allclose(getattr(first, name), getattr(second, name), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(first.mode_labels, second.mode_labels)


def test_classes_and_sizes(q0: np.ndarray, rng: np.random.Generator) -> None:
    a = view(cluster(q0, 20, 2 * DEG, rng), rng, class_id=1, score=0.8)
    b = view(cluster(q0, 30, 2 * DEG, rng), rng, class_id=1, score=0.6)
    other = view(cluster(about([1, 0, 0], 90 * DEG, q0), 30, 2 * DEG, rng), rng, class_id=2)
    fused = F.fuse_pose_sets([a, other, b])
    pair = F.fuse_pose_sets([a, b])
    assert fused is not None and pair is not None
    assert fused.class_id == 1 and fused.score == pytest.approx(0.7)
    np.testing.assert_allclose(fused.hypotheses, pair.hypotheses, atol=1e-12)  # class 2 ignored
    assert fused.num_hypotheses == 30  # the largest input M
    np.testing.assert_allclose(fused.box_xyxy, b.box_xyxy)
    np.testing.assert_allclose(fused.center_px, b.center_px)
    tie = F.fuse_pose_sets([a, other])  # one view each: the higher score wins
    assert tie is not None and tie.class_id == 2
    seven = F.fuse_pose_sets([a, b], num_hypotheses=7)
    assert seven is not None and seven.num_hypotheses == 7
    assert angle(seven.rotation, q0) < 2 * DEG


def test_mode_scorer_picks_the_best_mode(q0: np.ndarray, rng: np.random.Generator) -> None:
    poses = about([0, 0, 1], [0.0, math.pi], q0)
    views = [view(noisy(np.tile(poses, (10, 1)), 2 * DEG, rng), rng) for _ in range(2)]
    seen: list[np.ndarray] = []

    def prefer_pose_1(modes: np.ndarray, t: np.ndarray) -> np.ndarray:
        seen.append(t)
        return -angle(modes, poses[1])

    fused = F.fuse_pose_sets(views, mode_scorer=prefer_pose_1)
    assert fused is not None and fused.num_modes == 2
    assert angle(fused.rotation, poses[1]) < 3 * DEG
    np.testing.assert_allclose(seen[0], np.repeat(fused.translation_m[None], 2, axis=0))
    assert np.all(np.isfinite(fused.mode_scores))


def test_invalid_input_is_named(q0: np.ndarray, rng: np.random.Generator) -> None:
    good = view(cluster(q0, 10, 2 * DEG, rng), rng)
    cam = dataclasses.replace(good, frame="camera")
    with pytest.raises(ValueError, match=r"pose_sets\[1\]\.frame='camera'"):
        F.fuse_pose_sets([good, cam])
    with pytest.raises(ValueError, match=r"pose_sets\[0\] is a str"):
        F.fuse_pose_sets(["view"])  # type: ignore[list-item]
    with pytest.raises(ValueError, match="empty"):
        F.fuse_pose_sets([])
    with pytest.raises(ValueError, match="sequence"):
        F.fuse_pose_sets(good)  # type: ignore[arg-type]
    bad: list[tuple[dict[str, object], str]] = [
        ({"num_hypotheses": 0}, "num_hypotheses=0"),
        ({"num_hypotheses": 2.5}, "num_hypotheses=2.5"),
        ({"bandwidth_rad": 0.0}, "bandwidth_rad must be in"),
        ({"floor": 1.0}, "floor must be in"),
        ({"floor": 0.0}, "floor must be in"),
        ({"threshold": 0.9}, "threshold must be in"),
        ({"mode_bandwidth_rad": -1.0}, "mode_bandwidth_rad=-1.0"),
        ({"min_relative_weight": 1.0}, "min_relative_weight=1.0"),
    ]
    for kwargs, message in bad:
        with pytest.raises(ValueError, match=message):
            F.fuse_pose_sets([good], **kwargs)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="candidates"):
        F.fused_log_density([good.hypotheses], np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"view_quats\[1\]"):
        F.fused_log_weights([good.hypotheses, np.zeros((2, 4))], good.hypotheses)
    with pytest.raises(ValueError, match="non-empty"):
        F.fused_log_weights([], good.hypotheses)


def test_view_density_is_normalised_on_so3(q0: np.ndarray, rng: np.random.Generator) -> None:
    hyps = noisy(np.tile(about([0, 0, 1], [0.0, 1.0], q0), (5, 1)), 0.1, rng)
    uniform = rng.normal(size=(100_000, 4))  # normalised Gaussians: Haar-distributed rotations
    for bw_deg in (12.0, 30.0):
        dens = np.exp(F.fused_log_density([hyps], uniform, bandwidth_rad=bw_deg * DEG, floor=1e-9))
        assert dens.mean() == pytest.approx(1.0, rel=0.03)
    # Closed form: exp(-k/2) (I0(k/2) - I1(k/2)) with k = 1 / (2 sin^2(bw / 2)).
    special = pytest.importorskip("scipy.special")
    for bw_deg in (0.5, 5.0, 12.0, 90.0, 180.0):
        half_k = 0.25 / math.sin(0.5 * bw_deg * DEG) ** 2
        exact = special.i0e(half_k) - special.i1e(half_k)
        assert F.kernel_mass(bw_deg * DEG) == pytest.approx(exact, rel=1e-9)


def test_log_weights(q0: np.ndarray, rng: np.random.Generator) -> None:
    a = cluster(q0, 12, 2 * DEG, rng)
    b = cluster(about([1, 0, 0], 0.05, q0), 8, 2 * DEG, rng)
    cand = np.concatenate([a, b])
    one = F.fused_log_weights([a], a)
    np.testing.assert_allclose(one, -math.log(12), atol=1e-12)  # one view: all equal
    for importance in (True, False):
        lw = F.fused_log_weights([a, b], cand, importance=importance)
        assert lw.shape == (20,) and np.exp(lw).sum() == pytest.approx(1.0)
    plain = F.fused_log_weights([a, b], cand, importance=False)
    dens = F.fused_log_density([a, b], cand)
    np.testing.assert_allclose(plain - plain.max(), dens - dens.max(), atol=1e-9)
    # The fused density is highest between the two clusters, lowest far from it.
    mid = angle(cand, about([1, 0, 0], 0.025, q0))
    assert dens[np.argmin(mid)] > dens[np.argmax(mid)]
