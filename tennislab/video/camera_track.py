"""Per-frame broadcast camera through a clip: full court search where the track is lost, cheap
refinement from the previous frame's camera otherwise, frames without a court flagged as null.

A shot is a run of frames tracked from one detection. Within a shot the broadcast camera pans and
zooms about a fixed head, so after tracking, each shot's camera centre is fixed to the median of
its per-frame estimates and every frame is re-solved for focal length and rotation only; that
takes out the frame-to-frame jitter a free seven-parameter fit has along the badly determined
depth direction (kept per frame only where the fixed centre fits clearly worse). Focal length
and rotation are then lightly smoothed over time (a broadcast head moves smoothly), frame by
frame only where the smoothed camera still fits that frame's lines.

camera.json (written by `save_camera_track`, read by `load_camera_track`):
    {"format": "tennislab-camera", "version": 1, "video": str, "width": int, "height": int,
     "fps": float, "n_frames": int,
     "P": [3x4 nested list | null, ...],            # per frame, court metres -> pixels
     "frames": [{"status": "detected" | "tracked" | "no_court", "shot": int | null,
                 "focal_px", "camera_centre" [3], "R" [3x3], "t" [3], "distortion_k",
                 "line_support", "lines_supported", "rms_px"} ...]}
P = K [R | t] with K = [[f, 0, W/2], [0, f, H/2], [0, 0, 1]] and R a rotation (camera x right,
y down, z forward), so (u, v, w) = P (x, y, z, 1) gives pixels u/w, v/w and w is the depth in metres.
Pixel (i, j) is centred on (u, v) = (i, j). distortion_k is 0 unless lens distortion was fitted
(CourtDetectionConfig.fit_distortion, for wide-angle fixed cameras); P is then the undistorted
pinhole and PinholeCamera.project applies the distortion.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Iterable

import cv2
import imageio_ffmpeg
import numpy as np
import tyro
from scipy.signal import savgol_filter

from tennislab.config import write_resolved_config
from tennislab.errors import UserError
from tennislab.io import atomic_path, write_json
from tennislab.video.calibration import FIT_LINES, PinholeCamera, refine_camera
from tennislab.video.court_detection import (
    CourtDetectionConfig,
    CourtFit,
    FrameLines,
    detect_court,
    evaluate_fit,
    fit_is_good,
    frame_lines,
    plausible_camera,
)
from tennislab.video.io import iter_frames, probe_video

CAMERA_FILE = "camera.json"
FORMAT = "tennislab-camera"
VERSION = 1
STATUSES = ("detected", "tracked", "no_court")


@dataclasses.dataclass
class CameraTrackConfig:
    detection: CourtDetectionConfig = dataclasses.field(default_factory=CourtDetectionConfig)
    track_bands_px: tuple[float, ...] = (12.0, 6.0, 3.0)
    """association bands (px at 1080 lines) when refining from the predicted camera"""
    recover_bands_px: tuple[float, ...] = (30.0, 12.0, 5.0, 3.0)
    """wider bands, from the previous camera, tried before a full search when a fast pan or zoom
    broke the track"""
    track_iterations: int = 4
    lost_retry_every: int = 5
    """once the court has been missing for 3 frames, search only every this many frames (a
    found court is then tracked back over the skipped ones)"""
    fix_camera_centre: bool = True
    """re-solve each shot with one camera centre (a broadcast camera pans about a fixed head)"""
    min_shot_frames_for_fixed_centre: int = 5
    smooth_window_frames: int = 9
    """window (frames) of the local quadratic smoothing of each shot's focal length and rotation;
    under 5 turns it off"""
    max_track_pixels: int = 8000
    """line pixels kept per frame for the shot-level re-solve"""


@dataclasses.dataclass
class FrameCamera:
    """One frame's calibration; `camera` is None when the court was not found (status no_court)."""

    camera: PinholeCamera | None
    status: str
    shot: int | None = None
    line_support: float | None = None
    lines_supported: int = 0
    rms_px: float | None = None


@dataclasses.dataclass
class CameraTrack:
    width: int
    height: int
    fps: float
    frames: list[FrameCamera]
    video: str = ""

    def projection_matrices(self) -> np.ndarray:
        """(N, 3, 4) projection matrices, NaN where the frame has no court (see `valid`)."""
        out = np.full((len(self.frames), 3, 4), np.nan)
        for i, frame in enumerate(self.frames):
            if frame.camera is not None:
                out[i] = frame.camera.P
        return out

    @property
    def valid(self) -> np.ndarray:
        return np.array([f.camera is not None for f in self.frames], dtype=bool)


