"""Near-player detection and tracking with mediapipe's legacy Pose, guided by the calibrated court.

mediapipe's Pose finds one person per image and nobody in a whole 1080p broadcast frame, so it runs
on crops. To (re)acquire the player, crops tile the near half of the court (from the camera) plus a
margin, each sized to the camera's scale at its court position; once found, the crop follows the
player. A detection is kept only if it stands on the near side of the court, its image size fits a
person at that court position, and it moved plausibly since the last frame: that keeps the track off
line judges, ball kids and overlays.
"""

from __future__ import annotations

import dataclasses
from typing import Iterable, Optional

import cv2
import numpy as np

from tennislab.court.geometry import BASELINE_Y, DOUBLES_HALF_WIDTH, SINGLES_HALF_WIDTH
from tennislab.video.projection import ground_point, pixel_height, project

NUM_LANDMARKS = 33
# mediapipe Pose landmark indices used here.
NOSE, L_SHOULDER, R_SHOULDER, L_HIP, R_HIP = 0, 11, 12, 23, 24
L_ANKLE, R_ANKLE, L_HEEL, R_HEEL = 27, 28, 29, 30
_CORE = (L_SHOULDER, R_SHOULDER, L_HIP, R_HIP, L_ANKLE, R_ANKLE)


@dataclasses.dataclass(frozen=True)
class TrackConfig:
    """Where the near player may stand and how the crops follow them."""

    side_margin_m: float = 2.0
    """how far outside the doubles sidelines the player may stand"""
    behind_baseline_m: float = 7.0
    """how far behind the near baseline the player may stand"""
    net_margin_m: float = 0.5
    """how far past the net (y = 0) the ground point may stray (volleys, noise)"""
    player_height_m: float = 1.85
    """expected standing height, for the crop size and the size check"""
    size_ratio_range: tuple[float, float] = (0.4, 1.7)
    """accepted ratio of the landmarks' image height to a standing player's at that spot"""
    crop_scale: float = 2.2
    """crop side as a multiple of the expected player height in pixels"""
    crop_pixels: int = 512
    """crops are resampled to this square size before pose estimation"""
    min_visibility: float = 0.5
    """mean visibility of shoulders, hips and ankles needed to accept a detection"""
    max_speed_mps: float = 10.0
    """fastest plausible ground speed between accepted detections (sprints peak near 8 m/s)"""
    jump_slack_m: float = 0.6
    """allowed ground-point jitter on top of max_speed (ankle noise, feet lifted)"""
    search_every: int = 3
    """while lost, re-run the whole-half search every this many frames"""
    model_complexity: int = 1


@dataclasses.dataclass
class PlayerTrack:
    """Per-frame result of tracking the near player through a clip (NaN where not found)."""

    keypoints2d: np.ndarray
    """(T, 33, 3) mediapipe landmarks in image pixels (x, y) and visibility"""
    world_landmarks: np.ndarray
    """(T, 33, 3) mediapipe world landmarks: metres, hip-centred, x image-right, y down, z away"""
    ground_xy: np.ndarray
    """(T, 2) court xy under the ankles' midpoint"""
    found: np.ndarray
    """(T,) bool"""
    crops: np.ndarray
    """(T, 3) square crop x0, y0, side (pixels) the accepted detection came from"""

    @classmethod
    def empty(cls, num_frames: int) -> "PlayerTrack":
        return cls(
            keypoints2d=np.full((num_frames, NUM_LANDMARKS, 3), np.nan),
            world_landmarks=np.full((num_frames, NUM_LANDMARKS, 3), np.nan),
            ground_xy=np.full((num_frames, 2), np.nan),
            found=np.zeros(num_frames, dtype=bool),
            crops=np.full((num_frames, 3), np.nan),
        )

    def arrays(self) -> dict[str, np.ndarray]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Detection:
    """One accepted pose: landmarks in full-frame pixels, where it stands, how player-like it looked."""

    keypoints2d: np.ndarray
    world_landmarks: np.ndarray
    ground_xy: np.ndarray
    score: float
    crop: tuple[float, float, float]


