"""Overlay video for checking an annotation by eye: court model, 2D keypoints and fitted skeleton."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import cv2
import imageio_ffmpeg
import numpy as np

from tennislab.humanoid.skeleton import PARENTS
from tennislab.io import atomic_path
from tennislab.video.camera_track import draw_court
from tennislab.video.projection import project

_KEYPOINT_MIN_VIS = 0.3


def draw_overlay(frame_rgb: np.ndarray, P: np.ndarray | None, keypoints2d: np.ndarray | None,
                 joints3d: np.ndarray | None) -> np.ndarray:
    """A copy of the frame with the court lines (blue), keypoints (green; faint = low visibility)
    and the fitted skeleton's joints reprojected through P (red bones)."""
    thick = max(1, int(round(frame_rgb.shape[0] / 540)))
    img = draw_court(frame_rgb, P, colour=(60, 120, 255), thickness=thick)
    if P is not None and np.isfinite(P).all():
        if joints3d is not None and np.isfinite(joints3d).all():
            uv = project(P, joints3d)
            for j, parent in enumerate(PARENTS):
                if parent >= 0:
                    cv2.line(img, tuple(int(v) for v in uv[parent]), tuple(int(v) for v in uv[j]), (255, 40, 40), thick + 1, cv2.LINE_AA)
    if keypoints2d is not None:
        for x, y, vis in keypoints2d:
            if np.isfinite(x) and np.isfinite(y):
                colour = (40, 255, 40) if vis >= _KEYPOINT_MIN_VIS else (40, 110, 40)
                cv2.circle(img, (int(x), int(y)), thick + 2, colour, -1, cv2.LINE_AA)
    return img


def write_overlay(path: str | Path, frames: Iterable[np.ndarray], fps: float, cameras: np.ndarray,
                  keypoints2d: np.ndarray, joints3d: np.ndarray, valid: np.ndarray) -> None:
    """Write the overlay MP4 (H.264 through imageio-ffmpeg's bundled ffmpeg) atomically."""
    with atomic_path(path) as tmp:
        writer = None
        try:
            for t, frame in enumerate(frames):
                if t >= len(cameras):
                    break
                if writer is None:
                    h, w = frame.shape[:2]
                    writer = imageio_ffmpeg.write_frames(str(tmp), (w, h), fps=fps, macro_block_size=1,
                                                         quality=6, pix_fmt_out="yuv420p", ffmpeg_log_level="error")
                    writer.send(None)
                ok = bool(valid[t])
                writer.send(draw_overlay(frame, cameras[t], keypoints2d[t] if ok else None, joints3d[t] if ok else None))
        finally:
            if writer is not None:
                writer.close()
