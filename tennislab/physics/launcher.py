"""The ball machine of training and evaluation (paper section 7.2; ranges in facts.md).

Balls leave from near the opponent's baseline at 25-35 m/s with 0-50 rev/s of topspin or
backspin, aimed at a point between the service line and the baseline on the player's side.
Every candidate is flown with the simulation's own BallFlight, and kept only if it clears the
net, bounces inside that region and rises above 1 m after the bounce (vectorised rejection
sampling, in rounds until enough are kept). Seeded: the same seed gives the same balls.
`RALLY_LAUNCH` widens the distribution to the balls rallies hand over (beyond the paper).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np

from tennislab.court.geometry import BASELINE_Y, SERVICE_LINE_Y
from tennislab.physics.forecast import forecast_shot
from tennislab.physics.world import BOUNCE, NET, BallFlight

Range = tuple[float, float]


@dataclasses.dataclass(frozen=True)
class LaunchConfig:
    """Launch distribution, written for balls coming to the near player (y < 0)."""

    origin_x: Range = (-4.0, 4.0)
    origin_y: Range = (12.0, 13.0)
    origin_z: Range = (1.0, 1.5)
    speed: Range = (25.0, 35.0)
    """m/s (paper)"""
    spin_rps: Range = (0.0, 50.0)
    """revolutions per second (paper), about the horizontal axis across the flight"""
    topspin_fraction: float = 1.0
    elevation_deg: Range = (-6.0, 30.0)
    """bracket of the launch elevation, which is solved per ball to land on its aim point"""
    aim_iterations: int = 4
    aim_substep_hz: float = 240.0
    """RK4 rate of the aiming flights (the screening flight uses the simulation's own)"""
    bounce_x: Range = (-3.0, 3.0)
    bounce_y: Range = (-BASELINE_Y, -SERVICE_LINE_Y)
    """between the service line and the baseline of the player's half (paper)"""
    min_rise_m: float = 1.0
    """the ball's centre must rise above this after bouncing"""
    interval_s: Range = (2.0, 2.5)
    """time between launches"""
    toward: int = -1
    """-1: balls come to the near player (as written); +1: mirrored, to the far player"""
    physics_dt: float = 1.0 / 120.0
    max_rounds: int = 50


RALLY_LAUNCH = LaunchConfig(speed=(15.0, 35.0), spin_rps=(0.0, 60.0), topspin_fraction=0.5, bounce_y=(-BASELINE_Y, -4.0), min_rise_m=0.8)
"""The launcher widened to the balls rallies hand over (beyond the paper): the shipped
controllers' returns in `tennislab rally` (with both aims) came at 17-18 m/s median, nearly all
with 20-60 rev/s of backspin, and bounced from near the net to the baseline, where the paper's
launcher sends 25-35 m/s topspin balls deep; rh1, which hits 0.84 of the paper's launches, hit
20 of 60 launches at 15-22 m/s with backspin (session 24)."""

SLICE_LAUNCH = dataclasses.replace(RALLY_LAUNCH, speed=(16.0, 26.0), spin_rps=(30.0, 75.0), topspin_fraction=0.0)
"""Backspin balls only (beyond the paper): what the near player hands the far one in the planned
main job, where rh1's returns came at 17-25 m/s (10-90 %) with 33-72 rev/s of backspin (median
54; session 28), which `RALLY_LAUNCH` draws with topspin half the time."""

LauncherName = Literal["paper", "rally", "slice"]
LAUNCHERS: dict[str, LaunchConfig] = {"paper": LaunchConfig(), "rally": RALLY_LAUNCH, "slice": SLICE_LAUNCH}
"""the launchers a run can name (`--launcher`, a `LauncherName`): the paper's (the evaluation
protocol's), the rally-like one and the slices of the main job's near player"""


@dataclasses.dataclass
class Launch:
    """N accepted balls: launch state, where they bounce, and the wait before each launch."""

    pos: np.ndarray          # (N, 3)
    vel: np.ndarray          # (N, 3)
    spin: np.ndarray         # (N, 3) rad/s
    bounce_pos: np.ndarray   # (N, 3)
    bounce_time: np.ndarray  # (N,) seconds after launch
    interval: np.ndarray     # (N,) seconds
    acceptance: float        # fraction of candidates kept

    def take(self, rows: np.ndarray) -> "Launch":
        """The balls at `rows` (copies, in that order)."""
        return Launch(pos=self.pos[rows], vel=self.vel[rows], spin=self.spin[rows], bounce_pos=self.bounce_pos[rows],
                      bounce_time=self.bounce_time[rows], interval=self.interval[rows], acceptance=self.acceptance)

    @staticmethod
    def in_flight(pos: np.ndarray, vel: np.ndarray, spin: np.ndarray, flight: BallFlight, horizon_s: float = 5.0) -> "Launch":
        """Balls already flying (a rally's returns, handed to their receiver) as launches from
        where they are now: their first bounce found by `flight` (NaN where none within
        `horizon_s`), no wait before them."""
        shot = forecast_shot(pos, vel, spin, flight, target_side=-1, horizon_s=horizon_s, chunk_s=0.1)
        return Launch(pos=np.array(pos, dtype=float), vel=np.array(vel, dtype=float), spin=np.array(spin, dtype=float),
                      bounce_pos=shot.bounce_pos, bounce_time=shot.bounce_time, interval=np.zeros(len(pos)), acceptance=1.0)

    @staticmethod
    def concatenate(parts: list["Launch"]) -> "Launch":
        """The balls of `parts` in order (the first part's acceptance)."""
        rows = {f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(Launch) if f.name != "acceptance"}
        return Launch(**rows, acceptance=parts[0].acceptance)


def _uniform(rng: np.random.Generator, bounds: Range, n: int) -> np.ndarray:
    return rng.uniform(bounds[0], bounds[1], n)


def draw_candidates(
    rng: np.random.Generator, n: int, cfg: LaunchConfig, flight: BallFlight
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n launch states before screening: (pos, vel, spin), each (n, 3), toward the near half.

    Origin, speed, spin and the aim point are drawn uniformly; the elevation is then solved per
    ball so that its flight lands on the aim point, which keeps speed and spin uniform among the
    accepted balls (a uniformly drawn elevation would keep mostly the slow ones).
    """
    pos = np.stack([_uniform(rng, cfg.origin_x, n), _uniform(rng, cfg.origin_y, n), _uniform(rng, cfg.origin_z, n)], 1)
    aim = np.stack([_uniform(rng, cfg.bounce_x, n), _uniform(rng, cfg.bounce_y, n)], 1)
    heading = aim - pos[:, :2]
    distance = np.linalg.norm(heading, axis=1)
    heading /= distance[:, None]
    speed = _uniform(rng, cfg.speed, n)
    # Topspin turns about z x heading (the ball's top moves forward, Magnus pushes down).
    spin_axis = np.stack([-heading[:, 1], heading[:, 0], np.zeros(n)], 1)
    sign = np.where(rng.random(n) < cfg.topspin_fraction, 1.0, -1.0)
    spin = spin_axis * (sign * 2.0 * math.pi * _uniform(rng, cfg.spin_rps, n))[:, None]

    def velocity(elevation: np.ndarray) -> np.ndarray:
        horizontal = heading * (speed * np.cos(elevation))[:, None]
        return np.concatenate([horizontal, (speed * np.sin(elevation))[:, None]], 1)

    # Aiming only picks the elevation (screening flies the real thing), so coarser RK4 substeps do.
    aim_flight = dataclasses.replace(flight, substep_hz=cfg.aim_substep_hz)

    def carry(elevation: np.ndarray) -> np.ndarray:
        """Horizontal distance to the first bounce (inf if the ball has not landed in time)."""
        shot = forecast_shot(pos, velocity(elevation), spin, aim_flight, horizon_s=3.0, chunk_s=cfg.physics_dt)
        return np.where(shot.bounced, np.linalg.norm(shot.bounce_pos[:, :2] - pos[:, :2], axis=1), np.inf)

    # Regula falsi (Illinois) on the elevation, bracketed by the configured range.
    lo = np.full(n, np.radians(cfg.elevation_deg[0]))
    hi = np.full(n, np.radians(cfg.elevation_deg[1]))
    f_lo, f_hi = carry(lo) - distance, np.minimum(carry(hi) - distance, 1e3)
    elevation = hi.copy()
    for _ in range(cfg.aim_iterations):
        elevation = np.where(f_hi > f_lo, lo - f_lo * (hi - lo) / np.where(f_hi > f_lo, f_hi - f_lo, 1.0), hi)
        elevation = np.clip(elevation, lo, hi)
        f = np.minimum(carry(elevation) - distance, 1e3)
        short = f < 0.0
        lo, f_lo, f_hi = np.where(short, elevation, lo), np.where(short, f, f_lo), np.where(short, 0.5 * f_hi, f_hi)
        hi, f_hi, f_lo = np.where(short, hi, elevation), np.where(short, f_hi, f), np.where(short, f_lo, 0.5 * f_lo)
    return pos, velocity(elevation), spin


def screen(pos, vel, spin, flight: BallFlight, cfg: LaunchConfig, horizon_s: float = 5.0):
    """Fly candidates until they rise above min_rise_m after the bounce or fall back: (accepted
    mask, bounce pos, bounce time)."""
    n = len(pos)
    bounce_pos = np.full((n, 3), np.nan)
    bounce_time = np.full(n, np.nan)
    rejected = np.zeros(n, bool)
    rise = np.full(n, -np.inf)
    active = np.arange(n)
    t = 0.0
    while len(active) and t < horizon_s:
        pos, vel, spin, events = flight.step(pos, vel, spin, cfg.physics_dt)
        m = len(active)
        t_bounce, p_bounce = events.first(BOUNCE, m)
        had_bounced = ~np.isnan(bounce_time[active])
        rejected[active[events.happened(NET, m) & ~had_bounced]] = True  # the net before the bounce
        fresh = ~np.isnan(t_bounce) & ~had_bounced
        bounce_pos[active[fresh]] = p_bounce[fresh]
        bounce_time[active[fresh]] = t + t_bounce[fresh]
        after = had_bounced | fresh
        rise[active[after]] = np.maximum(rise[active[after]], pos[after, 2])
        rejected[active[~after & (pos[:, 1] < cfg.bounce_y[0])]] = True  # past the region in the air: long
        t += cfg.physics_dt
        finished = rejected[active] | (after & ((rise[active] > cfg.min_rise_m) | ~fresh & (vel[:, 2] < 0.0)))
        keep = ~finished
        active, pos, vel, spin = active[keep], pos[keep], vel[keep], spin[keep]
    bx, by = bounce_pos[:, 0], bounce_pos[:, 1]
    in_region = (bx >= cfg.bounce_x[0]) & (bx <= cfg.bounce_x[1]) & (by >= cfg.bounce_y[0]) & (by <= cfg.bounce_y[1])
    accepted = ~rejected & in_region & (rise > cfg.min_rise_m)
    return accepted, bounce_pos, bounce_time


def sample_launches(n: int, seed: int | np.random.Generator, cfg: LaunchConfig = LaunchConfig(),
                    flight: BallFlight = BallFlight()) -> Launch:
    """n accepted incoming balls drawn from the launch distribution."""
    if n < 0:
        raise ValueError("n must be >= 0")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    kept: list[tuple[np.ndarray, ...]] = []
    count, tried, rate = 0, 0, 0.3
    for _ in range(cfg.max_rounds):
        if count >= n:
            break
        batch = max(16, math.ceil((n - count) / max(rate, 0.05) * 1.2))
        pos, vel, spin = draw_candidates(rng, batch, cfg, flight)
        ok, bounce_pos, bounce_time = screen(pos, vel, spin, flight, cfg)
        tried += batch
        kept.append(tuple(a[ok] for a in (pos, vel, spin, bounce_pos, bounce_time)))
        count += int(ok.sum())
        rate = max(count / tried, 1e-3)
    else:
        if count < n:
            raise RuntimeError(f"launch distribution too narrow: {count} of {n} balls after {tried} tries")
    pos, vel, spin, bounce_pos, bounce_time = (np.concatenate(parts)[:n] for parts in zip(*kept))
    if cfg.toward > 0:
        mirror = np.array([-1.0, -1.0, 1.0])  # a half turn about z: the same shot to the far player
        pos, vel, spin, bounce_pos = pos * mirror, vel * mirror, spin * mirror, bounce_pos * mirror
    interval = _uniform(rng, cfg.interval_s, n)
    return Launch(pos, vel, spin, bounce_pos, bounce_time, interval, acceptance=count / max(tried, 1))
