"""Ball forecasts for observations and rewards, computed with the simulation's own integrator.

- `forecast_positions`: the ball's positions at the next control frames (the high-level policy
  observes 10 at 30 Hz, the current one first, paper section 7); `RollingForecast` keeps them
  up to date for one frame of flight per control step.
- `forecast_shot`: for a ball just hit, where and when it will first bounce, whether that is in
  the opponent's singles court, and by how much it clears the net (the estimated-bounce reward).

Both run `BallFlight.step` (eq. 10 flight, bounces, net) on the whole batch, no lookup tables.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tennislab.court.geometry import in_singles, net_height
from tennislab.physics.ball import HermitePath
from tennislab.physics.world import BOUNCE, NET, BallFlight

_CROSSING_BISECTIONS = 40

ESTIMATE_HZ = 40.0
"""RK4 rate of the control task's bounce estimates (at contact, at a handoff, in the face aim's
searches). Over 4000 returns of 8-45 m/s with up to 120 rev/s of spin, those that miss the net
bounce a median 3e-8 m (99 %: 2e-6 m, worst 9 mm) from the 1 kHz flight's point
(tennislab.sim.world.ball_flight) and none lands in or out differently, for a 25th of the
substeps. 120 Hz, the rate until session 36 (median 4e-10 m, worst 4 mm), took 2.5 times as long
on that batch."""


def forecast_positions(
    pos: np.ndarray, vel: np.ndarray, spin: np.ndarray, flight: BallFlight, frames: int = 10, rate_hz: float = 30.0
) -> np.ndarray:
    """Positions (N, frames, 3) at t = 0, 1/rate_hz, ...: the current position first."""
    return _fly_frames(pos, vel, spin, flight, frames, rate_hz)[0]


def _fly_frames(pos, vel, spin, flight: BallFlight, frames: int, rate_hz: float):
    """Positions at `frames` control frames and the ball state (pos, vel, spin) at the last one."""
    if frames < 1 or not rate_hz > 0:
        raise ValueError("need frames >= 1 and a positive rate")
    out = np.empty((len(pos), frames, 3))
    out[:, 0] = pos
    for k in range(1, frames):
        pos, vel, spin, _ = flight.step(pos, vel, spin, 1.0 / rate_hz)
        out[:, k] = pos
    return out, (np.array(pos, dtype=float), np.array(vel, dtype=float), np.array(spin, dtype=float))


class RollingForecast:
    """`forecast_positions` kept up to date frame by frame: one frame of flight per control step.

    Between two control steps a ball in free flight (bounces and the net included) follows the
    forecast already made, so each `advance` drops the oldest frame and flies the last one a
    frame further. Rows whose ball was changed from outside (a racket hit, a launch) must be
    `reset`, which forecasts them afresh.
    """

    def __init__(self, flight: BallFlight, n: int, frames: int = 10, rate_hz: float = 30.0):
        self.flight, self.frames, self.rate_hz = flight, frames, rate_hz
        self.positions = np.zeros((n, frames, 3))
        self._tail = (np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))  # state at the last frame

    def reset(self, mask: np.ndarray, pos: np.ndarray, vel: np.ndarray, spin: np.ndarray) -> np.ndarray:
        """Forecast the balls of `mask` (their current states, one row each) from scratch."""
        mask = np.asarray(mask, bool)
        if mask.any():
            positions, tail = _fly_frames(pos, vel, spin, self.flight, self.frames, self.rate_hz)
            self.positions[mask] = positions
            for mine, new in zip(self._tail, tail):
                mine[mask] = new
        return self.positions

    def advance(self) -> np.ndarray:
        """Move every forecast one control frame on; returns positions (N, frames, 3)."""
        self.positions[:, :-1] = self.positions[:, 1:]
        pos, vel, spin, _ = self.flight.step(*self._tail, 1.0 / self.rate_hz)
        self._tail = (pos, vel, spin)
        self.positions[:, -1] = pos
        return self.positions


@dataclasses.dataclass
class ShotForecast:
    """Where a shot goes, per ball (N,); NaN where something does not happen within the horizon."""

    bounced: np.ndarray        # reached the court within the horizon
    bounce_pos: np.ndarray     # (N, 3) ball centre at the first bounce
    bounce_time: np.ndarray    # seconds from now
    lands_in: np.ndarray       # first bounce inside the singles court of the target half
    hit_net: np.ndarray        # touched the net (fabric or cord) before the first bounce
    crossed_net: np.ndarray    # passed the plane of the net before the first bounce
    net_clearance: np.ndarray  # height of the ball's bottom over the cord where its centre crossed y = 0

    @property
    def bounce_xy(self) -> np.ndarray:
        """(N, 2) court point of the first bounce, NaN where the ball did not bounce."""
        return np.where(self.bounced[:, None], self.bounce_pos[:, :2], np.nan)

    @property
    def clears_net(self) -> np.ndarray:
        """Crossed to the other side without touching the net."""
        return self.crossed_net & ~self.hit_net


def forecast_shot(
    pos: np.ndarray,
    vel: np.ndarray,
    spin: np.ndarray,
    flight: BallFlight,
    target_side: np.ndarray | int | None = None,
    horizon_s: float = 4.0,
    chunk_s: float = 1.0 / 60.0,
) -> ShotForecast:
    """Fly each ball to its first bounce (or the horizon) and summarise the shot.

    `target_side` is the half the shot should land in (+1 far, -1 near); by default the half
    opposite to where each ball is now.
    """
    pos, vel, spin = (np.array(a, dtype=float) for a in (pos, vel, spin))
    n = len(pos)
    side = -np.sign(pos[:, 1]) if target_side is None else np.broadcast_to(np.asarray(target_side), (n,))
    out = ShotForecast(
        bounced=np.zeros(n, bool), bounce_pos=np.full((n, 3), np.nan), bounce_time=np.full(n, np.nan),
        lands_in=np.zeros(n, bool), hit_net=np.zeros(n, bool), crossed_net=np.zeros(n, bool),
        net_clearance=np.full(n, np.nan),
    )
    active = np.arange(n)
    r = flight.params.radius_m
    t = 0.0
    while len(active) and t < horizon_s - 1e-12:
        dt = min(chunk_s, horizon_s - t)
        p0, v0 = pos, vel
        pos, vel, spin, events = flight.step(pos, vel, spin, dt)
        m = len(active)
        t_bounce, p_bounce = events.first(BOUNCE, m)
        t_net, _ = events.first(NET, m)
        bounced = ~np.isnan(t_bounce)
        out.hit_net[active[~np.isnan(t_net) & ~(t_net > t_bounce)]] = True
        # The net plane crossing: the centre changes side of y = 0 (before any bounce this chunk).
        crossing = (p0[:, 1] * pos[:, 1] < 0.0) & ~out.crossed_net[active]
        if crossing.any():
            idx = np.nonzero(crossing)[0]
            path = HermitePath.between(p0[idx], v0[idx], pos[idx], vel[idx], dt)
            s = _plane_crossing(path)
            cross_pos = path.at(s)
            before_bounce = ~(s * dt > np.nan_to_num(t_bounce[idx], nan=np.inf))
            rows = active[idx[before_bounce]]
            out.crossed_net[rows] = True
            cp = cross_pos[before_bounce]
            out.net_clearance[rows] = cp[:, 2] - r - net_height(cp[:, 0])
        done = active[bounced]
        out.bounced[done] = True
        out.bounce_pos[done] = p_bounce[bounced]
        out.bounce_time[done] = t + t_bounce[bounced]
        t += dt
        keep = ~bounced
        active, pos, vel, spin = active[keep], pos[keep], vel[keep], spin[keep]
    out.lands_in = out.bounced & in_singles(np.nan_to_num(out.bounce_pos[:, :2], nan=np.inf), side)
    return out


def _plane_crossing(path: HermitePath) -> np.ndarray:
    """Fraction of the step where the path's y crosses 0 (it changes sign over the step)."""
    lo, hi = np.zeros(len(path.h)), np.ones(len(path.h))
    start_sign = np.sign(path.coef[:, 0, 1])
    for _ in range(_CROSSING_BISECTIONS):
        mid = 0.5 * (lo + hi)
        same = np.sign(path.at(mid)[:, 1]) == start_sign
        lo = np.where(same, mid, lo)
        hi = np.where(same, hi, mid)
    return 0.5 * (lo + hi)
