"""Offscreen rendering through ``mujoco.Renderer``: RGB, depth and segmentation.

The GL backend follows ``MUJOCO_GL`` (``egl`` by default on Linux, set in
``ambigrasp.envs`` before MuJoCo is imported). Rendering settings are chosen for software
rasterisers (Mesa llvmpipe): a 512 shadow map and no multisampling, set in the scene MJCF.
RGB renders leave out two draws no pixel shows: the skybox pass wherever the view cannot show
the sky (every ray of the frustum ends on an opaque plane, the floor, before the far clip;
:func:`sky_hidden`), and the floor's draw into the shadow map (nothing lies below the floor to
receive its shadow; :func:`unseen_shadow_planes`). On llvmpipe the 512 x 512 shadow map is most
of a 128 px render's cost and the floor covers much of it; the pixels are the same either way.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator, Sequence

import mujoco
import numpy as np

from ambigrasp.envs._gl import RenderSetupError, setup_error
from ambigrasp.envs.camera import CameraPose, intrinsics_from_fovy

__all__ = ["RenderSetupError", "SceneRenderer"]


_GL_PID: int | None = None
"""The process that created this module's first GL context (None: none yet)."""


class SceneRenderer:
    """One offscreen renderer bound to a model and a camera.

    Args:
        model: the compiled model.
        camera: camera name.
        width, height: image size in pixels.
        window_px: the largest :meth:`rgb_windows` side wanted (the offscreen buffer is made
            at least this large; 0: the image size).
        cull_hidden_sky: leave out of an RGB render (:meth:`rgb`, :meth:`rgb_windows`) the
            draws whose pixels cannot be seen: the skybox pass when :func:`sky_hidden` proves
            the view cannot show it, and the floor's shadow-map draw
            (:func:`unseen_shadow_planes`). The same pixels at about two thirds of the cost on
            a software rasteriser; False draws everything.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: str,
        width: int,
        height: int,
        window_px: int = 0,
        cull_hidden_sky: bool = True,
    ):
        if not (16 <= width <= 1024 and 16 <= height <= 1024):
            raise ValueError(f"image size must be within 16..1024 px, got {width}x{height}")
        if (
            isinstance(window_px, bool)
            or not isinstance(window_px, int)
            or not 0 <= window_px <= 1024
        ):
            raise ValueError(f"window_px={window_px!r}; allowed: an int in 0..1024")
        if not isinstance(cull_hidden_sky, bool):
            raise ValueError(f"cull_hidden_sky={cull_hidden_sky!r}; allowed: True or False")
        self.cull_hidden_sky = cull_hidden_sky
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width, window_px)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), height, window_px)
        # The GL context is created on first use, in the process that renders: a context
        # created before a fork (Gymnasium's AsyncVectorEnv builds a dummy env in the parent
        # with the default "fork" start method) makes EGL hang in the children.
        self._gl: mujoco.Renderer | None = None
        self._gl_pid = 0
        self.model = model
        self.camera = camera
        self.camera_id = model.camera(camera).id
        self.width = width
        self.height = height
        self.option = mujoco.MjvOption()
        self._group_options: dict[tuple[int, ...], mujoco.MjvOption] = {}
        self._closed = False

    @property
    def K(self) -> np.ndarray:
        """OpenCV intrinsics of the camera at this image size."""
        return intrinsics_from_fovy(
            float(self.model.cam_fovy[self.camera_id]), self.width, self.height
        )

    def camera_pose(self, data: mujoco.MjData) -> CameraPose:
        return CameraPose.from_mujoco(data.cam_xmat[self.camera_id], data.cam_xpos[self.camera_id])

    def _check(self) -> None:
        if self._closed:
            raise RuntimeError("SceneRenderer was closed")

    @property
    def _renderer(self) -> mujoco.Renderer:
        global _GL_PID
        if self._gl is None or self._gl_pid != os.getpid():
            # A context inherited through a fork is not usable here; it is left alone (its
            # owner is the parent) and this process makes its own -- unless the parent had
            # initialised EGL, which then hangs in the child: say so instead of hanging.
            if _GL_PID not in (None, os.getpid()) and os.environ.get("MUJOCO_GL") == "egl":
                raise RuntimeError(
                    f"this process (pid {os.getpid()}) was forked from pid {_GL_PID} after that "
                    "process had rendered with EGL, and EGL cannot be initialised again after a "
                    "fork (it would hang). Start vector envs with the 'forkserver' or 'spawn' "
                    "method (gym.make_vec(..., vector_kwargs={'context': 'forkserver'}); SB3's "
                    "SubprocVecEnv uses forkserver), or render nothing before forking"
                )
            try:
                self._gl = mujoco.Renderer(self.model, height=self.height, width=self.width)
            except Exception as exc:  # MuJoCo raises several types depending on the backend
                raise setup_error(exc) from exc
            self._gl_pid = os.getpid()
            _GL_PID = self._gl_pid
        return self._gl

    def rgb(self, data: mujoco.MjData) -> np.ndarray:
        """RGB image, uint8 (H, W, 3)."""
        self._check()
        r = self._renderer
        r.update_scene(data, self.camera, self.option)
        with self._unseen_culled(data, r.scene, self.width / self.height):
            return r.render()

    @contextlib.contextmanager
    def _unseen_culled(
        self,
        data: mujoco.MjData,
        scene: mujoco.MjvScene,
        aspect: float,
        planes: Sequence[int] | None = None,
    ) -> Iterator[None]:
        """Inside the block the ``scene`` updated from ``data`` leaves out the passes whose pixels no one
        sees, when :attr:`cull_hidden_sky` is on: the skybox where :func:`sky_hidden` proves
        it unseen for a viewport of ``aspect`` (width / height), and the shadow-map draw of
        the planes that :func:`unseen_shadow_planes` finds (or ``planes``, its answer for this
        ``scene`` computed once by a caller that draws it several times: it does not depend
        on the frustum). Restored after."""
        if not self.cull_hidden_sky:
            yield
            return
        flag = mujoco.mjtRndFlag.mjRND_SKYBOX
        before = int(scene.flags[flag])
        if planes is None:
            planes = unseen_shadow_planes(self.model, data, scene)
        if before and sky_hidden(self.model, data, scene, aspect, self.option):
            scene.flags[flag] = 0
        for i in planes:
            scene.geoms[i].castshadow = 0
        try:
            yield
        finally:
            scene.flags[flag] = before
            for i in planes:
                scene.geoms[i].castshadow = 1

    def depth(self, data: mujoco.MjData) -> np.ndarray:
        """Depth along the optical axis in metres, float32 (H, W)."""
        self._check()
        self._renderer.enable_depth_rendering()
        try:
            self._renderer.update_scene(data, self.camera, self.option)
            return self._renderer.render().astype(np.float32)
        finally:
            self._renderer.disable_depth_rendering()

    def segmentation(
        self, data: mujoco.MjData, option: mujoco.MjvOption | None = None
    ) -> np.ndarray:
        """Geom id per pixel, int32 (H, W); -1 where no geom is seen."""
        self._check()
        self._renderer.enable_segmentation_rendering()
        try:
            self._renderer.update_scene(data, self.camera, option or self.option)
            with _id_colours(self._renderer.scene):
                seg = self._renderer.render()
        finally:
            self._renderer.disable_segmentation_rendering()
        ids = seg[..., 0].astype(np.int32)
        ids[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        return ids

    def silhouette(
        self,
        data: mujoco.MjData,
        geom_ids: Iterable[int],
        groups: Iterable[int] | None = None,
    ) -> np.ndarray:
        """Boolean ``(H, W)``: the pixels where one of the model geoms ``geom_ids`` is seen.

        ``np.isin(segmentation(data), geom_ids)`` without its per-render Python work: the id
        colours are decoded through a lookup table of this scene's few geoms, and no
        ``(H, W, 2)`` id image is built. The mode check calls this once per candidate pose.
        Falls back to :meth:`segmentation` if the MuJoCo renderer's internals differ.

        Args:
            data: the state to render.
            geom_ids: the model geoms whose pixels are wanted.
            groups: draw only the geoms of these geom groups (0-5; the others neither show
                nor occlude), e.g. to leave out a table that never occludes the object and
                whose rasterisation is half the cost; None draws what :attr:`option` shows.
        """
        self._check()
        option = self._group_option(groups)
        r = self._renderer
        ctx, rect = getattr(r, "_mjr_context", None), getattr(r, "_rect", None)
        if ctx is None or rect is None or not hasattr(r, "_gl_context"):
            return np.isin(self.segmentation(data, option), list(geom_ids))
        r.update_scene(data, self.camera, option)
        lut = _segid_lut(r.scene, {int(g) for g in geom_ids})
        buf = np.empty((self.height, self.width, 3), dtype=np.uint8)
        with _id_colours(r.scene):
            if r._gl_context:
                r._gl_context.make_current()
            mujoco.mjr_render(rect, r.scene, ctx)
            mujoco.mjr_readPixels(buf, None, rect, ctx)
        mask = _segid_mask(buf, lut)
        return mask[::-1] if r._gl_context else mask

    def silhouette_window(
        self,
        data: mujoco.MjData,
        geom_ids: Iterable[int],
        window: tuple[int, int, int, int],
        groups: Iterable[int] | None = None,
    ) -> np.ndarray:
        """Boolean ``(r1 - r0, c1 - c0)``: :meth:`silhouette` inside the image window
        ``(r0, c0, r1, c1)`` (rows ``r0:r1``, columns ``c0:c1``, clipped to the image); see
        :meth:`silhouette_windows`."""
        return self.silhouette_windows([data], geom_ids, [window], groups)[0]

    def silhouette_windows(
        self,
        datas: Sequence[mujoco.MjData],
        geom_ids: Iterable[int],
        windows: Sequence[tuple[int, int, int, int]],
        groups: Iterable[int] | None = None,
    ) -> list[np.ndarray]:
        """:meth:`silhouette_window` of each state in ``datas`` in its window, drawn side by
        side into the offscreen buffer and read back together.

        Each window is drawn by itself at its own resolution: the camera's frustum is
        narrowed to the window's pixels and the viewport is the window's size, so only its
        pixels are cleared, rasterised and read. The pixels are those that :meth:`silhouette`
        draws there up to the rounding of the narrowed projection (no pixel differed on 300
        random poses of the library's objects). One read-back waits for all the windows that
        fit the buffer at once (four mode-check windows usually do), instead of one wait per
        render. Falls back to cropping :meth:`silhouette` if the MuJoCo renderer's internals
        differ. The mode check draws each candidate in a window around its projected bounds.

        Args:
            datas: the states to draw.
            geom_ids: the model geoms whose pixels are wanted.
            windows: ``(r0, c0, r1, c1)`` per state.
            groups: as :meth:`silhouette`.
        """
        self._check()
        if len(datas) != len(windows):
            raise ValueError(
                f"{len(datas)} datas and {len(windows)} windows; allowed: one window per data"
            )
        clipped = [
            (max(int(r0), 0), max(int(c0), 0), min(int(r1), self.height), min(int(c1), self.width))
            for r0, c0, r1, c1 in windows
        ]
        option = self._group_option(groups)
        r = self._renderer
        ctx = getattr(r, "_mjr_context", None)
        if ctx is None or not hasattr(r, "_gl_context"):
            wanted_list = list(geom_ids)
            return [
                self.silhouette(d, wanted_list, groups)[r0:r1, c0:c1]
                for d, (r0, c0, r1, c1) in zip(datas, clipped, strict=True)
            ]
        wanted = {int(g) for g in geom_ids}
        out: list[np.ndarray] = [np.zeros((0, 0), dtype=bool)] * len(datas)
        fb_w, fb_h = int(ctx.offWidth), int(ctx.offHeight)
        placed: list[tuple[int, int, int, int, int, np.ndarray]] = []  # k, x, y, w, h, lut
        x = y = shelf = 0
        for k, (d, (r0, c0, r1, c1)) in enumerate(zip(datas, clipped, strict=True)):
            h, w = r1 - r0, c1 - c0
            if h <= 0 or w <= 0:
                out[k] = np.zeros((max(h, 0), max(w, 0)), dtype=bool)
                continue
            if x + w > fb_w:  # next shelf
                x, y, shelf = 0, y + shelf, 0
            if y + h > fb_h:  # the buffer is full: read back what it holds
                self._read_windows(ctx, placed, out)
                placed, x, y, shelf = [], 0, 0, 0
            r.update_scene(d, self.camera, option)
            placed.append((k, x, y, w, h, _segid_lut(r.scene, wanted)))
            self._draw_window(r, ctx, (r0, c0, r1, c1), mujoco.MjrRect(x, y, w, h))
            x, shelf = x + w, max(shelf, h)
        self._read_windows(ctx, placed, out)
        return out

    def _draw_window(
        self,
        r: mujoco.Renderer,
        ctx: mujoco.MjrContext,
        window: tuple[int, int, int, int],
        viewport: mujoco.MjrRect,
    ) -> None:
        """Draw the updated scene's id colours of the image ``window`` into ``viewport``."""
        r0, c0, r1, c1 = window
        with _narrowed_frustum(r.scene, self.width, self.height, (c0, r0, c1, r1)):
            with _id_colours(r.scene):
                if r._gl_context:
                    r._gl_context.make_current()
                mujoco.mjr_render(viewport, r.scene, ctx)

    def rgb_windows(
        self, data: mujoco.MjData, windows_xyxy: np.ndarray | Sequence[Sequence[float]], size: int
    ) -> np.ndarray:
        """RGB renders ``(N, size, size, 3)`` uint8 of square windows of the image, each drawn
        natively at ``size`` x ``size`` pixels: a region-of-interest render.

        The camera's frustum is narrowed to each window ``(x0, y0, x1, y1)`` (image pixels of
        this renderer, sub-pixel values allowed; it may reach past the image, where the scene
        goes on) and the viewport is ``size`` pixels wide, so a window of ``w`` image pixels
        is sampled as a ``size / w`` times finer sensor would sample it: the same pixels as
        the matching crop of a render at that finer resolution, up to the rounding of the
        narrowed projection, at about the cost of one ``size``-pixel render. Lights, shadows
        and colours are those of :meth:`rgb`. The windows are tiled into the offscreen buffer
        and read back with one wait per full buffer.

        Raises:
            ValueError: windows that are not finite ``(N, 4)`` with ``x1 > x0``, ``y1 > y0``
                and square (``x1 - x0 == y1 - y0``), or ``size`` outside 8..the offscreen
                buffer's side.
            RuntimeError: a MuJoCo renderer without the internals this needs.
        """
        self._check()
        win = np.asarray(windows_xyxy, dtype=np.float64).reshape(-1, 4)
        if np.ndim(windows_xyxy) != 2 or not np.all(np.isfinite(win)):
            raise ValueError(
                f"windows_xyxy has shape {np.shape(windows_xyxy)}; allowed: finite (N, 4) "
                "x0, y0, x1, y1 image pixels"
            )
        w, h = win[:, 2] - win[:, 0], win[:, 3] - win[:, 1]
        if np.any(w <= 0) or np.any(h <= 0) or not np.allclose(w, h, rtol=1e-6, atol=1e-6):
            raise ValueError(
                f"windows {win[(w <= 0) | (h <= 0) | ~np.isclose(w, h)].tolist()}; allowed: "
                "square windows with x1 > x0 and y1 > y0"
            )
        r = self._renderer
        ctx = getattr(r, "_mjr_context", None)
        if ctx is None or not hasattr(r, "_gl_context"):
            raise RuntimeError(
                "this MuJoCo renderer lacks the context rgb_windows draws into "
                f"(mujoco {mujoco.__version__}); allowed: a mujoco.Renderer with _mjr_context"
            )
        fb_w, fb_h = int(ctx.offWidth), int(ctx.offHeight)
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)):
            raise ValueError(f"size={size!r}; allowed: an int in 8..{min(fb_w, fb_h)}")
        if not 8 <= int(size) <= min(fb_w, fb_h):
            raise ValueError(
                f"size={size}; allowed: 8..{min(fb_w, fb_h)} (the offscreen buffer's side; "
                "construct the renderer with a larger window_px for larger windows)"
            )
        size = int(size)
        out = np.empty((len(win), size, size, 3), dtype=np.uint8)
        per_row, rows = fb_w // size, fb_h // size
        r.update_scene(data, self.camera, self.option)
        if r._gl_context:
            r._gl_context.make_current()
        flipped = bool(r._gl_context)
        # The shadow planes no pixel shows depend on the scene, not on the window's frustum.
        planes = unseen_shadow_planes(self.model, data, r.scene) if self.cull_hidden_sky else ()
        for first in range(0, len(win), per_row * rows):
            chunk = win[first : first + per_row * rows]
            for k, window in enumerate(chunk):
                x, y = (k % per_row) * size, (k // per_row) * size
                with (
                    _narrowed_frustum(r.scene, self.width, self.height, tuple(window)),
                    self._unseen_culled(data, r.scene, 1.0, planes),
                ):
                    mujoco.mjr_render(mujoco.MjrRect(x, y, size, size), r.scene, ctx)
            used_rows = -(-len(chunk) // per_row)
            width = size * min(len(chunk), per_row)
            buf = np.empty((used_rows * size, width, 3), dtype=np.uint8)
            mujoco.mjr_readPixels(buf, None, mujoco.MjrRect(0, 0, width, used_rows * size), ctx)
            for k in range(len(chunk)):
                x, y = (k % per_row) * size, (k // per_row) * size
                tile = buf[y : y + size, x : x + size]
                out[first + k] = tile[::-1] if flipped else tile
        return out

    def _read_windows(
        self,
        ctx: mujoco.MjrContext,
        placed: list[tuple[int, int, int, int, int, np.ndarray]],
        out: list[np.ndarray],
    ) -> None:
        """Read the drawn windows ``placed`` back into ``out`` (one wait for all of them)."""
        if not placed:
            return
        width = max(x + w for _, x, _, w, _, _ in placed)
        height = max(y + h for _, _, y, _, h, _ in placed)
        buf = np.empty((height, width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(buf, None, mujoco.MjrRect(0, 0, width, height), ctx)
        flipped = bool(self._renderer._gl_context)
        for k, x, y, w, h, lut in placed:
            mask = _segid_mask(buf[y : y + h, x : x + w], lut)
            # GL rows count from the bottom.
            out[k] = np.ascontiguousarray(mask[::-1]) if flipped else mask

    def _group_option(self, groups: Iterable[int] | None) -> mujoco.MjvOption:
        """:attr:`option`, or a cached option that shows only the geom ``groups``."""
        if groups is None:
            return self.option
        key = tuple(groups)
        option = self._group_options.get(key)
        if option is None:
            option = mujoco.MjvOption()
            option.geomgroup[:] = 0
            for g in key:
                if not (isinstance(g, (int, np.integer)) and 0 <= g < len(option.geomgroup)):
                    raise ValueError(
                        f"geom group {g!r} is not allowed: groups are ints 0..{len(option.geomgroup) - 1}"
                    )
                option.geomgroup[int(g)] = 1
            self._group_options[key] = option
        return option

    def close(self) -> None:
        if not self._closed:
            if self._gl is not None and self._gl_pid == os.getpid():
                self._gl.close()
            self._gl = None
            self._closed = True

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


def _segid_lut(scene: mujoco.MjvScene, wanted: set[int]) -> np.ndarray:
    """Boolean lookup table over id colours (0 = background, ``segid + 1`` = a scene geom):
    True for the scene geoms drawn for the model geoms ``wanted``."""
    lut = np.zeros(max(scene.ngeom + 2, 256), dtype=bool)
    geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
    for i in range(scene.ngeom):
        g = scene.geoms[i]
        if g.segid >= 0 and g.objtype == geom_type and g.objid in wanted:
            lut[g.segid + 1] = True
    return lut


def _segid_mask(pixels: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """Boolean mask of the id-colour ``pixels`` ``(H, W, 3)`` through :func:`_segid_lut`'s
    ``lut`` (rows as read back: GL's, bottom first)."""
    if lut.size <= 256:  # every id colour fits the red channel
        return lut[pixels[..., 0]]
    seg = pixels.astype(np.int32)
    ids = seg[..., 0] | (seg[..., 1] << 8) | (seg[..., 2] << 16)
    return lut[np.minimum(ids, lut.size - 1)]


@contextlib.contextmanager
def _narrowed_frustum(
    scene: mujoco.MjvScene, width: int, height: int, window_xyxy: tuple[float, ...]
) -> Iterator[None]:
    """Inside the block the scene's cameras see only the image window ``(x0, y0, x1, y1)``
    (pixels of a ``width`` x ``height`` image; sub-pixel and out-of-image values allowed):
    MuJoCo's full-image frustum for that aspect, cut to the window. Restored after."""
    x0, y0, x1, y1 = (float(v) for v in window_xyxy)
    cams = (scene.camera[0], scene.camera[1])
    saved = [(c.frustum_center, c.frustum_width, c.frustum_bottom, c.frustum_top) for c in cams]
    try:
        for c in cams:
            # GL's y runs up, image rows down.
            top, bottom = c.frustum_top, c.frustum_bottom
            half = c.frustum_width if c.frustum_width else 0.5 * width / height * (top - bottom)
            px, py = 2.0 * half / width, (top - bottom) / height
            left = c.frustum_center - half
            c.frustum_center = left + px * 0.5 * (x0 + x1)
            c.frustum_width = px * 0.5 * (x1 - x0)
            c.frustum_top = top - py * y0
            c.frustum_bottom = top - py * y1
        yield
    finally:
        for c, f in zip(cams, saved, strict=True):
            c.frustum_center, c.frustum_width, c.frustum_bottom, c.frustum_top = f


_PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
_DIRECTIONAL = int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
# (numpy compares an array with a pybind11 enum element by element in Python: ints instead)


def _plane_frame(data: mujoco.MjData, geom: int) -> tuple[np.ndarray, np.ndarray]:
    """A plane geom's unit normal (its z axis) and centre, world frame."""
    return data.geom_xmat[geom].reshape(3, 3)[:, 2].astype(np.float64), data.geom_xpos[geom]


def sky_hidden(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    scene: mujoco.MjvScene,
    aspect: float,
    option: mujoco.MjvOption | None = None,
) -> bool:
    """Whether the view of ``scene`` (updated from ``data`` with ``option``), for a viewport
    of ``aspect`` (width / height), cannot show the skybox: every ray of the camera's frustum
    meets one opaque, finite, visible plane geom from its front, beyond the near and before
    the far clip, so something is drawn on every pixel and the skybox pass is overwritten.

    The four corner rays decide it: the frustum's cross-section with the plane is the convex
    hull of their hits, the plane's rectangle is convex and the depth of a point of the plane
    is affine in it, so if the corners hit inside the rectangle and within the clips, every
    ray does. False (draw the sky) for a stereo render, an orthographic camera, or a visible
    reflective material (a mirror could show the sky).
    """
    if scene.stereo != mujoco.mjtStereo.mjSTEREO_NONE:
        return False
    # A mono render draws from the average of the scene's two eye cameras.
    cam = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])
    if cam.orthographic:
        return False
    if model.nmat and model.mat_reflectance.max() > 0:
        return False
    groups = (option or mujoco.MjvOption()).geomgroup
    planes = []
    for g in np.flatnonzero(model.geom_type == _PLANE).tolist():
        mat = int(model.geom_matid[g])
        if (
            groups[int(model.geom_group[g])]
            and model.geom_rgba[g, 3] >= 1.0
            and (mat < 0 or model.mat_rgba[mat, 3] >= 1.0)
            and model.geom_size[g, 0] > 0
            and model.geom_size[g, 1] > 0
        ):
            planes.append(g)
    if not planes:
        return False
    pos = np.asarray(cam.pos, dtype=np.float64)
    fwd = np.asarray(cam.forward, dtype=np.float64)
    up = np.asarray(cam.up, dtype=np.float64)
    right = np.array(  # fwd x up (np.cross costs ~25 us on 3-vectors)
        [
            fwd[1] * up[2] - fwd[2] * up[1],
            fwd[2] * up[0] - fwd[0] * up[2],
            fwd[0] * up[1] - fwd[1] * up[0],
        ]
    )
    near, far = float(cam.frustum_near), float(cam.frustum_far)
    top, bottom = float(cam.frustum_top), float(cam.frustum_bottom)
    half = float(cam.frustum_width) or 0.5 * aspect * (top - bottom)
    centre = float(cam.frustum_center)
    xs = np.array([centre - half, centre - half, centre + half, centre + half])
    ys = np.array([bottom, top, bottom, top])
    # Corner rays, scaled so that their depth along ``fwd`` is 1.
    corners = fwd + (xs[:, None] * right + ys[:, None] * up) / near
    for g in planes:
        normal, origin = _plane_frame(data, int(g))
        height = float(normal @ (pos - origin))  # the camera on the plane's front side
        along = corners @ normal
        if height <= 0 or along.max() >= 0:
            continue
        depth = height / -along  # depth along fwd at which each corner ray meets the plane
        if depth.min() <= near * (1 + 1e-6) or depth.max() >= far * (1 - 1e-6):
            continue
        axes = data.geom_xmat[g].reshape(3, 3)[:, :2]
        local = np.abs((pos + depth[:, None] * corners - origin) @ axes)
        if (local < (1 - 1e-6) * model.geom_size[g, :2]).all():
            return True
    return False


def unseen_shadow_planes(
    model: mujoco.MjModel, data: mujoco.MjData, scene: mujoco.MjvScene
) -> list[int]:
    """Indices into ``scene.geoms`` (updated from ``data``) of the plane geoms whose shadow no
    pixel can show: every shadow-casting light shines on the plane's front side and every
    other geom and site lies wholly in front of it (a box by its exact extent, anything else
    by its bounding sphere), so the plane's shadow falls behind it, where nothing is, and a
    plane does not shadow itself. Their draw into the shadow map can be left out (the floor:
    ~1 ms of a 128 px llvmpipe render)."""
    planes = np.flatnonzero(model.geom_type == _PLANE)
    if planes.size == 0:
        return []
    lit = np.flatnonzero(model.light_castshadow)
    directional = (
        model.light_type[lit] == _DIRECTIONAL
        if hasattr(model, "light_type")
        else model.light_directional[lit].astype(bool)
    )
    rot = data.geom_xmat.reshape(-1, 3, 3)
    rbound = np.where(model.geom_rbound > 0, model.geom_rbound, np.inf)
    site_reach = np.linalg.norm(model.site_size, axis=1)
    found = []
    for g in planes:
        normal, origin = _plane_frame(data, int(g))
        ahead = np.where(
            directional,
            data.light_xdir[lit] @ normal < 0,
            (data.light_xpos[lit] - origin) @ normal > 0,
        )
        if not ahead.all():
            continue
        box = model.geom_type == _BOX
        reach = np.where(
            box, (np.abs(np.einsum("gij,i->gj", rot, normal)) * model.geom_size).sum(1), rbound
        )
        reach[model.geom_type == _PLANE] = np.inf
        heights = (data.geom_xpos - origin) @ normal
        others = np.arange(model.ngeom) != g
        if not (heights[others] > reach[others]).all():
            continue
        if model.nsite and not ((data.site_xpos - origin) @ normal > site_reach).all():
            continue
        found.append(int(g))
    if not found:
        return []
    geom_obj = int(mujoco.mjtObj.mjOBJ_GEOM)
    return [
        i
        for i in range(scene.ngeom)
        if scene.geoms[i].objtype == geom_obj and scene.geoms[i].objid in found
    ]


@contextlib.contextmanager
def _id_colours(scene: mujoco.MjvScene) -> Iterator[None]:
    """Inside the block ``scene`` draws segmentation id colours, without the shadow and skybox
    passes: ids need no shading, and skipping those passes halves the cost. The flags persist
    in the scene, so they are restored after the block for the next RGB render."""
    flags = scene.flags
    saved = flags.copy()
    flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
    flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
    flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
    try:
        yield
    finally:
        flags[:] = saved
