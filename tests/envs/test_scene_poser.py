"""ScenePoser: the scene with one object at a candidate pose, in scratch copies of its state."""

from __future__ import annotations

import numpy as np
import pytest

from ambigrasp.envs.grasp import GraspEnv
from ambigrasp.envs.scene_poser import ScenePoser
from ambigrasp.perception.poseset import analyze_hypotheses
from ambigrasp.perception.rotations import (
    axis_angle_to_quat,
    geodesic_distance,
    matrix_to_quat,
    quat_multiply,
)


@pytest.fixture(scope="module")
def env():
    e = GraspEnv(object="random", perception="oracle")
    e.reset(seed=4, options={"object": "cup"})
    yield e
    e.close()


def _scene_state(env: GraspEnv) -> dict[str, np.ndarray]:
    d, m, cid = env.scene.data, env.scene.model, env.scene.camera_id
    return {
        "qpos": d.qpos.copy(),
        "qvel": d.qvel.copy(),
        "mocap_pos": d.mocap_pos.copy(),
        "mocap_quat": d.mocap_quat.copy(),
        "xpos": d.xpos.copy(),
        "xquat": d.xquat.copy(),
        "geom_xpos": d.geom_xpos.copy(),
        "cam_xpos": d.cam_xpos.copy(),
        "cam_xmat": d.cam_xmat.copy(),
        "light_xpos": d.light_xpos.copy(),
        "model_cam_pos": m.cam_pos[cid].copy(),
        "model_cam_quat": m.cam_quat[cid].copy(),
    }


def _turned(q: np.ndarray, angle: float) -> np.ndarray:
    return quat_multiply(axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), angle), q)


def test_placement_moves_the_object_in_scratch_data_and_leaves_the_scene_untouched(env):
    poser = ScenePoser(env.scene, env.renderer)
    before = _scene_state(env)
    image_before = env.renderer.rgb(env.scene.data)
    t, q = env.scene.object_pose("cup")
    cam = env.renderer.camera_pose(env.scene.data)
    body = env.scene.handles["cup"].body_id

    q2, t2 = _turned(q, 1.3), t + np.array([0.02, -0.01, 0.0])
    d = poser.place("cup", q2, t2)
    assert d is poser.data and d is not env.scene.data
    np.testing.assert_allclose(d.xpos[body], t2, atol=1e-12)
    assert geodesic_distance(d.xquat[body], q2) < 1e-9
    # The rest of the scene (the robot, the camera) is copied as it is.
    np.testing.assert_allclose(d.cam_xpos, env.scene.data.cam_xpos, atol=1e-12)
    hand = env.scene.hand_body_id
    np.testing.assert_allclose(d.xpos[hand], env.scene.data.xpos[hand], atol=1e-12)

    # A camera-frame pose lands where the camera sees it.
    q_cam = quat_multiply(matrix_to_quat(cam.R_world_cam.T), q2)
    d = poser.place_in_camera("cup", q_cam, cam.world_to_cam(t2), cam)
    np.testing.assert_allclose(d.xpos[body], t2, atol=1e-12)
    assert geodesic_distance(d.xquat[body], q2) < 1e-9
    q_w, t_w = poser.world_poses(cam, q_cam[None], cam.world_to_cam(t2)[None])
    np.testing.assert_allclose(t_w[0], t2, atol=1e-12)
    assert geodesic_distance(q_w[0], q2) < 1e-9

    moved = poser.silhouette("cup", d)
    assert moved.any() and not np.array_equal(
        moved, poser.silhouette("cup", poser.place("cup", q, t))
    )
    states = poser.place_each("cup", np.stack([q, q2]), np.stack([t, t2]))
    assert len(states) == 2 and all(s is not env.scene.data and s is not poser.data for s in states)
    np.testing.assert_allclose(states[1].xpos[body], t2, atol=1e-12)
    poser.renders("cup", np.stack([q, q2]), np.stack([t, t2]))
    whole = poser.windowed_silhouettes("cup", np.stack([q, q2]), np.stack([t, t2]), 5)
    # Only the handle's pixels, everything shown drawn: within the whole cup's, same windows.
    handle = env.scene.handles["cup"].visual_geom_ids["handle"]
    part = poser.windowed_silhouettes(
        "cup", np.stack([q, q2]), np.stack([t, t2]), 5, [handle], movable_only=False
    )
    for w, p in zip(whole, part, strict=True):
        assert p.window == w.window and not (p.mask & ~w.mask).any()
    assert any((w.mask & ~p.mask).any() for w, p in zip(whole, part, strict=True))
    with pytest.raises(ValueError, match="are not visual geoms of 'cup'"):  # geom 0: the world's
        poser.windowed_silhouettes("cup", q[None], t[None], 5, [0])
    with poser.camera_at(env.scene.model.cam_pos[env.scene.camera_id] + 0.1, (1.0, 0.0, 0.0, 0.0)):
        poser.silhouette("cup", poser.place("cup", q2, t2))
    q_c0 = quat_multiply(matrix_to_quat(cam.R_world_cam.T), q)
    ps = analyze_hypotheses(q_c0[None], [cam.world_to_cam(t)[2]], [0.0, 0.0], env.renderer.K)
    poser.refine(env.last_image, cam, "cup", ps.refined(q_c0, cam.world_to_cam(t)))

    after = _scene_state(env)
    for k, v in before.items():
        np.testing.assert_array_equal(after[k], v, err_msg=k)
    np.testing.assert_array_equal(env.renderer.rgb(env.scene.data), image_before)


