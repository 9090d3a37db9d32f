"""Rendering setup errors and renderer lifetime."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from ambigrasp.envs.grasp import GraspEnv


@pytest.mark.parametrize("backend", ["bogus", "osmesa"])
def test_missing_gl_backend_gives_the_setup_error(backend):
    env = {**os.environ, "MUJOCO_GL": backend}
    code = "import ambigrasp\nfrom ambigrasp.envs.grasp import GraspEnv\nGraspEnv(object='cube').reset(seed=0)"
    r = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd="/", timeout=120
    )
    assert r.returncode != 0
    assert "RenderSetupError" in r.stderr
    assert f"MUJOCO_GL={backend!r}" in r.stderr
    assert "MUJOCO_GL=egl" in r.stderr and "libegl1" in r.stderr


def test_closed_env_releases_its_renderer():
    env = GraspEnv(object="cube", render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    env.close()
    with pytest.raises(RuntimeError, match="SceneRenderer was closed"):
        env.renderer.rgb(env.scene.data)
    env.close()  # closing twice is harmless


def test_segmentation_leaves_rgb_shading_unchanged():
    env = GraspEnv(object="box", randomize=False)
    try:
        env.reset(seed=0)
        before = env.renderer.rgb(env.scene.data).copy()
        seg = env.renderer.segmentation(env.scene.data)
        after = env.renderer.rgb(env.scene.data)
        np.testing.assert_array_equal(before, after)  # shadows and skybox are back
        box_ids = list(env.scene.handles["box"].visual_geom_ids.values())
        assert np.isin(seg, box_ids).sum() > 50
    finally:
        env.close()


def test_silhouette_matches_the_segmentation_render():
    """The mode check's fast silhouette is exactly isin(segmentation, geoms), object by object,
    and leaves the RGB render as it was."""
    env = GraspEnv(object="cup", randomize=False)
    try:
        env.reset(seed=0)
        before = env.renderer.rgb(env.scene.data).copy()
        seg = env.renderer.segmentation(env.scene.data)
        seen = 0
        for name, handle in env.scene.handles.items():
            ids = list(handle.visual_geom_ids.values())
            fast = env.renderer.silhouette(env.scene.data, ids)
            assert fast.dtype == bool and fast.shape == seg.shape
            np.testing.assert_array_equal(fast, np.isin(seg, ids), err_msg=name)
            seen += int(fast.sum())
        assert seen > 50  # the target, at least, is in view
        np.testing.assert_array_equal(env.renderer.rgb(env.scene.data), before)
        assert not env.renderer.silhouette(env.scene.data, []).any()
    finally:
        env.close()


def test_silhouette_of_chosen_geom_groups():
    """``groups`` draws only those geom groups: it equals the segmentation render under an
    option showing them, the table (group 0) then neither shows nor occludes, and the mode
    check's choice of groups leaves out exactly the world body's geoms."""
    import mujoco

    from ambigrasp.envs.estimator_perception import movable_geom_groups

    env = GraspEnv(object="box", randomize=False)
    try:
        env.reset(seed=0)
        model = env.scene.model
        groups = movable_geom_groups(model, env.renderer.option)
        movable = {int(model.geom_group[i]) for i in range(model.ngeom) if model.geom_bodyid[i]}
        assert groups is not None and 0 not in groups and set(groups) <= movable
        option = mujoco.MjvOption()
        option.geomgroup[:] = [int(g in groups) for g in range(len(option.geomgroup))]
        seg = env.renderer.segmentation(env.scene.data, option)
        table = [model.geom("table_top").id]
        assert not np.isin(seg, table).any()
        assert np.isin(env.renderer.segmentation(env.scene.data), table).sum() > 1000
        box = list(env.scene.handles["box"].visual_geom_ids.values())
        fast = env.renderer.silhouette(env.scene.data, box, groups)
        np.testing.assert_array_equal(fast, np.isin(seg, box))
        # The box rests on the table, which never occludes it: the same silhouette either way.
        np.testing.assert_array_equal(fast, env.renderer.silhouette(env.scene.data, box))
        with pytest.raises(ValueError, match=r"geom group 7 is not allowed: groups are ints 0..5"):
            env.renderer.silhouette(env.scene.data, box, (1, 7))
    finally:
        env.close()


_LP_PROBE = (
    "import os, hashlib, numpy as np\n"
    "import ambigrasp\n"
    "from ambigrasp.envs.grasp import GraspEnv\n"
    "env = GraspEnv(object='cup')\n"
    "env.reset(seed=3)\n"
    "img = env.renderer.rgb(env.scene.data)\n"
    "win = env.renderer.rgb_windows(env.scene.data, np.array([[30.0, 30, 70, 70]]), 96)\n"
    "print(os.environ['LP_NUM_THREADS'], hashlib.sha256(img.tobytes() + win.tobytes()).hexdigest())\n"
)


def _lp_probe(lp: str | None) -> tuple[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    env["MUJOCO_GL"] = "egl"
    if lp is not None:
        env["LP_NUM_THREADS"] = lp
    r = subprocess.run(
        [sys.executable, "-c", _LP_PROBE],
        env=env,
        capture_output=True,
        text=True,
        cwd="/",
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    value, digest = r.stdout.split()
    return value, digest


def test_software_rasteriser_threads_default_to_the_calling_thread_and_keep_the_pixels():
    """Importing ambigrasp sets LP_NUM_THREADS=0 (llvmpipe rasterises in the calling thread)
    unless the user set it; the rasteriser's thread count never changes a pixel."""
    default, d0 = _lp_probe(None)
    kept, d2 = _lp_probe("2")
    assert default == "0"
    assert kept == "2"
    assert d0 == d2
