"""Region-of-interest renders (``SceneRenderer.rgb_windows``): a window drawn natively at a
finer resolution has the pixels of the matching crop of a full render at that resolution."""

from __future__ import annotations

import numpy as np
import pytest

from ambigrasp.envs.grasp import GraspEnv
from ambigrasp.envs.rendering import SceneRenderer


@pytest.fixture(scope="module")
def env():
    e = GraspEnv(object="marked_cylinder", perception="oracle", ground_truth=False)
    e.reset(seed=3)
    yield e
    e.close()


@pytest.fixture(scope="module")
def fine(env):
    """The same camera at 4x the linear resolution (512 px)."""
    r = SceneRenderer(env.scene.model, env.renderer.camera, 512, 512)
    yield r
    r.close()


def _object_window(env) -> tuple[float, ...]:
    """A 32 px window of the 128 px image around the object (on the 4x grid)."""
    geoms = list(env.scene.handles[env.object_name].visual_geom_ids.values())
    rows, cols = np.nonzero(env.renderer.silhouette(env.scene.data, geoms))
    cy, cx = int(rows.mean()), int(cols.mean())
    return (cx - 16.0, cy - 16.0, cx + 16.0, cy + 16.0)


@pytest.mark.parametrize("where", ["object", "partly outside"])
def test_a_window_render_is_the_crop_of_a_finer_render(env, fine, where):
    window = _object_window(env) if where == "object" else (-8.0, 100.0, 24.0, 132.0)
    r = env.renderer
    assert (r.width, r.height) == (128, 128)
    got = r.rgb_windows(env.scene.data, [window], 128)
    assert got.shape == (1, 128, 128, 3) and got.dtype == np.uint8
    full = fine.rgb(env.scene.data).astype(np.int16)
    x0, y0, x1, y1 = (int(4 * v) for v in window)
    inside = slice(max(y0, 0), min(y1, 512)), slice(max(x0, 0), min(x1, 512))
    crop = full[inside]
    tile = got[0].astype(np.int16)[
        max(-y0, 0) : max(-y0, 0) + crop.shape[0], max(-x0, 0) : max(-x0, 0) + crop.shape[1]
    ]
    diff = np.abs(tile - crop)
    assert crop.size > 0 and diff.mean() < 0.5, diff.mean()
    assert np.mean(diff > 8) < 0.005
    if where != "object":
        return
    # And it is not the 128 px image upsampled: that loses the object's fine detail.
    coarse = r.rgb(env.scene.data).astype(np.int16)
    up = np.repeat(np.repeat(coarse, 4, axis=0), 4, axis=1)[inside]
    assert np.abs(up - crop).mean() > 2 * diff.mean() + 0.5


def test_several_windows_match_one_at_a_time_and_leave_the_image_alone(env):
    r = env.renderer
    image = r.rgb(env.scene.data)
    windows = np.array([[30.0, 40.0, 70.0, 80.0], [50.5, 60.25, 66.5, 76.25], [0, 0, 128, 128]])
    many = r.rgb_windows(env.scene.data, windows, 64)
    for k, w in enumerate(windows):
        one = r.rgb_windows(env.scene.data, w[None], 64)[0]
        # Tiles at other places of the buffer rasterise alike up to a level of rounding.
        assert np.abs(many[k].astype(int) - one.astype(int)).max() <= 2
    # The whole image as a window at its own size is the image itself (up to rounding).
    whole = r.rgb_windows(env.scene.data, windows[2:], 128)[0]
    assert np.abs(whole.astype(int) - image.astype(int)).mean() < 0.5
    # The narrowed frustum is put back: the next full render is the same image.
    np.testing.assert_array_equal(r.rgb(env.scene.data), image)


@pytest.mark.parametrize(
    ("windows", "size", "match"),
    [
        ([[0, 0, 10, 20]], 32, "square windows"),
        ([[10, 0, 0, 10]], 32, "square windows"),
        ([[0, 0, np.nan, 10]], 32, "finite"),
        ([0, 0, 10, 10], 32, r"finite \(N, 4\)"),
        ([[0, 0, 10, 10]], 4, r"size=4; allowed: 8\.\.\d+"),
        ([[0, 0, 10, 10]], 5000, r"size=5000; allowed: 8\.\.\d+ .*window_px"),
        ([[0, 0, 10, 10]], 32.0, "an int"),
    ],
)
def test_bad_windows_name_the_value(env, windows, size, match):
    with pytest.raises(ValueError, match=match):
        env.renderer.rgb_windows(env.scene.data, windows, size)


def test_window_px_makes_room_for_larger_windows(env):
    r = SceneRenderer(env.scene.model, env.renderer.camera, 128, 128, window_px=256)
    try:
        out = r.rgb_windows(env.scene.data, [[32.0, 32.0, 96.0, 96.0]] * 3, 256)
        assert out.shape == (3, 256, 256, 3)
        assert np.abs(out[0].astype(int) - out[2].astype(int)).max() <= 2
    finally:
        r.close()
    with pytest.raises(ValueError, match="window_px"):
        SceneRenderer(env.scene.model, env.renderer.camera, 128, 128, window_px=-1)
