"""`tennislab court`: render the empty court of a surface preset, as a PNG or an orbiting MP4."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from tennislab.config import write_resolved_config
from tennislab.errors import UserError


@dataclasses.dataclass
class CourtArgs:
    out: Path
    """image (.png) or video (.mp4: the camera circles the court) to write"""
    surface: str = "hard"
    """court preset: hard, indoor, clay or grass"""
    camera: str = "broadcast"
    """camera preset: broadcast, far, side, high, orbit, player"""
    width: int = 1280
    height: int = 720
    frames: int = 120
    """frames of the orbit (.mp4 only)"""
    fps: float = 30.0
    shadows: bool = True


def court(args: CourtArgs) -> None:
    """Render the court alone: to check a surface preset or a camera."""
    from tennislab.court.scene import court_model
    from tennislab.viz.cameras import camera_preset, orbit_path
    from tennislab.viz.render import FrameStates, RenderConfig, render_png, render_video

    suffix = args.out.suffix.lower()
    if suffix not in (".png", ".mp4"):
        raise UserError(f"--out must end in .png or .mp4, got {args.out}")
    config = RenderConfig(width=args.width, height=args.height, fps=args.fps, shadows=args.shadows)
    config.validate(video=suffix == ".mp4")
    camera = camera_preset(args.camera)
    model = court_model(args.surface, ball=False)
    if suffix == ".png":
        render_png(model, camera, args.out, config)
    else:
        render_video(model, FrameStates(), orbit_path(camera, args.frames), args.out, config)
    write_resolved_config(args, args.out.parent, name=args.out.name + ".config.json")
    print(f"wrote {args.out}")
