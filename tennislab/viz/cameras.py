"""Cameras for rendering the court, and the exact pinhole projection of what they render.

A Camera is a pinhole with no roll (image "up" is as close to +z as the view allows): an eye
position, a look-at target and a vertical field of view, all in court metres/degrees. The
renderer draws it as a MuJoCo free camera with that field of view, and `projection_matrix`
gives the 3x4 matrix that maps court points to the pixels of that render.

Pixel convention (OpenCV's): origin at the top-left pixel, x to the right, y down, and pixel
(col i, row j) *centred* at (i, j). So a court point projecting to (u, v) lands in image[round(v),
round(u)], and the optical axis hits ((W - 1) / 2, (H - 1) / 2).

Broadcast cameras were fitted to frame 10 of each real clip in ../shared/data/broadcast (a
pinhole with roll through the 14 intersections of the court lines' centres, rms 0.5-0.7 px; the
fitted roll was under 1 deg and is dropped): BROADCAST_FITS. Paris and Vienna sit 48-52 m behind
the centre, 11.6-13.1 m up, with a 12-14.5 deg vertical field of view; Rome is closer and wider
(30 m, 8 m, 27.6 deg). The "broadcast" preset is the mean of Paris and Vienna, the usual
tour-level framing.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Sequence

import numpy as np

from tennislab.court.geometry import BASELINE_Y
from tennislab.errors import UserError

Vec3 = tuple[float, float, float]

# (position, target on the ground where the optical axis meets it, vertical fov in degrees)
BROADCAST_FITS: dict[str, tuple[Vec3, Vec3, float]] = {
    "paris": ((0.02, -52.28, 11.58), (0.06, -1.28, 0.0), 12.16),
    "vienna": ((-0.21, -48.48, 13.10), (0.01, -1.03, 0.0), 14.49),
    "rome": ((-0.05, -29.75, 8.01), (0.07, -5.00, 0.0), 27.55),
}
BROADCAST_POSITION: Vec3 = (0.0, -50.4, 12.3)
BROADCAST_TARGET: Vec3 = (0.0, -1.15, 0.0)
BROADCAST_FOVY_DEG = 13.3


@dataclasses.dataclass(frozen=True)
class Camera:
    """A roll-free pinhole camera at `position` looking at `target` (court metres)."""

    position: Vec3
    target: Vec3
    fovy_deg: float = 45.0

    def __post_init__(self) -> None:
        offset = np.subtract(self.target, self.position)
        if not np.all(np.isfinite(offset)) or np.linalg.norm(offset) < 1e-6:
            raise UserError(f"camera position {self.position} and target {self.target} must be finite and distinct")
        if np.linalg.norm(offset[:2]) < 1e-6 * np.linalg.norm(offset):
            raise UserError("a camera looking straight up or down has no defined image 'up'; tilt it slightly")
        if not 0.0 < self.fovy_deg < 180.0:
            raise UserError(f"field of view must be in (0, 180) degrees, got {self.fovy_deg}")

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(np.subtract(self.target, self.position)))

    @property
    def forward(self) -> np.ndarray:
        offset = np.subtract(self.target, self.position)
        return offset / np.linalg.norm(offset)

    @property
    def azimuth_deg(self) -> float:
        """MuJoCo's free-camera azimuth: the heading of the view direction, 0 = +x, 90 = +y."""
        f = self.forward
        return float(np.degrees(np.arctan2(f[1], f[0])))

    @property
    def elevation_deg(self) -> float:
        """MuJoCo's free-camera elevation: negative when looking down."""
        return float(np.degrees(np.arcsin(np.clip(self.forward[2], -1.0, 1.0))))

    def rotation(self) -> np.ndarray:
        """(3, 3) court-to-camera rotation; rows are the camera's right, down and forward axes."""
        f = self.forward
        right = np.cross(f, (0.0, 0.0, 1.0))
        right /= np.linalg.norm(right)
        down = np.cross(f, right)
        return np.stack([right, down, f])

    def tracking(self, point: Sequence[float]) -> "Camera":
        """The same view moved so that it looks at `point` (the offset to the target is kept)."""
        shift = np.asarray(point, dtype=float) - np.asarray(self.target)
        return dataclasses.replace(self, position=tuple(np.asarray(self.position) + shift), target=tuple(map(float, point)))


