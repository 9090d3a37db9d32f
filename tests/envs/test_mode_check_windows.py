"""The mode check's silhouettes drawn in windows around each candidate's projected bounds
(``SceneRenderer.silhouette_windows``, ``ScenePoser.windowed_silhouettes``,
``EstimatorPerceiver.mode_silhouettes`` and ``contour_scores``): the same pixels and scores
as full-image renders."""

from __future__ import annotations

import numpy as np
import pytest

from ambigrasp.envs.estimator_perception import SILHOUETTE_MARGIN_PX
from ambigrasp.envs.grasp import GraspEnv
from ambigrasp.perception.rotations import _qmul, matrix_to_quat
from ambigrasp.perception.verify import ContourVerifier


@pytest.fixture(scope="module")
def env():
    e = GraspEnv(object="random", perception="multi", mode_check="contour", ground_truth=False)
    yield e
    e.close()


def _candidates(env: GraspEnv, rng: np.random.Generator, n: int = 4):
    """The true camera-frame pose first, then random rotations near the true position."""
    name = env.object_name
    cam = env.renderer.camera_pose(env.scene.data)
    t_w, q_w = env.scene.object_pose(name)
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[0] = _qmul(matrix_to_quat(cam.R_world_cam.T)[None], q_w[None])[0]
    ts = cam.world_to_cam(t_w) + rng.normal(scale=0.02, size=(n, 3))
    ts[0] = cam.world_to_cam(t_w)
    return name, cam, quats, ts


def _full_silhouettes(env: GraspEnv, cam, name: str, quats, ts) -> list[np.ndarray]:
    """Full-image silhouettes, one render per pose (the check before windows)."""
    poser = env._perceiver.poser
    n = min(len(quats), env._perceiver.max_verified_modes)
    q_world, t_world = poser.world_poses(cam, quats[:n], ts[:n])
    return [
        poser.silhouette(name, poser.place(name, q, t), movable_only=True)
        for q, t in zip(q_world, t_world, strict=True)
    ]


def test_windows_hold_the_full_silhouettes_and_score_as_full_renders(env: GraspEnv) -> None:
    rng = np.random.default_rng(0)
    p = env._perceiver
    differing = drawn = 0
    for seed in range(16):  # two scenes of every object of the library
        env.reset(seed=seed, options={"object": env.object_names[seed % len(env.object_names)]})
        name, cam, quats, ts = _candidates(env, rng)
        sil = p.mode_silhouettes(cam, name, quats, ts)
        full = _full_silhouettes(env, cam, name, quats, ts)
        assert len(sil) == len(full) == 4
        scene_differing = 0
        for s, f in zip(sil, full, strict=True):
            r0, c0, r1, c1 = s.window
            assert s.mask.shape == (r1 - r0, c1 - c0)
            # Nothing of the silhouette lies outside its window ...
            assert f[r0:r1, c0:c1].sum() == f.sum()
            rows, cols = np.flatnonzero(f.any(axis=1)), np.flatnonzero(f.any(axis=0))
            if rows.size:
                # ... and it keeps the margin from every window edge that is not the image's.
                h, w = f.shape
                assert r0 == 0 or rows[0] - r0 >= SILHOUETTE_MARGIN_PX
                assert c0 == 0 or cols[0] - c0 >= SILHOUETTE_MARGIN_PX
                assert r1 == h or r1 - 1 - rows[-1] >= SILHOUETTE_MARGIN_PX
                assert c1 == w or c1 - 1 - cols[-1] >= SILHOUETTE_MARGIN_PX
            scene_differing += int(np.count_nonzero(s.mask != f[r0:r1, c0:c1]))
            drawn += int(f.sum())
        differing += scene_differing
        # The scores: those of the full-image contour check (the windows hold its pixels).
        verifier = ContourVerifier(env.last_image)
        expected = [verifier.score(f) for f in full]
        got = p.contour_scores(env.last_image, sil, len(quats))
        atol = 1e-9 if not scene_differing else 2e-2
        np.testing.assert_allclose(got, expected, rtol=0, atol=atol)
        np.testing.assert_array_equal(p.render_scores(env.last_image, cam, name, quats, ts), got)
    # The narrowed projection rounds differently at most on a pixel's edge now and then.
    assert drawn > 10_000 and differing <= drawn * 1e-4


def test_contour_scores_mark_unrendered_and_empty_modes(env: GraspEnv) -> None:
    env.reset(seed=1, options={"object": "box"})
    p = env._perceiver
    rng = np.random.default_rng(1)
    name, cam, quats, ts = _candidates(env, rng, n=6)
    ts[1] = (0.0, 0.0, -1.0)  # behind the camera: nothing drawn, no contour to agree with
    sil = p.mode_silhouettes(cam, name, quats, ts)
    assert len(sil) == p.max_verified_modes == 4
    assert sil[1].window == (0, 0, env.image_size, env.image_size) and not sil[1].mask.any()
    scores = p.contour_scores(env.last_image, sil, len(quats))
    assert scores[1] == 0.0 and np.all(scores[4:] == -1.0)
    assert np.all((scores[[0, 2, 3]] >= 0.0) & (scores[[0, 2, 3]] <= 1.0))
    assert scores[0] > 0.5  # the true pose's contour follows the image's edges


def test_silhouette_windows_validate_their_arguments(env: GraspEnv) -> None:
    env.reset(seed=2)
    r = env.renderer
    geoms = list(env.scene.handles[env.object_name].visual_geom_ids.values())
    with pytest.raises(ValueError, match="one window per data"):
        r.silhouette_windows([env.scene.data], geoms, [])
    with pytest.raises(ValueError, match="geom group 7"):
        r.silhouette_window(env.scene.data, geoms, (0, 0, 8, 8), groups=[7])
    # Windows are clipped to the image; an empty one gives an empty mask.
    assert r.silhouette_window(env.scene.data, geoms, (-5, -5, 3, 4)).shape == (3, 4)
    assert r.silhouette_window(env.scene.data, geoms, (200, 0, 300, 10)).shape == (0, 10)
    full = r.silhouette(env.scene.data, geoms)
    both = r.silhouette_windows([env.scene.data] * 2, geoms, [(0, 0, 128, 128), (10, 20, 70, 90)])
    assert int(np.count_nonzero(both[0] != full)) <= 2
    assert int(np.count_nonzero(both[1] != full[10:70, 20:90])) <= 2
