"""`tennislab bench calibrate`: the cost of the court camera, per frame, on 2 cores.

Three figures interleaved in one run: a full court search on one frame (what a cut costs), the
tracking step of one frame (what every other frame costs), and a whole clip end to end (first
search, tracking, shot re-solve), reported also as seconds of compute per minute of 30 fps video.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from tennislab.benchmark import compare, report
from tennislab.video.calibration import look_at_camera
from tennislab.video.camera_track import CameraTrackConfig, _track_from, track_camera
from tennislab.video.court_detection import detect_court, frame_lines
from tennislab.video.court_render import render_court
from tennislab.video.io import iter_frames


@dataclasses.dataclass
class CameraBenchArgs:
    video: Path | None = None
    """a broadcast clip to time on; by default a synthetic 1080p court panning"""
    frames: int = 30
    rounds: int = 3
    json: bool = False


def _synthetic_frames(n: int) -> list:
    size = (1920, 1080)
    return [render_court(look_at_camera([0.5, -45.0, 12.0], [0.1 * i - 1.0, -2.0, 0.0], 4000.0 * (1 + 0.002 * i), size), size, seed=i)
            for i in range(n)]


def run(args: CameraBenchArgs) -> dict:
    frames = list(iter_frames(args.video, stop=args.frames)) if args.video else _synthetic_frames(args.frames)
    config = CameraTrackConfig()
    first = detect_court(frames[0], config.detection)
    if first is None:
        raise SystemExit("no court in the first frame: nothing to time")

    def track_one() -> None:
        lines = frame_lines(frames[1], config.detection, coherence=False, max_pixels=config.max_track_pixels)
        _track_from(first.camera, lines, config)

    timings = compare({
        "full court search (1 frame)": (lambda: detect_court(frames[0], config.detection), 1.0),
        "tracking step (1 frame)": (track_one, 1.0),
        f"whole clip ({len(frames)} frames)": (lambda: track_camera(frames, config), float(len(frames))),
    }, unit="frames", rounds=args.rounds, warmup=0)
    per_frame = 1.0 / timings[2].rate
    cpu = time.process_time()
    track_camera(frames, config)
    cpu_per_frame = (time.process_time() - cpu) / len(frames)  # CPU time: what the process used, whatever the load
    extra = {"frame_size": list(frames[0].shape[1::-1]), "source": str(args.video or "synthetic"),
             "seconds_per_frame_whole_clip": per_frame, "compute_seconds_per_minute_of_30fps_video": 1800.0 * per_frame,
             "cpu_seconds_per_frame_whole_clip": cpu_per_frame}
    result = report("court camera calibration", timings, as_json=args.json, extra=extra)
    if not args.json:
        print(f"  whole clip: {per_frame:.3f} s/frame = {1800 * per_frame:.0f} s of compute per minute of 30 fps video "
              f"({cpu_per_frame:.3f} CPU s/frame)")
    return result