def orbit_camera(target: Vec3 = (0.0, 0.0, 0.0), distance: float = 40.0, azimuth_deg: float = 90.0,
                 elevation_deg: float = -25.0, fovy_deg: float = 40.0) -> Camera:
    """A camera on a sphere around `target`, in MuJoCo's free-camera angles (azimuth 90 looks
    toward +y, i.e. from behind the near baseline; elevation < 0 looks down)."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return Camera(tuple(np.asarray(target) - distance * forward), target, fovy_deg)


def orbit_path(camera: Camera, n_frames: int, sweep_deg: float = 360.0) -> list[Camera]:
    """`n_frames` views circling `camera`'s target, sweeping `sweep_deg` of azimuth from its own."""
    if n_frames < 1:
        raise UserError(f"an orbit needs at least one frame, got {n_frames}")
    return [
        orbit_camera(camera.target, camera.distance, camera.azimuth_deg + a, camera.elevation_deg, camera.fovy_deg)
        for a in np.linspace(0.0, sweep_deg, n_frames, endpoint=False)
    ]


def broadcast_camera(clip: str | None = None) -> Camera:
    """Behind and above the near baseline, as the main TV camera: the camera fitted to one real
    clip (a key of BROADCAST_FITS), or by default the typical framing (see the module doc)."""
    if clip is None:
        return Camera(BROADCAST_POSITION, BROADCAST_TARGET, BROADCAST_FOVY_DEG)
    try:
        return Camera(*BROADCAST_FITS[clip])
    except KeyError:
        raise UserError(f"no broadcast camera fitted to '{clip}' (choose from {', '.join(BROADCAST_FITS)})") from None


def far_end_camera() -> Camera:
    """The broadcast view from behind the far baseline."""
    (x, y, z), (tx, ty, tz) = BROADCAST_POSITION, BROADCAST_TARGET
    return Camera((-x, -y, z), (-tx, -ty, tz), BROADCAST_FOVY_DEG)


def side_camera() -> Camera:
    """From above the right (+x) side boards, level with the net, the whole court length in view."""
    return orbit_camera(target=(0.0, 0.0, 0.5), distance=16.0, azimuth_deg=180.0, elevation_deg=-30.0, fovy_deg=60.0)


def high_camera() -> Camera:
    """A steep view over the near baseline, showing the whole court: for checking landings."""
    return orbit_camera(target=(0.0, 0.0, 0.0), distance=38.0, azimuth_deg=90.0, elevation_deg=-55.0, fovy_deg=45.0)


def near_player_camera(player_xy: tuple[float, float] = (0.0, -BASELINE_Y)) -> Camera:
    """A close view of the near player from behind, to check strokes."""
    x, y = player_xy
    return orbit_camera(target=(x, y, 1.0), distance=8.0, azimuth_deg=70.0, elevation_deg=-12.0, fovy_deg=50.0)


CAMERA_PRESETS = {
    "broadcast": broadcast_camera,
    "far": far_end_camera,
    "side": side_camera,
    "high": high_camera,
    "orbit": orbit_camera,
    "player": near_player_camera,
    **{f"broadcast_{clip}": functools.partial(broadcast_camera, clip) for clip in BROADCAST_FITS},
}


def camera_preset(name: str) -> Camera:
    try:
        return CAMERA_PRESETS[name]()
    except KeyError:
        raise UserError(f"unknown camera '{name}' (choose from {', '.join(CAMERA_PRESETS)})") from None


def track(camera: Camera, points: np.ndarray) -> list[Camera]:
    """One camera per frame following `points` (T, 3): each frame's view of its point."""
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise UserError(f"tracked points must have shape (frames, 3), got {points.shape}")
    return [camera.tracking(p) for p in points]


def intrinsics(camera: Camera, width: int, height: int) -> np.ndarray:
    """(3, 3) K of a width x height render: square pixels, centred principal point (see module doc)."""
    focal = (height / 2.0) / np.tan(np.radians(camera.fovy_deg) / 2.0)
    return np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def projection_matrix(camera: Camera, width: int, height: int) -> np.ndarray:
    """(3, 4) P with [u, v, 1] ~ P [X, Y, Z, 1] for court points, u, v as in the module doc."""
    rotation = camera.rotation()
    translation = -rotation @ np.asarray(camera.position, dtype=float)
    return intrinsics(camera, width, height) @ np.hstack([rotation, translation[:, None]])


FOLLOW_SMOOTHING_S = 0.5


def follow_cameras(root_xy: np.ndarray, fps: float) -> list[Camera]:
    """One camera per frame behind the near player, tracking its pelvis over the ground smoothed
    over half a second so that the view does not shake."""
    from tennislab.motion.filters import moving_average

    xy = moving_average(root_xy, int(round(FOLLOW_SMOOTHING_S * fps)))
    return track(near_player_camera(tuple(xy[0])), np.concatenate([xy, np.ones((len(xy), 1))], axis=1))