def near_region_bounds(cfg: TrackConfig) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of the court area where the near player may stand."""
    half = DOUBLES_HALF_WIDTH + cfg.side_margin_m
    return -half, half, -BASELINE_Y - cfg.behind_baseline_m, cfg.net_margin_m


def search_ground_points(cfg: TrackConfig) -> np.ndarray:
    """Ground points (N, 2) whose crops together cover the near region."""
    x0, x1, y0, y1 = near_region_bounds(cfg)
    xs = np.linspace(x0 + 2.0, x1 - 2.0, 4)
    ys = np.linspace(y0 + 2.0, y1 - 2.0, 4)
    return np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)


def crop_image(frame: np.ndarray, x0: float, y0: float, side: float, out: int) -> np.ndarray:
    """The square [x0, x0+side) x [y0, y0+side) of `frame` resampled to out x out (black outside)."""
    s = out / side
    A = np.array([[s, 0.0, -x0 * s], [0.0, s, -y0 * s]])
    return cv2.warpAffine(frame, A, (out, out), flags=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT)


class _Estimator:
    """One mediapipe Pose instance; `video` mode reuses the previous ROI, static mode re-detects."""

    def __init__(self, static: bool, complexity: int) -> None:
        import mediapipe as mp

        self._pose = mp.solutions.pose.Pose(
            static_image_mode=static, model_complexity=complexity, smooth_landmarks=False,
            enable_segmentation=False, min_detection_confidence=0.5, min_tracking_confidence=0.5,
        )

    def __call__(self, crop_rgb: np.ndarray) -> Optional[tuple[np.ndarray, np.ndarray]]:
        res = self._pose.process(crop_rgb)
        if res.pose_landmarks is None:
            return None
        lm = np.array([[p.x, p.y, p.visibility] for p in res.pose_landmarks.landmark])
        wl = np.array([[p.x, p.y, p.z] for p in res.pose_world_landmarks.landmark])
        return lm, wl

    def close(self) -> None:
        self._pose.close()


def ankle_ground_point(P: np.ndarray, keypoints2d: np.ndarray, height: float = 0.0) -> np.ndarray:
    """Court xy (..., 2) where the ray through the ankles' image midpoint meets the plane z = height."""
    ankles = 0.5 * (keypoints2d[..., L_ANKLE, :2] + keypoints2d[..., R_ANKLE, :2])
    return ground_point(P, ankles, height)


