"""`tennislab ball`: fly one ball from a given state and report its bounces, net contacts and path."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from tennislab.errors import UserError
from tennislab.physics.ball import BallParams
from tennislab.physics.surface import SURFACES, get_surface
from tennislab.physics.world import EVENT_NAMES, BallFlight

MAX_SAMPLES = 1_000_000


@dataclasses.dataclass
class BallArgs:
    pos: list[float]
    """X Y Z: ball centre in the court frame, metres (z >= the ball's radius)"""
    vel: list[float]
    """VX VY VZ: velocity, m/s"""
    spin: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    """WX WY WZ: angular velocity, rad/s (court frame)"""
    surface: str = "hard"
    """court surface: hard, clay or grass"""
    seconds: float = 3.0
    """how long to simulate"""
    dt: float = 1.0 / 120.0
    """physics step and trajectory sampling interval, seconds"""
    json: bool = False
    """print one JSON object with constants, events and trajectory"""
    params: BallParams = BallParams()


def _vector(name: str, values: list[float]) -> np.ndarray:
    if len(values) != 3:
        raise UserError(f"--{name} takes 3 values (x y z), got {len(values)}")
    vec = np.asarray(values, dtype=float)
    if not np.isfinite(vec).all():
        raise UserError(f"--{name} must be finite numbers, got {values}")
    return vec


def _check(args: BallArgs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pos, vel, spin = _vector("pos", args.pos), _vector("vel", args.vel), _vector("spin", args.spin)
    if args.surface not in SURFACES:
        raise UserError(f"unknown surface '{args.surface}' (choose from {', '.join(SURFACES)})")
    for name in ("seconds", "dt"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0.0):
            raise UserError(f"--{name} must be a positive number, got {value}")
    if args.seconds / args.dt > MAX_SAMPLES:
        raise UserError(f"--seconds / --dt gives more than {MAX_SAMPLES} samples: use a larger --dt")
    may_be_zero = ("air_density", "drag_coefficient")  # a vacuum is a valid experiment
    for field in dataclasses.fields(BallParams):
        value = getattr(args.params, field.name)
        if not (math.isfinite(value) and (value > 0.0 or value == 0.0 and field.name in may_be_zero)):
            raise UserError(f"--params.{field.name.replace('_', '-')} must be a positive number, got {value}")
    if pos[2] < args.params.radius_m:
        raise UserError(
            f"the ball is below the ground: centre height {pos[2]:g} m is less than its radius "
            f"{args.params.radius_m:g} m"
        )
    return pos, vel, spin


def simulate(args: BallArgs) -> dict:
    """The ball's flight as plain data: constants, events, trajectory (what --json prints)."""
    pos, vel, spin = (a[None] for a in _check(args))
    flight = BallFlight(surface=get_surface(args.surface), params=args.params)
    steps = int(math.floor(args.seconds / args.dt + 1e-9))
    times = np.arange(steps + 1) * args.dt
    samples = np.empty((steps + 1, 3, 3))
    samples[0] = pos[0], vel[0], spin[0]
    events = []
    for k in range(steps):
        pos, vel, spin, ev = flight.step(pos, vel, spin, args.dt)
        samples[k + 1] = pos[0], vel[0], spin[0]
        for i in range(len(ev.ball)):  # one ball: a handful of events in all
            events.append({
                "type": EVENT_NAMES[int(ev.kind[i])], "t": float(times[k] + ev.t[i]), "pos": ev.pos[i].tolist(),
                "vel_before": ev.vel_before[i].tolist(), "vel_after": ev.vel_after[i].tolist(),
                "spin_before": ev.spin_before[i].tolist(), "spin_after": ev.spin_after[i].tolist(),
            })
    if not np.isfinite(samples).all():
        raise UserError("the flight became non-finite: check the ball parameters")
    return {
        "constants": dataclasses.asdict(args.params),
        "surface": dataclasses.asdict(flight.surface),
        "dt": args.dt,
        "events": events,
        "trajectory": [
            {"t": float(t), "pos": s[0].tolist(), "vel": s[1].tolist(), "spin": s[2].tolist()}
            for t, s in zip(times, samples)
        ],
    }


def _summary(result: dict) -> str:
    traj, events = result["trajectory"], result["events"]
    bounces = [e for e in events if e["type"] == "bounce"]
    nets = [e for e in events if e["type"] == "net"]
    lines = [
        f"ball on {result['surface']['name']}: {len(bounces)} bounce(s), {len(nets)} net contact(s) "
        f"in {traj[-1]['t']:.3f} s"
    ]
    for e in events[:6]:
        x, y, _ = e["pos"]
        speed = (np.linalg.norm(e["vel_before"]), np.linalg.norm(e["vel_after"]))
        lines.append(
            f"  {e['type']:<6} t={e['t']:.3f} s at x={x:+.2f} y={y:+.2f} m, speed {speed[0]:.1f} -> {speed[1]:.1f} m/s"
        )
    if len(events) > 6:
        lines.append(f"  ... {len(events) - 6} more")
    end = traj[-1]
    lines.append(
        f"  end: pos ({', '.join(f'{v:+.2f}' for v in end['pos'])}) m, speed {np.linalg.norm(end['vel']):.1f} m/s"
    )
    return "\n".join(lines)


def ball(args: BallArgs) -> None:
    """Simulate one ball: flight with drag and Magnus, bounces, net."""
    result = simulate(args)
    print(json.dumps(result) if args.json else _summary(result))
