"""The surface presets against real broadcast frames (../shared/data/broadcast)."""

import imageio_ffmpeg
import numpy as np
import pytest

from tennislab.court.scene import SURFACES
from tennislab.viz.cameras import broadcast_camera, project, projection_matrix

CLIPS = {"hard": "vienna_indoor_hard_720p.mp4", "indoor": "paris_indoor_hard.mp4", "clay": "rome_clay.mp4"}


def _first_frame(path):
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    width, height = meta["size"]
    frame = np.frombuffer(next(reader), np.uint8).reshape(height, width, 3)
    reader.close()
    return frame


@pytest.mark.parametrize("surface", sorted(CLIPS))
def test_preset_court_colour_matches_the_real_clip(shared_data, surface):
    frame = _first_frame(shared_data / "broadcast" / CLIPS[surface])
    height, width = frame.shape[:2]
    # inside the far service boxes, clear of lines and (usually) of players
    xs, ys = np.meshgrid(np.r_[np.linspace(-3.2, -0.8, 6), np.linspace(0.8, 3.2, 6)], np.linspace(2.0, 5.5, 6))
    points = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    uv = np.round(project(projection_matrix(broadcast_camera(), width, height), points)).astype(int)
    seen = np.median(frame[uv[:, 1], uv[:, 0]].astype(float), axis=0)
    assert np.abs(seen - np.asarray(SURFACES[surface].court) * 255).max() < 15, seen
