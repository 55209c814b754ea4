"""`tennislab demo`: the ball machine alone, with a player waiting in its ready stance.

Launches incoming balls from the paper's distribution toward a player waiting in the ready stance
behind the near baseline, flies them with eq. 10 (drag, Magnus) and the bounce model, renders the broadcast view to
an MP4 with a ball trail, and prints where each ball landed.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from tennislab.config import write_resolved_config
from tennislab.court.geometry import in_singles
from tennislab.errors import UserError
from tennislab.humanoid.builder import HumanoidConfig
from tennislab.io import write_json
from tennislab.physics.launcher import LaunchConfig, sample_launches
from tennislab.physics.world import BOUNCE, NET
from tennislab.motion.commands import clip_qpos
from tennislab.motion.generator.library import generate_clips
from tennislab.sim.world import BALL_MARKER, WorldOptions, ball_flight, build_world
from tennislab.viz.cameras import camera_preset
from tennislab.viz.render import FrameStates, RenderConfig, render_video


@dataclasses.dataclass
class DemoConfig:
    out: Path = Path("out/demo")
    """output folder: demo.mp4, summary.json, config.json"""
    balls: int = 3
    """incoming balls, launched one after another"""
    seed: int = 0
    surface: str = "hard"
    """court preset: hard, indoor, clay or grass"""
    camera: str = "broadcast"
    """camera preset (broadcast, far_end, side, high, near_player)"""
    physics_hz: int = 360
    render: RenderConfig = dataclasses.field(default_factory=lambda: RenderConfig(width=640, height=360))


def simulate_balls(cfg: DemoConfig) -> tuple[np.ndarray, list[dict]]:
    """Fly cfg.balls launches in sequence; returns ball positions per video frame and the landings."""
    if cfg.balls < 1:
        raise UserError(f"--balls must be at least 1, got {cfg.balls}")
    launch = sample_launches(cfg.balls, cfg.seed, LaunchConfig())
    flight = ball_flight(cfg.surface, cfg.physics_hz)
    dt = 1.0 / cfg.physics_hz
    steps_per_frame = max(1, round(cfg.physics_hz / cfg.render.fps))
    frames, landings = [], []
    for i in range(cfg.balls):
        pos, vel, spin = launch.pos[i : i + 1], launch.vel[i : i + 1], launch.spin[i : i + 1]
        n_frames = int(round(launch.interval[i] * cfg.render.fps))
        first_bounce = None
        for _ in range(n_frames):
            frames.append(pos[0].copy())
            for _ in range(steps_per_frame):
                pos, vel, spin, events = flight.step(pos, vel, spin, dt)
                if first_bounce is None and (events.kind == BOUNCE).any():
                    first_bounce = events.pos[events.kind == BOUNCE][0]
                if first_bounce is None and (events.kind == NET).any():
                    first_bounce = np.full(3, np.nan)
        speed = float(np.linalg.norm(launch.vel[i]))
        landing = {
            "ball": i,
            "launch_speed_m_s": speed,
            "spin_rev_s": float(np.linalg.norm(launch.spin[i]) / (2 * np.pi)),
            "bounce": None if first_bounce is None or np.isnan(first_bounce).any() else first_bounce[:2].tolist(),
        }
        landing["in"] = landing["bounce"] is not None and bool(in_singles(np.array(landing["bounce"]), -1))
        landings.append(landing)
    return np.array(frames), landings


def run(cfg: DemoConfig) -> None:
    """Render incoming balls over the court from the broadcast camera and print where they landed."""
    camera = camera_preset(cfg.camera)
    ball_path, landings = simulate_balls(cfg)
    # The player waits in the ready stance that opens a generated point (tennislab.motion.generator).
    ready = next(generate_clips("rh1", minutes=0.05, seed=cfg.seed)).slice(0, 1)
    player = dataclasses.replace(HumanoidConfig(shape=ready.shape), grip=ready.meta["grip"])
    model, layouts = build_world([player], physics_hz=cfg.physics_hz, options=WorldOptions(surface=cfg.surface))
    qpos = np.repeat(clip_qpos(ready, model, layouts[0]), len(ball_path), axis=0)
    mocap_bodies = np.nonzero(model.body_mocapid >= 0)[0]
    mocap = np.zeros((len(ball_path), model.nmocap, 3))
    mocap[:, model.body_mocapid[mocap_bodies]] = model.body_pos[mocap_bodies]
    mocap[:, model.body(BALL_MARKER).mocapid[0]] = ball_path
    video = render_video(model, FrameStates(qpos=qpos, mocap_pos=mocap, trail=ball_path), camera,
                         cfg.out / "demo.mp4", cfg.render)
    write_resolved_config(cfg, cfg.out)
    write_json(cfg.out / "summary.json", {"landings": landings, "video": str(video)})
    for landing in landings:
        where = "net" if landing["bounce"] is None else "x = {:+.2f} m, y = {:+.2f} m".format(*landing["bounce"])
        verdict = "in" if landing["in"] else "out"
        print(f"ball {landing['ball']}: {landing['launch_speed_m_s']:.1f} m/s, {landing['spin_rev_s']:.0f} rev/s "
              f"-> bounced at {where} ({verdict})")
    print(f"wrote {video}")