def _frame_fit(fit: CourtFit, status: str, shot: int | None) -> FrameCamera:
    return FrameCamera(fit.camera, status, shot, fit.support, fit.lines_supported, fit.rms_px)


def _predict(cameras: list[PinholeCamera]) -> PinholeCamera:
    """Constant-velocity extrapolation of the last two cameras' parameters (pans are smooth)."""
    if len(cameras) < 2:
        return cameras[-1]
    a, b = cameras[-2].params(), cameras[-1].params()
    return PinholeCamera.from_params(2.0 * b - a, cameras[-1].principal_point, cameras[-1].distortion)


def _track_from(camera: PinholeCamera, lines: FrameLines, config: CameraTrackConfig,
                bands_px: tuple[float, ...] | None = None) -> tuple[CourtFit | None, np.ndarray]:
    """Refine a neighbouring frame's camera on this frame's line pixels; None unless it still fits."""
    s = lines.scale
    bands = tuple(b * s for b in (bands_px or config.track_bands_px))
    refined, line_fit = refine_camera(camera, lines.pixels, bands_px=bands, loss_scale_px=max(1.0, s),
                                      fit_distortion=config.detection.fit_distortion, iterations=config.track_iterations)
    fit = evaluate_fit(refined, lines, line_fit.rms_px)
    size = lines.mask.shape[::-1]
    if not (fit_is_good(fit, config.detection) and plausible_camera(refined, size)):
        return None, line_fit.points
    return fit, line_fit.points


def track_camera(frames: Iterable[np.ndarray], config: CameraTrackConfig | None = None, fps: float = 30.0,
                 video: str = "") -> CameraTrack:
    """Calibrate every RGB frame of a clip (an iterable, read once)."""
    config = config or CameraTrackConfig()
    out: list[FrameCamera] = []
    fit_pixels: list[np.ndarray | None] = []
    recent: list[PinholeCamera] = []  # the last two cameras of the current track
    skipped: list[tuple[int, FrameLines]] = []  # lost frames not searched, for tracking back
    lost_for = 0
    shot = -1
    size = None
    for index, image in enumerate(frames):
        size = size or (image.shape[1], image.shape[0])
        if (image.shape[1], image.shape[0]) != size:
            raise UserError(f"frame {index} is {image.shape[1]}x{image.shape[0]}, the clip started at {size[0]}x{size[1]}")
        fit, status = None, "tracked"
        if recent:
            lines = frame_lines(image, config.detection, coherence=False, max_pixels=config.max_track_pixels)
            fit, pixels = _track_from(_predict(recent), lines, config)
            if fit is None:
                fit, pixels = _track_from(recent[-1], lines, config, config.recover_bands_px)
        if fit is None:
            lines = frame_lines(image, config.detection)
            if not recent and lost_for >= 3 and lost_for % config.lost_retry_every:
                skipped.append((index, lines))
                out.append(FrameCamera(None, "no_court"))
                fit_pixels.append(None)
                lost_for += 1
                continue
            fit = detect_court(image, config.detection, lines)
            status = "detected"
            if not (fit is not None and fit_is_good(fit, config.detection)):
                fit = None
            else:
                shot += 1
                pixels = _associated_pixels(fit.camera, lines)
        if fit is None:
            out.append(FrameCamera(None, "no_court"))
            fit_pixels.append(None)
            recent = []
            lost_for += 1
            skipped.clear()
            continue
        out.append(_frame_fit(fit, status, shot))
        fit_pixels.append(_subsample(pixels, config.max_track_pixels))
        if status == "detected" and skipped:
            _track_back(out, fit_pixels, skipped, fit.camera, shot, config)
        skipped.clear()
        recent = ([] if status == "detected" else recent[-1:]) + [fit.camera]
        lost_for = 0
    if size is None:
        raise UserError("the video has no frames")
    if config.fix_camera_centre:
        _solve_shots(out, fit_pixels, config)
    return CameraTrack(size[0], size[1], fps, out, video)