def test_a_pose_placed_twice_renders_identically(env):
    poser = ScenePoser(env.scene, env.renderer)
    t, q = env.scene.object_pose("cup")
    pose = (_turned(q, 0.7), t + np.array([0.0, 0.015, 0.0]))
    first = (poser.rgb(poser.place("cup", *pose)), poser.silhouette("cup"), poser.segmentation())
    poser.place("cup", _turned(q, 2.9), t + np.array([0.03, 0.0, 0.0]))  # something else between
    assert not np.array_equal(poser.silhouette("cup"), first[1])
    again = (poser.rgb(poser.place("cup", *pose)), poser.silhouette("cup"), poser.segmentation())
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert first[1].any() and np.array_equal(first[1], np.isin(first[2], poser.geom_ids("cup")))
    # A batch state holds the same scene as the single placement.
    state = poser.place_each("cup", np.stack([pose[0]]), np.stack([pose[1]]))[0]
    np.testing.assert_array_equal(poser.rgb(state), first[0])


def test_the_table_is_left_out_of_movable_only_silhouettes_without_changing_them(env):
    poser = ScenePoser(env.scene, env.renderer)
    assert poser.silhouette_groups is not None  # the table has a geom group of its own
    t, q = env.scene.object_pose("cup")
    poser.place("cup", q, t)
    np.testing.assert_array_equal(
        poser.silhouette("cup", movable_only=True), poser.silhouette("cup")
    )


def test_bad_object_names_and_renderers_are_refused(env):
    poser = ScenePoser(env.scene, env.renderer)
    allowed = str(list(env.scene.handles))
    q, t = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
    cam = env.renderer.camera_pose(env.scene.data)
    for call in (
        lambda: poser.geom_ids("teapot"),
        lambda: poser.place("teapot", q, t),
        lambda: poser.place_in_camera("teapot", q, t, cam),
        lambda: poser.silhouette("teapot"),
        lambda: poser.renders("teapot", q[None], t[None]),
    ):
        with pytest.raises(ValueError, match="'teapot'") as info:
            call()
        assert allowed in str(info.value)
    with pytest.raises(ValueError, match="3 rotations but 2 positions"):
        poser.place_each("cup", np.tile(q, (3, 1)), np.zeros((2, 3)))
    other = GraspEnv(object="box", perception="oracle")
    try:
        with pytest.raises(ValueError, match="another model"):
            ScenePoser(env.scene, other.renderer)
    finally:
        other.close()
