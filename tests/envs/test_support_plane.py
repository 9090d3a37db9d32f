"""Perception details of the envs: poses placed on the table top, the detection floor for the
env's single target, and Algorithm 1's ``cluster_unambiguous`` option."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from quat_helpers import axis_quat

from ambigrasp.envs.estimator_perception import (
    EstimatorPerceiver,
    place_on_support,
    support_vertices,
)
from ambigrasp.envs.grasp import GraspEnv
from ambigrasp.envs.objects import load_object
from ambigrasp.envs.planner import rest_tilt_rad
from ambigrasp.envs.scene import sample_resting_pose
from ambigrasp.perception.poseset import analyze_hypotheses
from ambigrasp.perception.rotations import matrix_to_quat, quat_to_matrix

_K = np.array([[100.0, 0.0, 64.0], [0.0, 100.0, 64.0], [0.0, 0.0, 1.0]])


def test_support_vertices_are_the_collision_hull() -> None:
    v = support_vertices("cube")
    assert v.flags.writeable is False and v.shape[1] == 3
    # The cube's collision box: every hull vertex is a corner, at +-half the side on each axis.
    half = np.abs(v).max()
    np.testing.assert_allclose(np.abs(v), half, atol=1e-6)
    assert len(v) == 8


def test_place_on_support_moves_resting_poses_along_the_camera_ray_onto_the_plane() -> None:
    obj = load_object("asym_bracket")
    verts = support_vertices("asym_bracket")
    cam = np.array([0.1, -0.2, 0.6])
    rng = np.random.default_rng(0)
    rests = [sample_resting_pose(obj, rng, 0.05)[1] for _ in range(5)]
    q = np.stack([matrix_to_quat(R) for R in rests])
    tipped = matrix_to_quat(rests[0] @ quat_to_matrix(axis_quat([1.0, 0.0, 0.0], 0.7)))
    q = np.concatenate([q, tipped[None]])  # the last one cannot rest (tilt ~40 deg)
    assert rest_tilt_rad(obj, quat_to_matrix(tipped)) > np.deg2rad(15)
    # World-frame set: hypotheses at assorted wrong depths along rays below the camera.
    targets = np.array([[0.02, 0.01, 0.03]] * 6) + rng.normal(scale=0.01, size=(6, 3))
    positions = cam + rng.uniform(0.7, 1.3, size=6)[:, None] * (targets - cam)
    cam_ps = analyze_hypotheses(q, np.full(6, 0.5), [64.0, 64.0], _K, cluster_unambiguous=True)
    ps = dataclasses.replace(
        cam_ps.transformed(np.eye(4)),
        translations_m=positions,
        mode_translations_m=positions[: cam_ps.num_modes],
        translation_m=positions[0],
    )
    out = place_on_support(ps, obj, 0.0, cam)
    moved = rest_tilt_rad(obj, quat_to_matrix(out.hypotheses)) <= np.deg2rad(15)
    assert moved[:5].all() and not moved[5]
    np.testing.assert_array_equal(out.translations_m[5], positions[5])  # kept: cannot rest
    for quats, before, after in (
        (out.hypotheses[:5], positions[:5], out.translations_m[:5]),
        (out.rotation[None], positions[:1], out.translation_m[None]),
    ):
        lowest = np.einsum("nij,vj->nvi", quat_to_matrix(quats), verts)[..., 2].min(axis=1)
        np.testing.assert_allclose(after[:, 2] + lowest, 0.0, atol=1e-12)  # resting on z = 0
        ray_before = (before - cam) / np.linalg.norm(before - cam, axis=1, keepdims=True)
        ray_after = (after - cam) / np.linalg.norm(after - cam, axis=1, keepdims=True)
        np.testing.assert_allclose(ray_after, ray_before, atol=1e-12)  # the same camera ray
    # Rotations, weights and the flag are untouched.
    np.testing.assert_array_equal(out.hypotheses, ps.hypotheses)
    assert out.ambiguous == ps.ambiguous
    # A ray that does not reach the plane (pointing up) keeps its position.
    up = dataclasses.replace(ps, translation_m=cam + np.array([0.0, 0.0, 0.1]))
    np.testing.assert_array_equal(
        place_on_support(up, obj, 0.0, cam).translation_m, up.translation_m
    )


def test_cluster_unambiguous_takes_the_pose_from_the_checked_mode() -> None:
    def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        w = a[0] * b[0] - a[1:] @ b[1:]
        return np.concatenate(([w], a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:])))

    base = axis_quat([0.2, 0.5, 1.0], 0.4)
    turned = mul(axis_quat([0.0, 0.0, 1.0], np.pi), base)
    rng = np.random.default_rng(1)
    jitter = [axis_quat(rng.normal(size=3), 0.02) for _ in range(20)]

    q = np.stack([mul(j, base) for j in jitter[:12]] + [mul(j, turned) for j in jitter[12:]])
    d = np.full(20, 0.5)
    pick_second = lambda modes, t: np.array([float(abs(m @ turned) > 0.99) for m in modes])  # noqa: E731
    # A threshold above sigma_2 calls the two-mode set unambiguous: the paper's median across
    # both modes lands in the majority whatever the check says; with cluster_unambiguous the
    # mode check picks the minority mode it prefers.
    paper = analyze_hypotheses(q, d, [64.0, 64.0], _K, threshold=0.7, mode_scorer=pick_second)
    ours = analyze_hypotheses(
        q, d, [64.0, 64.0], _K, threshold=0.7, mode_scorer=pick_second, cluster_unambiguous=True
    )
    assert not paper.ambiguous and not ours.ambiguous  # the flag is the PCA test's either way
    assert paper.num_modes == 1 and ours.num_modes == 2
    assert abs(ours.rotation @ turned) > 0.999
    assert abs(paper.rotation @ base) > 0.999
    # A collapsed set forms one mode: the same pose as the paper's median.
    one = q[:12]
    a = analyze_hypotheses(one, d[:12], [64.0, 64.0], _K)
    b = analyze_hypotheses(one, d[:12], [64.0, 64.0], _K, cluster_unambiguous=True)
    assert b.num_modes == 1
    assert abs(float(a.rotation @ b.rotation)) > 1 - 1e-12
    np.testing.assert_allclose(a.translation_m, b.translation_m)


def test_env_perception_rests_the_estimate_on_the_table_and_accepts_low_scores() -> None:
    env = GraspEnv(object="cube", perception="multi", randomize=False)
    flat = GraspEnv(object="cube", perception="multi", randomize=False, support_plane=False)
    try:
        env.reset(seed=0)
        flat.reset(seed=0)
        ps, raw = env._pose_set, flat._pose_set
        assert ps is not None and raw is not None
        lowest = (quat_to_matrix(ps.rotation) @ support_vertices("cube").T)[2].min()
        assert ps.translation_m[2] + lowest == pytest.approx(env.scene.table_top_z, abs=1e-9)
        assert raw.translation_m[2] + lowest != pytest.approx(env.scene.table_top_z, abs=1e-4)
        np.testing.assert_array_equal(ps.hypotheses, raw.hypotheses)  # rotations unchanged
        perceiver = env._perceiver
        assert isinstance(perceiver, EstimatorPerceiver)
        assert perceiver._detector.config.score_threshold == 0.1
        assert perceiver.estimator.config.score_threshold == 0.5
        with pytest.raises(ValueError, match=r"min_score must be in \(0, 1\], got 0.0"):
            EstimatorPerceiver(perceiver.estimator, env, min_score=0.0)
    finally:
        env.close()
        flat.close()
    with pytest.raises(ValueError, match="support_plane must be True or False, got 'yes'"):
        GraspEnv(object="cube", support_plane="yes")  # type: ignore[arg-type]


def test_mode_scores_reach_the_observation() -> None:
    """The mode check's scores of the verified modes (at most 4) are in the observation, slot
    by slot as the modes; the rest of the slots, and oracle perception, carry 0."""
    from ambigrasp.envs.observation import pose_set_observation

    # The cube: more modes than the 4 the mode check verifies (the box has exactly its 4).
    env = GraspEnv(object="cube", perception="multi", randomize=False)
    oracle = GraspEnv(object="cube", randomize=False)
    try:
        obs, _ = env.reset(seed=0)
        ps = env._pose_set
        assert ps is not None and ps.num_modes > 4
        checked = np.isfinite(ps.mode_scores) & (ps.mode_scores >= 0)
        assert checked.sum() == 4 and np.all(ps.mode_scores[~checked] == -1.0)
        assert ps.mode_scores[ps.best_mode] == ps.mode_scores.max()
        order = np.argsort(-ps.mode_weights, kind="stable")[:8]
        expected = np.clip(ps.mode_scores[order], 0.0, 1.0).astype(np.float32)
        np.testing.assert_array_equal(obs["mode_scores"][: len(order)], expected)
        assert env.observation_space.contains(obs)
        again = pose_set_observation(ps, len(env.class_names))
        np.testing.assert_array_equal(again["mode_scores"], obs["mode_scores"])
        o_obs, _ = oracle.reset(seed=0)
        assert np.all(o_obs["mode_scores"] == 0.0) and np.isnan(oracle._pose_set.mode_scores).all()
    finally:
        env.close()
        oracle.close()


def test_photometric_mode_check_in_the_env() -> None:
    """The env's photometric check renders the whole scene with the object at each of the
    first ``max_verified_modes`` modes: at the true pose the render *is* the camera image."""
    from ambigrasp.perception.poseset import ModeCheck

    env = GraspEnv(object="asym_bracket", perception="multi", randomize=False)
    try:
        env.reset(seed=0)
        base = env._perceiver
        assert isinstance(base, EstimatorPerceiver)
        p = EstimatorPerceiver(base.estimator, env, mode_check="photometric")
        assert p.estimator.config.mode_check == "photometric"
        image, cam = env._last_image, env.renderer.camera_pose(env.scene.data)
        t_w, q_w = env.scene.object_pose("asym_bracket")
        r_cw = cam.R_world_cam.T
        q_cam = matrix_to_quat(r_cw @ quat_to_matrix(q_w))
        t_cam = r_cw @ (np.asarray(t_w) - cam.t_world_cam)
        turns = [
            matrix_to_quat(quat_to_matrix(axis_quat([0, 0, 1], a)) @ quat_to_matrix(q_cam))
            for a in (1.5, 2.5, 3.0, 0.8, 2.0)
        ]
        quats = np.stack([turns[0], q_cam, *turns[1:]])
        ts = np.repeat(t_cam[None], 6, axis=0)
        check = p.photometric_scores(image, cam, "asym_bracket", quats, ts)
        assert isinstance(check, ModeCheck)
        scores, sim = np.asarray(check.scores), np.asarray(check.similarity)
        assert scores[1] == pytest.approx(1.0, abs=1e-9) and int(np.argmax(scores)) == 1
        assert np.all(scores[:4] < 1.0 + 1e-12) and np.all(scores[4:] == -1.0)  # 4 rendered
        assert np.isnan(sim[4:]).all() and np.isnan(sim[:, 4:]).all()
        np.testing.assert_allclose(sim[:4, :4], sim[:4, :4].T)
        assert np.all(sim[:4, :4] <= 1.0) and np.all(np.diag(sim[:4, :4]) == 1.0)
        # Contour on an estimator set up for the render test falls back to the PCA test.
        render_est = base.estimator.replace(mode_check="photometric", ambiguity_test="render")
        contour = EstimatorPerceiver(render_est, env, mode_check="contour")
        assert contour.estimator.config.ambiguity_test == "pca"
        assert EstimatorPerceiver(render_est, env).mode_check == "photometric"
        with pytest.raises(ValueError, match="mode_check='edges'; allowed"):
            EstimatorPerceiver(base.estimator, env, mode_check="edges")
    finally:
        env.close()


def test_env_mode_check_option() -> None:
    """``mode_check="photometric"`` reaches the env's perceiver, with the shipped checkpoint's
    render test: the asymmetric bracket is seen as unambiguous; the default is the paper's
    contour check with the PCA test."""
    photometric = GraspEnv(object="asym_bracket", perception="multi", mode_check="photometric")
    default = GraspEnv(object="asym_bracket", perception="multi")
    try:
        obs, _ = photometric.reset(seed=0)
        p = photometric._perceiver
        assert isinstance(p, EstimatorPerceiver)
        assert (p.mode_check, p.estimator.config.ambiguity_test) == ("photometric", "render")
        assert obs["ambiguity"][0] == 0.0 and photometric._pose_set.equivalent_modes == ()
        d = default._perceiver
        assert isinstance(d, EstimatorPerceiver)
        assert (d.mode_check, d.estimator.config.ambiguity_test) == ("contour", "pca")
    finally:
        photometric.close()
        default.close()
    with pytest.raises(ValueError, match="mode_check must be one of"):
        GraspEnv(object="cube", mode_check="shiny")


def test_env_refine_pose_option() -> None:
    """``refine_pose=True`` refines the chosen pose by render-and-compare: on the box, the
    median translation error over five scenes more than halves (the table-top placement is
    off so the refined depth is what is measured)."""
    errors = {}
    for refine in (False, True):
        env = GraspEnv(
            object="box", perception="multi", support_plane=False, refine_pose=refine,
            mode_check="photometric",
        )  # fmt: skip
        try:
            assert env._perceiver.refine is refine
            errs = []
            for seed in range(5):
                env.reset(seed=seed)
                t_true, _ = env.scene.object_pose("box")
                errs.append(float(np.linalg.norm(env._pose_set.translation_m - t_true)))
            errors[refine] = float(np.median(errs))
        finally:
            env.close()
    # The pose stage's own translation is ~3 mm off here (the SSD branch's was several times
    # that); refinement takes it to ~1 mm.
    assert errors[True] < errors[False] / 2 and errors[True] < 0.002
    with pytest.raises(ValueError, match="refine_pose must be True or False"):
        GraspEnv(object="cube", refine_pose="yes")  # type: ignore[arg-type]