def _associated_pixels(camera: PinholeCamera, lines: FrameLines) -> np.ndarray:
    s = lines.scale
    _, line_fit = refine_camera(camera, lines.pixels, bands_px=(3 * s,), loss_scale_px=max(1.0, s), iterations=1)
    return line_fit.points


def _subsample(points: np.ndarray, limit: int) -> np.ndarray:
    return points[:: max(1, int(np.ceil(len(points) / limit)))]


def _track_back(out, fit_pixels, skipped, camera, shot, config) -> None:
    """Fill the unsearched lost frames before a new detection by tracking backwards from it."""
    for index, lines in reversed(skipped):
        fit, pixels = _track_from(camera, lines, config)
        if fit is None:
            break
        out[index] = _frame_fit(fit, "tracked", shot)
        fit_pixels[index] = _subsample(pixels, config.max_track_pixels)
        camera = fit.camera


def _solve_shots(out: list[FrameCamera], fit_pixels: list, config: CameraTrackConfig) -> None:
    """Re-solve each shot with its median camera centre, then smooth focal length and rotation over
    time. A frame keeps its free fit where the fixed centre raises its line residual by more than
    half, and its unsmoothed fit where smoothing raises it by more than a fifth (a sudden move)."""
    shots: dict[int, list[int]] = {}
    for i, frame in enumerate(out):
        if frame.camera is not None:
            shots.setdefault(frame.shot, []).append(i)
    for members in shots.values():
        if len(members) < config.min_shot_frames_for_fixed_centre:
            continue
        centre = np.median([out[i].camera.centre for i in members], axis=0)
        fixed = []
        for i in members:
            frame, pixels = out[i], fit_pixels[i]
            camera, line_fit = _refit(frame.camera, pixels, config, centre, iterations=6)
            if np.isfinite(line_fit.rms_px) and line_fit.rms_px <= 1.5 * max(frame.rms_px or 0.0, 0.5):
                out[i] = dataclasses.replace(frame, camera=camera, rms_px=line_fit.rms_px)
                fixed.append(i)
        if len(fixed) >= 5:
            _smooth(out, fit_pixels, fixed, centre, config)


def _refit(camera: PinholeCamera, pixels: np.ndarray, config: CameraTrackConfig, centre: np.ndarray, iterations: int):
    s = camera.principal_point[1] * 2.0 / 1080.0
    return refine_camera(camera, pixels, bands_px=(3.0 * s,), loss_scale_px=max(1.0, s), fixed_centre=centre,
                         fit_distortion=config.detection.fit_distortion, iterations=iterations)


def _smooth(out: list[FrameCamera], fit_pixels: list, members: list[int], centre: np.ndarray, config: CameraTrackConfig) -> None:
    """Local quadratic (Savitzky-Golay) smoothing of [log f, rotation vector] along runs of
    consecutive frames of one shot: noise goes, steady pans and zooms (even at a run's ends) stay."""
    runs = np.split(np.array(members), np.nonzero(np.diff(members) > 1)[0] + 1)
    for run in runs:
        window = min(config.smooth_window_frames, len(run) - (1 - len(run) % 2))
        if window < 5:
            continue
        params = np.array([out[i].camera.params()[:4] for i in run])
        smooth = savgol_filter(params, window, polyorder=2, axis=0, mode="interp")
        for i, p in zip(run, smooth):
            frame = out[i]
            camera = PinholeCamera.from_params(np.concatenate([p, centre]), frame.camera.principal_point, frame.camera.distortion)
            _, before = _refit(frame.camera, fit_pixels[i], config, centre, iterations=0)
            _, after = _refit(camera, fit_pixels[i], config, centre, iterations=0)
            if after.rms_px <= 1.2 * before.rms_px + 0.05 and after.inlier_fraction >= before.inlier_fraction - 0.02:
                out[i] = dataclasses.replace(frame, camera=camera, rms_px=after.rms_px)


def save_camera_track(path: str | Path, track: CameraTrack) -> None:
    """Write camera.json atomically (schema in the module docstring)."""
    frames = []
    for f in track.frames:
        cam = f.camera
        frames.append({
            "status": f.status,
            "shot": f.shot,
            "focal_px": None if cam is None else cam.focal,
            "camera_centre": None if cam is None else cam.centre,
            "R": None if cam is None else cam.rotation,
            "t": None if cam is None else cam.translation,
            "distortion_k": None if cam is None else cam.distortion,
            "line_support": f.line_support,
            "lines_supported": f.lines_supported,
            "rms_px": f.rms_px,
        })
    write_json(path, {
        "format": FORMAT, "version": VERSION, "video": track.video,
        "width": track.width, "height": track.height, "fps": track.fps, "n_frames": len(track.frames),
        "P": [None if f.camera is None else f.camera.P for f in track.frames],
        "frames": frames,
    })


