"""`tennislab bench ball`: the ball's hot paths on a batch the size of a training run.

Three groups, each timed interleaved (tennislab.benchmark.compare): flight integration
(ball-steps/s), forecasts for 4,096 balls (balls/s, and so seconds per call), and the swept
racket test (ball-steps/s with the heads out of reach, the usual case, and within reach).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json

import numpy as np

from tennislab import benchmark
from tennislab.errors import UserError
from tennislab.physics.forecast import ESTIMATE_HZ, RollingForecast, forecast_positions, forecast_shot
from tennislab.physics.racket import swept_racket_hit
from tennislab.physics.world import BallFlight


@dataclasses.dataclass
class BenchBallArgs:
    balls: int = 4096
    """batch size"""
    rounds: int = 3
    """timed rounds per candidate (median reported)"""
    seed: int = 0
    json: bool = False
    """print one JSON object"""


def _incoming(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Balls just leaving the far baseline toward the near court: 25-35 m/s, 5-15 deg, topspin."""
    rng = np.random.default_rng(seed)
    pos = np.stack([rng.uniform(-4, 4, n), rng.uniform(12, 13, n), rng.uniform(1, 1.5, n)], 1)
    speed, elevation = rng.uniform(25, 35, n), np.radians(rng.uniform(5, 15, n))
    vel = np.stack([rng.uniform(-0.1, 0.1, n) * speed, -np.cos(elevation) * speed, np.sin(elevation) * speed], 1)
    spin = np.stack([rng.uniform(0, 2 * np.pi * 50, n), np.zeros(n), np.zeros(n)], 1)  # +x: topspin toward -y
    return pos, vel, spin


def _racket_case(n: int, dt: float, reach: bool, seed: int):
    """Heads facing incoming balls 60 m/s apart; `reach`: each ball is within one step of its head."""
    rng = np.random.default_rng(seed)
    flight = BallFlight()
    speed = 60.0
    c0 = np.stack([rng.uniform(-0.3, 0.3, n), np.full(n, -11.0), rng.uniform(0.6, 1.2, n)], 1)
    c1 = c0 + np.array([0.0, 20.0 * dt, 0.0])
    face_back = np.tile([np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0.0, 0.0], (n, 1))  # strings' normal along +y
    gap = rng.uniform(0.0, 1.0, n) * (speed - 20.0) * dt if reach else np.full(n, 5.0)
    p0 = c0 + np.stack([rng.uniform(-0.2, 0.2, n), 0.06 + gap, rng.uniform(-0.2, 0.2, n)], 1)
    v0 = np.tile([0.0, -(speed - 20.0), 0.0], (n, 1))
    spin = np.zeros((n, 3))
    p1, v1, _, _ = flight.step(p0, v0, spin, dt)
    return lambda: swept_racket_hit(p0, v0, p1, v1, spin, c0, face_back, c1, face_back, dt)


def ball(args: BenchBallArgs) -> None:
    """Run the ball benchmarks and print their figures."""
    if args.balls < 1 or args.rounds < 1:
        raise UserError("--balls and --rounds must be >= 1")
    n = args.balls
    pos, vel, spin = _incoming(n, args.seed)
    flight = BallFlight()
    coarse = dataclasses.replace(flight, substep_hz=240.0)
    estimate = dataclasses.replace(flight, substep_hz=ESTIMATE_HZ)
    rolling = RollingForecast(flight, n)
    rolling.reset(np.ones(n, bool), pos, vel, spin)
    groups = {
        "flight": (
            {
                "BallFlight.step at 120 Hz (9 RK4 substeps)": (lambda: flight.step(pos, vel, spin, 1 / 120), n),
                "BallFlight.step at 360 Hz (3 RK4 substeps)": (lambda: flight.step(pos, vel, spin, 1 / 360), n),
            },
            "ball-steps",
        ),
        "forecast": (
            {
                "forecast_positions 10 frames at 30 Hz, 1 kHz substeps": (
                    lambda: forecast_positions(pos, vel, spin, flight), n),
                "forecast_positions 10 frames at 30 Hz, 240 Hz substeps": (
                    lambda: forecast_positions(pos, vel, spin, coarse), n),
                "RollingForecast.advance (one frame), 1 kHz substeps": (rolling.advance, n),
                "forecast_shot to the first bounce, 1 kHz substeps": (lambda: forecast_shot(pos, vel, spin, flight), n),
                f"forecast_shot to the first bounce, {ESTIMATE_HZ:g} Hz substeps (the control task's estimates)": (
                    lambda: forecast_shot(pos, vel, spin, estimate), n),
            },
            "balls",
        ),
        "racket": (
            {
                "swept test at 120 Hz, heads out of reach": (_racket_case(n, 1 / 120, False, args.seed), n),
                "swept test at 120 Hz, every ball within reach": (_racket_case(n, 1 / 120, True, args.seed), n),
                "swept test at 30 Hz, every ball within reach": (_racket_case(n, 1 / 30, True, args.seed), n),
            },
            "ball-steps",
        ),
    }
    # What the cheaper forecast costs in accuracy, measured on the same balls.
    deviation = np.abs(forecast_positions(pos, vel, spin, coarse) - forecast_positions(pos, vel, spin, flight)).max()
    exact, estimated = forecast_shot(pos, vel, spin, flight), forecast_shot(pos, vel, spin, estimate)
    clean = exact.bounced & ~exact.hit_net
    bounce_gap = np.linalg.norm(estimated.bounce_pos[clean] - exact.bounce_pos[clean], axis=1)
    extras = {"forecast": {"max_deviation_240hz_vs_1khz_m": float(deviation),
                           "max_bounce_gap_estimate_vs_1khz_m": float(bounce_gap.max(initial=0.0)),
                           "lands_in_disagreements_estimate_vs_1khz": int((estimated.lands_in != exact.lands_in).sum())}}
    results = {}
    for name, (candidates, unit) in groups.items():
        timings = benchmark.compare(candidates, unit=unit, rounds=args.rounds)
        title = f"ball {name}, {n} balls"
        if args.json:
            with contextlib.redirect_stdout(io.StringIO()):
                results[name] = benchmark.report(title, timings, extra=extras.get(name))
        else:
            benchmark.report(title, timings, extra=extras.get(name))
            for key, value in extras.get(name, {}).items():
                print(f"  {key}: {value:.3g}")
    if args.json:
        machine = benchmark.machine_description()
        print(json.dumps({"benchmark": "ball", "machine": machine, "balls": n, "groups": results}, indent=2))