class NearPlayerTracker:
    """Feeds frames one at a time (pose estimation is sequential) and keeps the near player."""

    def __init__(self, fps: float, cfg: TrackConfig = TrackConfig()) -> None:
        self.cfg = cfg
        self._fps = float(fps)
        self._static = _Estimator(static=True, complexity=cfg.model_complexity)
        self._video: Optional[_Estimator] = None
        self._last: Optional[Detection] = None
        self._last_frame = -10**9
        self._last_search = -10**9

    def close(self) -> None:
        self._static.close()
        if self._video is not None:
            self._video.close()

    def _detect(self, est: _Estimator, frame_rgb: np.ndarray, P: np.ndarray, x0: float, y0: float, side: float,
                max_jump: Optional[float]) -> Optional[Detection]:
        out = est(crop_image(frame_rgb, x0, y0, side, self.cfg.crop_pixels))
        if out is None:
            return None
        lm, wl = out
        kp = np.column_stack([x0 + lm[:, 0] * side, y0 + lm[:, 1] * side, lm[:, 2]])
        return self._judge(kp, wl, P, (x0, y0, side), max_jump)

    def _judge(self, kp: np.ndarray, wl: np.ndarray, P: np.ndarray, crop: tuple[float, float, float],
               max_jump: Optional[float]) -> Optional[Detection]:
        """Accept a detection only if it looks like the near player (returns it with a score)."""
        cfg = self.cfg
        vis = float(kp[list(_CORE), 2].mean())
        if vis < cfg.min_visibility:
            return None
        g = ankle_ground_point(P, kp)
        if not np.isfinite(g).all():
            return None
        x0, x1, y0, y1 = near_region_bounds(cfg)
        if not (x0 <= g[0] <= x1 and y0 <= g[1] <= y1):
            return None
        expected = float(pixel_height(P, g, cfg.player_height_m))
        visible = kp[:, 2] > 0.3
        measured = float(np.ptp(kp[visible, 1])) if visible.sum() >= 2 else 0.0
        ratio = measured / max(expected, 1e-6)
        if not cfg.size_ratio_range[0] <= ratio <= cfg.size_ratio_range[1]:
            return None
        if max_jump is not None and self._last is not None and np.linalg.norm(g - self._last.ground_xy) > max_jump:
            return None
        # Prefer the spot where a rallying player stands: inside the singles lines, near the baseline.
        outside = max(abs(g[0]) - SINGLES_HALF_WIDTH, 0.0) + max(-BASELINE_Y - 2.0 - g[1], 0.0)
        score = vis - 0.15 * outside - 0.5 * abs(np.log(max(ratio, 1e-3)))
        return Detection(kp, wl, g, score, crop)

    def _search(self, frame_rgb: np.ndarray, P: np.ndarray) -> Optional[Detection]:
        cfg = self.cfg
        pts = search_ground_points(cfg)
        sides = cfg.crop_scale * pixel_height(P, pts, cfg.player_height_m)
        centres = _project_point(P, pts, 0.5 * cfg.player_height_m)
        h, w = frame_rgb.shape[:2]
        best = None
        for (cx, cy), side in zip(centres, sides):
            if not (np.isfinite(side) and side > 8 and -side < cx < w + side and -side < cy < h + side):
                continue
            det = self._detect(self._static, frame_rgb, P, cx - side / 2, cy - side / 2, side, max_jump=None)
            if det is not None and (best is None or det.score > best.score):
                best = det
        return best

    def _follow(self, frame_rgb: np.ndarray, P: np.ndarray, frame_index: int) -> Optional[Detection]:
        cfg, last = self.cfg, self._last
        assert last is not None and self._video is not None
        visible = last.keypoints2d[:, 2] > 0.3
        pts = last.keypoints2d[visible, :2]
        cx, cy = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        extent = float(np.ptp(pts, axis=0).max())
        side = max(cfg.crop_scale * float(pixel_height(P, last.ground_xy, cfg.player_height_m)), 1.4 * extent)
        gap = frame_index - self._last_frame
        max_jump = cfg.max_speed_mps * gap / self._fps + cfg.jump_slack_m
        return self._detect(self._video, frame_rgb, P, cx - side / 2, cy - side / 2, side, max_jump)

    def step(self, frame_index: int, frame_rgb: np.ndarray, P: Optional[np.ndarray]) -> Optional[Detection]:
        """The near player in this frame, or None (no camera, not found, or rejected)."""
        if P is None or not np.isfinite(P).all():
            self._lose()
            return None
        det = None
        if self._last is not None and frame_index - self._last_frame <= 2:
            det = self._follow(frame_rgb, P, frame_index)
        if det is None and frame_index - self._last_search >= self.cfg.search_every:
            self._last_search = frame_index
            det = self._search(frame_rgb, P)
            if det is not None:
                self._restart_video()
        if det is None:
            if self._last is not None and frame_index - self._last_frame > 2:
                self._lose()
            return None
        self._last, self._last_frame = det, frame_index
        return det

    def _restart_video(self) -> None:
        if self._video is not None:
            self._video.close()
        self._video = _Estimator(static=False, complexity=self.cfg.model_complexity)

    def _lose(self) -> None:
        self._last = None
        if self._video is not None:
            self._video.close()
            self._video = None

    def track(self, frames: Iterable[np.ndarray], cameras: np.ndarray) -> PlayerTrack:
        """Run through `frames` (RGB, one per camera row) and return the per-frame track."""
        result = PlayerTrack.empty(len(cameras))
        for t, frame in enumerate(frames):
            if t >= len(cameras):
                break
            det = self.step(t, frame, cameras[t])
            if det is None:
                continue
            result.keypoints2d[t] = det.keypoints2d
            result.world_landmarks[t] = det.world_landmarks
            result.ground_xy[t] = det.ground_xy
            result.found[t] = True
            result.crops[t] = det.crop
        return result


def _project_point(P: np.ndarray, ground_xy: np.ndarray, z: float) -> np.ndarray:
    X = np.concatenate([ground_xy, np.full(ground_xy.shape[:-1] + (1,), z)], axis=-1)
    return project(P, X)


def track_near_player(frames: Iterable[np.ndarray], cameras: np.ndarray, fps: float,
                      cfg: TrackConfig = TrackConfig()) -> PlayerTrack:
    """Track the near player through a clip: frames are RGB arrays, cameras (T, 3, 4) NaN where unknown."""
    tracker = NearPlayerTracker(fps, cfg)
    try:
        return tracker.track(frames, cameras)
    finally:
        tracker.close()
