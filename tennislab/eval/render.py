"""`tennislab render`: an MP4 of any match record, its players and ball on the court.

The world is rebuilt from the record's players (tennislab.sim.world.build_world: player 0 near,
1 far). The far player is attached through a half-turn frame, but a free joint's qpos is in
world coordinates (checked in tests/eval/test_render.py), so each player's court-frame root and
rotations go into qpos as they are, through motion.commands.clip_qpos. The ball is the world's
mocap marker, put under the court (hidden) where the record has no ball, and leaves a trail.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

import mujoco
import numpy as np
import tyro

from tennislab.config import write_resolved_config
from tennislab.errors import UserError
from tennislab.eval.record import MatchRecord
from tennislab.viz.cameras import CAMERA_PRESETS, Camera, follow_cameras

HIDDEN_BALL = (0.0, 0.0, -1.0)
"""under the court's centre: the opaque ground hides it from every camera above the court"""
FOLLOW = "follow"


def record_qpos(record: MatchRecord, model: mujoco.MjModel, layouts) -> np.ndarray:
    """(T, nq) qpos with every player of `record` posed on its layout."""
    from tennislab.motion.commands import clip_qpos

    qpos = np.tile(model.qpos0, (record.num_frames, 1))
    for i, layout in enumerate(layouts):
        try:
            clip = record.player_clip(i)
        except ValueError as err:  # MotionClip's check of the arrays
            raise UserError(f"player {i}'s motion cannot be shown: {err}") from None
        columns = np.r_[layout.root_qpos_adr : layout.root_qpos_adr + 7, layout.hinge_qpos_adr]
        qpos[:, columns] = clip_qpos(clip, model, layout)[:, columns]
    return qpos


def ball_path(record: MatchRecord) -> np.ndarray:
    """(T, 3) the ball's positions, HIDDEN_BALL where no ball is in play."""
    ball = record.ball_pos
    return np.where(np.isfinite(ball).all(axis=1, keepdims=True), ball, HIDDEN_BALL)


def record_states(record: MatchRecord, model: mujoco.MjModel, layouts):
    """The FrameStates of a record: the players' qpos, the ball marker and its trail."""
    from tennislab.sim.world import BALL_MARKER
    from tennislab.viz.render import FrameStates

    ball = ball_path(record)
    mocap_bodies = np.nonzero(model.body_mocapid >= 0)[0]
    mocap = np.zeros((record.num_frames, model.nmocap, 3))
    mocap[:, model.body_mocapid[mocap_bodies]] = model.body_pos[mocap_bodies]
    mocap[:, model.body(BALL_MARKER).mocapid[0]] = ball
    return FrameStates(qpos=record_qpos(record, model, layouts), mocap_pos=mocap, trail=ball)


def record_cameras(record: MatchRecord, camera: str) -> Camera | list[Camera]:
    """A preset camera (tennislab.viz.cameras.CAMERA_PRESETS), or 'follow': the near player's."""
    from tennislab.viz.cameras import camera_preset

    if camera == FOLLOW:
        return follow_cameras(record.root_pos[0, :, :2], record.fps)
    return camera_preset(camera)


def render_record(record: MatchRecord, out: str | Path, camera: str = "broadcast", config=None,
                  start: int = 0, stop: Optional[int] = None) -> Path:
    """Render frames [start, stop) of `record` to an MP4 at `out` (written atomically)."""
    from tennislab.sim.world import WorldOptions, build_world
    from tennislab.viz.render import FrameStates, RenderConfig, render_video

    config = config or RenderConfig(fps=record.fps)
    stop = record.num_frames if stop is None else min(stop, record.num_frames)
    if not 0 <= start < stop:
        raise UserError(f"no frames to render in [{start}, {stop}) of the record's {record.num_frames}")
    if camera != FOLLOW and camera not in CAMERA_PRESETS:
        raise UserError(f"unknown camera '{camera}' (choose from {FOLLOW}, {', '.join(CAMERA_PRESETS)})")
    model, layouts = build_world([p.humanoid_config() for p in record.players], options=WorldOptions(surface=record.surface))
    states = record_states(record, model, layouts)
    cameras = record_cameras(record, camera)
    if isinstance(cameras, list):
        cameras = cameras[start:stop]
    states = FrameStates(qpos=states.qpos[start:stop], mocap_pos=states.mocap_pos[start:stop], trail=states.trail[start:stop])
    return render_video(model, states, cameras, out, config)


@dataclasses.dataclass
class RenderArgs:
    record: tyro.conf.Positional[Path]
    """match record (.npz) of a session or rally"""
    out: Path
    """video to write (.mp4); its resolved config goes beside it (OUT.config.json)"""
    camera: str = "broadcast"
    """follow (behind the near player, tracking it) or a preset: broadcast, far, side, high, player, orbit, broadcast_paris, ..."""
    width: int = 1280
    height: int = 720
    start_s: float = 0.0
    duration_s: Optional[float] = None
    """render only this much of the record (default: to its end)"""
    shadows: bool = True
    trail_length: int = 15
    """frames of ball trail (0: none)"""


def run(args: RenderArgs) -> Path:
    """The record's players and ball, rendered to an MP4."""
    from tennislab.viz.render import RenderConfig

    if args.out.suffix.lower() != ".mp4":
        raise UserError(f"--out must end in .mp4, got {args.out}")
    if args.start_s < 0 or (args.duration_s is not None and not args.duration_s > 0):
        raise UserError("start_s must be >= 0 and duration_s positive")
    record = MatchRecord.load(args.record)
    config = RenderConfig(width=args.width, height=args.height, fps=record.fps, shadows=args.shadows, trail_length=args.trail_length)
    config.validate(video=True)
    start = int(round(args.start_s * record.fps))
    stop = record.num_frames
    if args.duration_s is not None:
        stop = min(stop, start + max(1, int(round(args.duration_s * record.fps))))
    path = render_record(record, args.out, args.camera, config, start, stop)
    write_resolved_config(args, args.out.parent, name=args.out.name + ".config.json")
    print(f"wrote {stop - start} frames ({record.kind}, {len(record.players)} players) to {path}")
    return path