def load_camera_track(path: str | Path) -> CameraTrack:
    """Read camera.json back; UserError when it is not one."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise UserError(f"{path}: cannot read camera file ({err})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise UserError(f"{path}: not a {FORMAT} file")
    if data.get("version") != VERSION:
        raise UserError(f"{path}: camera file version {data.get('version')} (this tennislab reads {VERSION})")
    pp = (data["width"] / 2.0, data["height"] / 2.0)
    frames = []
    for f in data["frames"]:
        cam = None
        if f["focal_px"] is not None:
            cam = PinholeCamera(float(f["focal_px"]), pp, np.array(f["R"], dtype=float), np.array(f["camera_centre"], dtype=float),
                                float(f.get("distortion_k") or 0.0))
        frames.append(FrameCamera(cam, f["status"], f["shot"], f["line_support"], f["lines_supported"], f["rms_px"]))
    return CameraTrack(int(data["width"]), int(data["height"]), float(data["fps"]), frames, data.get("video", ""))


def draw_court(image: np.ndarray, P: np.ndarray, colour: tuple[int, int, int] = (255, 255, 0), thickness: int = 1) -> np.ndarray:
    """A copy of an RGB frame with the court model's lines drawn through projection matrix P."""
    out = np.ascontiguousarray(image).copy()
    if P is None or not np.isfinite(P).all():
        return out
    for line in FIT_LINES:
        ends = np.array([[*line.start, 0.0, 1.0], [*line.end, 0.0, 1.0]]) @ np.asarray(P).T
        if (ends[:, 2] <= 0).any():
            continue
        a, b = ends[:, :2] / ends[:, 2:3]
        cv2.line(out, (int(round(a[0])), int(round(a[1]))), (int(round(b[0])), int(round(b[1]))), colour, thickness, cv2.LINE_AA)
    return out


def calibrate_video(video: str | Path, config: CameraTrackConfig | None = None, max_frames: int | None = None) -> CameraTrack:
    """Read a clip and calibrate each of its frames (the first `max_frames` when given)."""
    info = probe_video(video)
    return track_camera(iter_frames(video, stop=max_frames), config, fps=info.fps, video=str(video))


@dataclasses.dataclass
class CalibrateArgs:
    video: tyro.conf.Positional[Path]
    """broadcast clip (any format ffmpeg reads)"""
    out: Path
    """output folder: camera.json, config.json and, with --overlay, camera_overlay.mp4"""
    config: CameraTrackConfig = dataclasses.field(default_factory=CameraTrackConfig)
    max_frames: int | None = None
    overlay: bool = False
    """also write an MP4 with the court model drawn through each frame's camera"""


def run(args: CalibrateArgs) -> None:
    """`tennislab calibrate`: camera.json for one clip."""
    track = calibrate_video(args.video, args.config, args.max_frames)
    if not track.valid.any():
        raise UserError(f"{args.video}: no court found in any of its {len(track.frames)} frames (is it the main camera behind a baseline?)")
    write_resolved_config(args, args.out)
    save_camera_track(args.out / CAMERA_FILE, track)
    if args.overlay:
        write_overlay(args.video, track, args.out / "camera_overlay.mp4")
    found = int(track.valid.sum())
    print(f"{args.video}: court found in {found} of {len(track.frames)} frames -> {args.out / CAMERA_FILE}")


def write_overlay(video: str | Path, track: CameraTrack, path: str | Path) -> None:
    """An MP4 of the clip with the court lines drawn through each frame's camera (atomic)."""
    P = track.projection_matrices()
    with atomic_path(path) as tmp:
        writer = imageio_ffmpeg.write_frames(str(tmp), (track.width, track.height), fps=track.fps, macro_block_size=1)
        writer.send(None)
        try:
            for i, image in enumerate(iter_frames(video, stop=len(P))):
                writer.send(draw_court(image, P[i], thickness=2))
        finally:
            writer.close()
