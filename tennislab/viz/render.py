"""Headless rendering of any compiled MjModel along a sequence of states, to MP4 and PNG.

A state per frame is the model's qpos and the positions of its mocap bodies (the visual ball);
an optional trail point per frame (usually the ball) leaves a fading trail of its last frames.
MP4s are H.264 yuv420p (plays everywhere), written through imageio-ffmpeg; PNGs through Pillow.
Both are written atomically: a failed or interrupted render leaves no file behind.
"""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path
from typing import Iterator, Sequence

import imageio_ffmpeg
import mujoco
import numpy as np
from PIL import Image
from tqdm import tqdm

from tennislab.court.scene import BALL_RADIUS
from tennislab.errors import UserError
from tennislab.io import atomic_path
from tennislab.viz import gl
from tennislab.viz.cameras import Camera

PROGRESS_MIN_FRAMES = 60          # renders shorter than this show no progress bar
TRAIL_RGBA = (1.0, 0.95, 0.3)
TRAIL_RADIUS = 0.6 * BALL_RADIUS


@dataclasses.dataclass
class RenderConfig:
    """Image size, frame rate and look of a render."""

    width: int = 1280
    height: int = 720
    fps: float = 30.0
    shadows: bool = True
    """cast shadows from the sun (about half the frame rate on a software renderer)"""
    trail_length: int = 15
    """frames of trail drawn behind the trail point (0: none)"""
    quality: int = 8
    """H.264 quality, 0 (worst) to 10 (best), as imageio-ffmpeg defines it"""
    progress: bool = True
    """show a progress bar on renders of PROGRESS_MIN_FRAMES frames or more"""

    def validate(self, video: bool) -> None:
        if self.width < 1 or self.height < 1:
            raise UserError(f"image size must be positive, got {self.width}x{self.height}")
        if video and (self.width % 2 or self.height % 2):
            raise UserError(f"H.264 yuv420p needs an even width and height, got {self.width}x{self.height}")
        if not self.fps > 0:
            raise UserError(f"fps must be positive, got {self.fps}")
        if self.trail_length < 0:
            raise UserError(f"trail_length must be >= 0, got {self.trail_length}")
        if not 0 <= self.quality <= 10:
            raise UserError(f"quality must be in 0..10, got {self.quality}")


@dataclasses.dataclass
class FrameStates:
    """What changes from frame to frame; None leaves it at the model's default (qpos0 / body pos)."""

    qpos: np.ndarray | None = None        # (T, nq)
    mocap_pos: np.ndarray | None = None   # (T, nmocap, 3)
    trail: np.ndarray | None = None       # (T, 3) point whose recent path is drawn

    def n_frames(self, default: int = 1) -> int:
        lengths = {len(a) for a in (self.qpos, self.mocap_pos, self.trail) if a is not None}
        if len(lengths) > 1:
            raise UserError(f"qpos, mocap_pos and trail must have the same number of frames, got {sorted(lengths)}")
        return lengths.pop() if lengths else default

    def validate(self, model: mujoco.MjModel) -> None:
        expected = {"qpos": (model.nq,), "mocap_pos": (model.nmocap, 3), "trail": (3,)}
        for name, shape in expected.items():
            value = getattr(self, name)
            if value is None:
                continue
            value = np.asarray(value, dtype=float)
            if value.shape[1:] != shape:
                raise UserError(f"{name} must have shape (frames, {', '.join(map(str, shape))}), got {value.shape}")
            bad = ~np.isfinite(value.reshape(len(value), -1)).all(axis=1)
            if bad.any():
                raise UserError(f"{name} is not finite at frame {int(np.argmax(bad))} ({int(bad.sum())} frames in all)")


class SceneRenderer:
    """An offscreen OpenGL renderer for one model at one image size."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, shadows: bool = True, extra_geoms: int = 256):
        self.model, self.width, self.height = model, width, height
        self._data = mujoco.MjData(model)
        self._gl = gl.create_context(width, height)
        with _offscreen_buffer(model, width, height):
            self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._scene = mujoco.MjvScene(model, maxgeom=model.ngeom + extra_geoms)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)

    @property
    def scene(self) -> mujoco.MjvScene:
        """The scene of the last render (its geoms, cameras and flags)."""
        return self._scene

    def render(self, camera: Camera, qpos: np.ndarray | None = None, mocap_pos: np.ndarray | None = None,
               trail: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 3) uint8 RGB image, row 0 at the top; `trail` (K, 3) points oldest first."""
        if qpos is not None:
            self._data.qpos[:] = qpos
        if mocap_pos is not None:
            self._data.mocap_pos[:] = mocap_pos
        mujoco.mj_kinematics(self.model, self._data)
        mujoco.mj_camlight(self.model, self._data)
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, self._data, self._option, None, _free_camera(camera),
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        self._set_frustum(camera)
        if trail is not None and len(trail):
            self._add_trail(np.asarray(trail, dtype=float))
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._pixels, None, self._rect, self._context)
        return np.flipud(self._pixels).copy()

    def _set_frustum(self, camera: Camera) -> None:
        """The free camera takes its field of view from the model, and its far plane from the
        model's size (a small model seen from afar would be clipped): both come from the Camera."""
        far = max(self.model.vis.map.zfar * self.model.stat.extent, 2.0 * (camera.distance + self.model.stat.extent))
        half_height = np.tan(np.radians(camera.fovy_deg) / 2)
        for glcam in self._scene.camera:
            glcam.frustum_far = far
            glcam.frustum_bottom, glcam.frustum_top = -half_height * glcam.frustum_near, half_height * glcam.frustum_near
            glcam.frustum_center = 0.0

    def _add_trail(self, points: np.ndarray) -> None:
        room = max(0, self._scene.maxgeom - self._scene.ngeom)
        points = points[len(points) - min(room, len(points)):]  # the newest that fit
        alphas = np.linspace(0.15, 0.8, len(points))
        sizes = np.array([TRAIL_RADIUS, 0.0, 0.0])
        eye = np.eye(3).ravel()
        for point, alpha in zip(points, alphas):
            geom = self._scene.geoms[self._scene.ngeom]
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_SPHERE, sizes, point, eye,
                                np.array([*TRAIL_RGBA, alpha], dtype=np.float32))
            geom.castshadow = False  # a trail is a drawing, not an object
            self._scene.ngeom += 1

    def close(self) -> None:
        """Free the MuJoCo context while its GL context is current, then the GL context."""
        if self._gl is not None:
            self._gl.make_current()
            self._context.free()
            self._context = None
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        if getattr(self, "_gl", None) is not None:
            self.close()

    def __enter__(self) -> "SceneRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@contextlib.contextmanager
