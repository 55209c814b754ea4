"""The surface presets against real broadcast frames (../shared/data/broadcast)."""

import imageio_ffmpeg
import numpy as np
import pytest

from tennislab.court.geometry import court_lines
from tennislab.court.scene import SURFACES
from tennislab.video.projection import project
from tennislab.viz.cameras import broadcast_camera, projection_matrix

CLIPS = {"hard": "vienna_indoor_hard_720p.mp4", "indoor": "paris_indoor_hard.mp4", "clay": "rome_clay.mp4"}
FITTED = {"vienna": ("vienna_indoor_hard_720p.mp4", 170), "paris": ("paris_indoor_hard.mp4", 190), "rome": ("rome_clay.mp4", 105)}


def _frame(path, index=0):
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    width, height = meta["size"]
    for _ in range(index):
        next(reader)
    frame = np.frombuffer(next(reader), np.uint8).reshape(height, width, 3)
    reader.close()
    return frame


def _on_lines(frame, camera, threshold):
    """Fraction of points sampled along the court lines' centres that project within 2 px of a
    line-bright pixel (players, the net and logos hide some)."""
    height, width = frame.shape[:2]
    bright = frame.min(axis=2) > threshold
    t = np.linspace(0.02, 0.98, 40)[:, None]
    points = np.concatenate([
        np.c_[np.add(line.start, np.subtract(line.end, line.start) * t), np.zeros(len(t))]
        for line in court_lines() if "mark" not in line.name
    ])
    uv = np.round(project(projection_matrix(camera, width, height), points)).astype(int)
    return float(np.mean([bright[v - 2:v + 3, u - 2:u + 3].any() for u, v in uv]))


@pytest.mark.parametrize("clip", sorted(FITTED))
def test_fitted_broadcast_cameras_put_the_lines_on_the_real_lines(shared_data, clip):
    video, threshold = FITTED[clip]
    frame = _frame(shared_data / "broadcast" / video, index=10)  # the frame the fit used
    assert _on_lines(frame, broadcast_camera(clip), threshold) > 0.75
    assert _on_lines(frame, broadcast_camera(), threshold) < 0.5  # the check tells cameras apart


@pytest.mark.parametrize("surface", sorted(CLIPS))
def test_preset_court_colour_matches_the_real_clip(shared_data, surface):
    frame = _frame(shared_data / "broadcast" / CLIPS[surface])
    height, width = frame.shape[:2]
    # inside the far service boxes, clear of lines and (usually) of players
    xs, ys = np.meshgrid(np.r_[np.linspace(-3.2, -0.8, 6), np.linspace(0.8, 3.2, 6)], np.linspace(2.0, 5.5, 6))
    points = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    uv = np.round(project(projection_matrix(broadcast_camera(), width, height), points)).astype(int)
    seen = np.median(frame[uv[:, 1], uv[:, 0]].astype(float), axis=0)
    assert np.abs(seen - np.asarray(SURFACES[surface].court) * 255).max() < 15, seen
