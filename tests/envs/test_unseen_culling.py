"""The RGB renders leave out draws no pixel shows (the skybox behind the floor, the floor's
shadow-map draw) and give the same pixels as drawing everything."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ambigrasp.envs.grasp import GraspEnv
from ambigrasp.envs.rendering import SceneRenderer, sky_hidden, unseen_shadow_planes


def _floor_scene_index(renderer: SceneRenderer, model: mujoco.MjModel) -> int:
    floor = model.geom("floor").id
    scene = renderer._renderer.scene
    geom = int(mujoco.mjtObj.mjOBJ_GEOM)
    return next(
        i
        for i in range(scene.ngeom)
        if scene.geoms[i].objtype == geom and scene.geoms[i].objid == floor
    )


@pytest.mark.parametrize("name", ["box", "cup", "asym_bracket"])
def test_culled_renders_are_the_pixels_of_full_renders(name):
    """On randomised scenes (camera, lights, table, colours) the perception camera's images and
    region-of-interest windows, some reaching past the image, are the same with and without
    the culling, and the culling does leave both draws out there."""
    env = GraspEnv(object=name)
    try:
        r, model = env.renderer, env.scene.model
        windows = np.array(
            [[10.0, 20.0, 60.0, 70.0], [-30.0, -30.0, 40.0, 40.0], [90, 90, 160, 160]]
        )
        for seed in range(3):
            env.reset(seed=seed)
            data = env.scene.data
            r.cull_hidden_sky = False
            full, full_win = r.rgb(data).copy(), r.rgb_windows(data, windows, 96)
            scene = r._renderer.scene
            assert sky_hidden(model, data, scene, r.width / r.height, r.option)
            assert unseen_shadow_planes(model, data, scene) == [_floor_scene_index(r, model)]
            r.cull_hidden_sky = True
            np.testing.assert_array_equal(r.rgb(data), full)
            np.testing.assert_array_equal(r.rgb_windows(data, windows, 96), full_win)
            # The scene's flags are restored after each render.
            assert scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] == 1
    finally:
        env.close()


def test_sky_is_drawn_where_the_view_reaches_past_the_floor():
    """The overview camera sees over the floor's edge: the test says so, and the sky it keeps
    is really in the picture (leaving it out would change pixels)."""
    env = GraspEnv(object="cube", randomize=False)
    try:
        env.reset(seed=0)
        model, data = env.scene.model, env.scene.data
        viewer = SceneRenderer(model, "overview", 64, 64)
        image = viewer.rgb(data)
        scene = viewer._renderer.scene
        assert not sky_hidden(model, data, scene, 1.0, viewer.option)
        scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        assert (viewer._renderer.render() != image).any()
        viewer.close()
    finally:
        env.close()


def test_nothing_is_culled_that_could_show():
    """A reflective material keeps the sky (a mirror could show it); a geom below the floor
    keeps the floor's shadow (it would fall on it)."""
    env = GraspEnv(object="box", randomize=False)
    try:
        env.reset(seed=0)
        model, data, r = env.scene.model, env.scene.data, env.renderer
        r.rgb(data)
        scene = r._renderer.scene
        assert sky_hidden(model, data, scene, 1.0, r.option)
        model.mat_reflectance[0] = 0.3
        assert not sky_hidden(model, data, scene, 1.0, r.option)
        model.mat_reflectance[0] = 0.0
        model.geom_pos[model.geom("parking").id, 2] = -1.0
        mujoco.mj_forward(model, data)
        r.rgb(data)
        assert unseen_shadow_planes(model, data, r._renderer.scene) == []
    finally:
        env.close()


def test_cull_flag_is_checked():
    env = GraspEnv(object="box", randomize=False)
    try:
        with pytest.raises(ValueError, match=r"cull_hidden_sky='yes'; allowed: True or False"):
            SceneRenderer(env.scene.model, "perception", 64, 64, cull_hidden_sky="yes")  # type: ignore[arg-type]
    finally:
        env.close()