def _offscreen_buffer(model: mujoco.MjModel, width: int, height: int) -> Iterator[None]:
    """Grow the model's offscreen framebuffer size while the GL context is made, then restore it."""
    glob = model.vis.global_
    saved = glob.offwidth, glob.offheight
    glob.offwidth, glob.offheight = max(saved[0], width), max(saved[1], height)
    try:
        yield
    finally:
        glob.offwidth, glob.offheight = saved


def _free_camera(camera: Camera) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = camera.target
    cam.distance = camera.distance
    cam.azimuth = camera.azimuth_deg
    cam.elevation = camera.elevation_deg
    return cam


def _cameras_per_frame(cameras: Camera | Sequence[Camera], n_frames: int) -> Sequence[Camera]:
    if isinstance(cameras, Camera):
        return [cameras] * n_frames
    if len(cameras) != n_frames:
        raise UserError(f"got {len(cameras)} cameras for {n_frames} frames (give one camera, or one per frame)")
    return cameras


def render_frames(model: mujoco.MjModel, states: FrameStates, cameras: Camera | Sequence[Camera],
                  config: RenderConfig, video: bool = True) -> Iterator[np.ndarray]:
    """Yield one (H, W, 3) image per frame of `states`, seen from its camera."""
    config.validate(video)
    states.validate(model)
    n_frames = states.n_frames(default=1 if isinstance(cameras, Camera) else len(cameras))
    cameras = _cameras_per_frame(cameras, n_frames)
    show = config.progress and n_frames >= PROGRESS_MIN_FRAMES
    with SceneRenderer(model, config.width, config.height, config.shadows, extra_geoms=config.trail_length + 64) as renderer:
        for t in tqdm(range(n_frames), desc="render", unit="frame", disable=not show, leave=False):
            trail = None
            if states.trail is not None and config.trail_length:
                trail = states.trail[max(0, t - config.trail_length):t]
            yield renderer.render(
                cameras[t],
                None if states.qpos is None else states.qpos[t],
                None if states.mocap_pos is None else states.mocap_pos[t],
                trail,
            )


def render_video(model: mujoco.MjModel, states: FrameStates, cameras: Camera | Sequence[Camera],
                 path: str | Path, config: RenderConfig | None = None) -> Path:
    """Render every frame of `states` to an H.264 MP4 at `path`; returns the path."""
    config = config or RenderConfig()
    path = _checked_path(path, ".mp4")
    frames = render_frames(model, states, cameras, config, video=True)
    first = next(frames)  # renders (and validates) before ffmpeg starts
    with atomic_path(path) as tmp:
        writer = imageio_ffmpeg.write_frames(
            str(tmp), (config.width, config.height), fps=config.fps, codec="libx264", pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p", quality=config.quality, macro_block_size=2, ffmpeg_log_level="error",
            output_params=["-movflags", "+faststart"],
        )
        writer.send(None)
        try:
            writer.send(first)
            for image in frames:
                writer.send(image)
        finally:
            writer.close()
    return path


def render_png(model: mujoco.MjModel, camera: Camera, path: str | Path, config: RenderConfig | None = None,
               qpos: np.ndarray | None = None, mocap_pos: np.ndarray | None = None) -> Path:
    """Render one state (default: the model's initial state) to a PNG at `path`."""
    config = config or RenderConfig()
    path = _checked_path(path, ".png")
    states = FrameStates(qpos=None if qpos is None else np.asarray(qpos)[None],
                         mocap_pos=None if mocap_pos is None else np.asarray(mocap_pos)[None])
    (image,) = list(render_frames(model, states, camera, config, video=False))
    save_png(image, path)
    return path


def save_png(image: np.ndarray, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        Image.fromarray(image).save(tmp, format="PNG")


def _checked_path(path: str | Path, suffix: str) -> Path:
    path = Path(path)
    if path.suffix.lower() != suffix:
        raise UserError(f"output {path} must end in {suffix}")
    if path.is_dir():
        raise UserError(f"output {path} is a directory")
    return path
