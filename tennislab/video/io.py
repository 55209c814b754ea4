"""Reading video frames with the ffmpeg binary that ships inside imageio-ffmpeg (no system ffmpeg).

Every failure to open or decode a file becomes a UserError naming the file, so a batch run can
report the bad clip and go on with the others.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Iterator

import imageio_ffmpeg
import numpy as np

from tennislab.errors import UserError


@dataclasses.dataclass(frozen=True)
class VideoInfo:
    """What the container says about a clip; n_frames is ffmpeg's estimate (duration x fps)."""

    path: Path
    width: int
    height: int
    fps: float
    n_frames: int


def _open(path: Path, **kwargs) -> Iterator:
    if not path.is_file():
        raise UserError(f"{path}: no such video file")
    reader = imageio_ffmpeg.read_frames(str(path), **kwargs)
    try:
        meta = next(reader)
    except (OSError, RuntimeError, StopIteration) as err:
        reader.close()
        raise UserError(f"{path}: not a readable video ({str(err).strip().splitlines()[-1] if str(err).strip() else 'ffmpeg failed'})") from None
    return reader, meta


def probe_video(path: str | Path) -> VideoInfo:
    """Size, frame rate and frame count of a video; UserError when it is missing or unreadable."""
    path = Path(path)
    reader, meta = _open(path)
    reader.close()
    width, height = (int(v) for v in meta.get("size", (0, 0)))
    fps = float(meta.get("fps") or 0.0)
    if width <= 0 or height <= 0:
        raise UserError(f"{path}: has no video stream")
    if not math.isfinite(fps) or fps <= 0.0:
        raise UserError(f"{path}: has no usable frame rate (ffmpeg reports {meta.get('fps')!r})")
    duration = float(meta.get("duration") or 0.0)
    return VideoInfo(path=path, width=width, height=height, fps=fps, n_frames=int(round(duration * fps)))


def iter_frames(path: str | Path, stop: int | None = None) -> Iterator[np.ndarray]:
    """Decoded RGB frames (H, W, 3) uint8 in order, the first `stop` of them when given."""
    path = Path(path)
    reader, meta = _open(path, pix_fmt="rgb24")
    width, height = (int(v) for v in meta["size"])
    frame_bytes = width * height * 3
    try:
        for index, raw in enumerate(reader):
            if stop is not None and index >= stop:
                break
            if len(raw) != frame_bytes:
                raise UserError(f"{path}: frame {index} is truncated ({len(raw)} of {frame_bytes} bytes)")
            yield np.frombuffer(raw, dtype=np.uint8).reshape(height, width, 3)
    except (OSError, RuntimeError) as err:
        raise UserError(f"{path}: decoding failed ({err})") from None
    finally:
        reader.close()
