"""The simulated court: ground, one or two players, court visuals and a visual-only ball.

The near player (index 0) stands behind the y < 0 baseline facing +y; a far player (index 1)
behind the y > 0 baseline facing -y. The ball the renderer shows is a mocap body: the physical
ball is ours (tennislab.physics, flown by BatchedSim), never a MuJoCo body, because MuJoCo's air
model is slow and does not match eq. 10 (facts.md).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import mujoco
import numpy as np

from tennislab.court.geometry import BASELINE_Y
from tennislab.court.scene import add_ball_marker, add_court, surface_style
from tennislab.errors import UserError
from tennislab.humanoid.builder import HumanoidConfig, HumanoidLayout, build_spec, set_physics_options
from tennislab.physics.ball import BallParams
from tennislab.physics.surface import get_surface
from tennislab.physics.world import BallFlight
from tennislab.sim.core import BatchedSim, RacketSite, SimConfig, add_racket_sensors

PLAYER_PREFIXES = ("near_", "far_")
BALL_MARKER = "ball"
# Court presets that bounce like another: an indoor court is a hard court.
_BALL_SURFACE = {"indoor": "hard"}


@dataclasses.dataclass(frozen=True)
class WorldOptions:
    surface: str = "hard"
    """court preset: hard, indoor, clay or grass (colours and ball bounce)"""
    behind_baseline_m: float = 1.0
    """where the players start, behind their baselines"""
    foot_friction: float = 1.0
    """sliding friction between the players' geoms and the ground"""


def build_world(
    players: Sequence[HumanoidConfig], physics_hz: int = 120, options: WorldOptions = WorldOptions()
) -> tuple[mujoco.MjModel, list[HumanoidLayout]]:
    """Compile the court with `players` (near first) and return it with each player's layout."""
    if not 1 <= len(players) <= 2:
        raise UserError(f"a world holds one or two players, got {len(players)}")
    spec = mujoco.MjSpec()
    spec.modelname = "tennis_court"
    set_physics_options(spec, 1.0 / physics_hz)
    add_court(spec, options.surface)
    spec.geom("ground").friction = [options.foot_friction, 0.005, 0.0001]
    y = BASELINE_Y + options.behind_baseline_m
    for cfg, prefix, side in zip(players, PLAYER_PREFIXES, (-1.0, 1.0)):
        # The far player is turned half a turn about z so that it faces -y.
        quat = [1.0, 0.0, 0.0, 0.0] if side < 0 else [0.0, 0.0, 0.0, 1.0]
        frame = spec.worldbody.add_frame(pos=[0.0, side * y, 0.0], quat=quat)
        # The loop reads its own racket sensors (add_racket_sensors); the builder's would only cost time.
        player = build_spec(dataclasses.replace(cfg, timestep=1.0 / physics_hz, racket_sensors=False))
        spec.attach(player, frame=frame, prefix=prefix)
        add_racket_sensors(spec, prefix + "racket_head")
    add_ball_marker(spec, BALL_MARKER)
    model = spec.compile()
    return model, [HumanoidLayout.from_model(model, prefix) for prefix in PLAYER_PREFIXES[: len(players)]]


def ball_flight(surface: str, physics_hz: int, params: BallParams = BallParams()) -> BallFlight:
    """The ball's dynamics for the loop: one RK4 step per physics step.

    Measured: a 28 m/s groundstroke with topspin, flown 1.5 s through its bounce at 120 Hz, ends
    within 1e-9 m of the 1 kHz default, for about a sixth of the cost; bounces and the net are
    still found inside the step.
    """
    surface_style(surface)  # a court surface the scene knows, or a UserError naming those it does
    return BallFlight(surface=get_surface(_BALL_SURFACE.get(surface, surface)), params=params, substep_hz=physics_hz)


def racket_sites(players: Sequence[HumanoidConfig], layouts: Sequence[HumanoidLayout]) -> list[RacketSite]:
    """Each player's racket head as the ball loop sees it: its site and real head dimensions."""
    return [
        RacketSite(
            site=layout.prefix + "racket_head",
            head=cfg.racket.contact_head(),
        )
        for cfg, layout in zip(players, layouts)
    ]


def make_sim(
    players: Sequence[HumanoidConfig], cfg: SimConfig, options: WorldOptions = WorldOptions()
) -> tuple[BatchedSim, list[HumanoidLayout]]:
    """A BatchedSim of the court with `players`, their rackets and a ball in the loop."""
    model, layouts = build_world(players, cfg.physics_hz, options)
    sim = BatchedSim(model, cfg, rackets=racket_sites(players, layouts), flight=ball_flight(options.surface, cfg.physics_hz))
    return sim, layouts


def standing_qpos(model: mujoco.MjModel) -> np.ndarray:
    """The model's default pose: every player standing at its start, facing the net."""
    return model.qpos0.copy()
