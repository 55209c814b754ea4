"""Advancing N balls through one physics step: flight, court bounces and the net, as events.

`BallFlight.step` is what the simulation calls every physics step (before its racket test). It
cuts the step into RK4 substeps at >= 1 kHz; inside a substep where a ball may touch the court
or the net, the contact time is found on the substep's cubic path (sampling, then bisection), the
ball is integrated exactly to that time, the impulse is applied, and the rest of the substep is
integrated with the new velocity and spin. Every bounce and net contact comes back as a row of
`StepEvents`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tennislab.court.geometry import NET_HEIGHT_POST, NET_POST_X, net_height
from tennislab.physics.ball import (
    MIN_SUBSTEP_HZ, BallParams, HermitePath, rk4_step, rk4_step_t, spin_speed_of, substeps_for,
)
from tennislab.physics.surface import SURFACES, Surface, sphere_impact

BOUNCE, NET = 0, 1
EVENT_NAMES = {BOUNCE: "bounce", NET: "net"}
_SAMPLES = 16      # fewest samples of a substep's path before bisection
_MAX_SAMPLES = 4096
_BISECTIONS = 24   # bisections of the first sampled interval that touches: 2^-24 of a substep
_NEWTON = 6        # Newton iterations on the height cubic for court contacts


@dataclasses.dataclass(frozen=True)
class NetModel:
    """The net is soft: a ball that hits the fabric loses nearly all its speed across it."""

    restitution: float = 0.1
    friction: float = 0.4


@dataclasses.dataclass
class StepEvents:
    """Contacts during one step, one row each, in time order per ball."""

    ball: np.ndarray          # (K,) index of the ball
    kind: np.ndarray          # (K,) BOUNCE or NET
    t: np.ndarray             # (K,) seconds since the start of the step
    pos: np.ndarray           # (K, 3) ball centre at contact
    vel_before: np.ndarray
    vel_after: np.ndarray
    spin_before: np.ndarray
    spin_after: np.ndarray

    @classmethod
    def concatenate(cls, parts: list["StepEvents"]) -> "StepEvents":
        if not parts:
            return cls(np.zeros(0, int), np.zeros(0, np.int8), np.zeros(0), *[np.zeros((0, 3))] * 5)
        cat = {f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(cls)}
        order = np.lexsort((cat["t"], cat["ball"]))
        return cls(**{k: v[order] for k, v in cat.items()})

    def happened(self, kind: int, n_balls: int) -> np.ndarray:
        """(n_balls,) mask of the balls with at least one event of `kind` in the step."""
        mask = np.zeros(n_balls, bool)
        mask[self.ball[self.kind == kind]] = True
        return mask

    def first(self, kind: int, n_balls: int) -> tuple[np.ndarray, np.ndarray]:
        """(t, pos) of each ball's first event of `kind`: (n_balls,), (n_balls, 3), NaN where none."""
        t = np.full(n_balls, np.nan)
        pos = np.full((n_balls, 3), np.nan)
        sel = np.nonzero(self.kind == kind)[0][::-1]  # reversed so that the first event is written last
        t[self.ball[sel]] = self.t[sel]
        pos[self.ball[sel]] = self.pos[sel]
        return t, pos


def net_gap(pos: np.ndarray, radius: float) -> np.ndarray:
    """Distance from the ball's surface to the net (fabric plane y = 0 under the cord, and the cord).

    Negative when they overlap, +inf beside the posts, where there is no net.
    """
    x, y, z = pos[..., 0], pos[..., 1], pos[..., 2]
    top = net_height(x)
    over = np.maximum(z - top, 0.0)
    gap = np.sqrt(y**2 + over**2) - radius
    return np.where(np.abs(x) <= NET_POST_X, gap, np.inf)


def net_normal(pos: np.ndarray, approach_vy: np.ndarray) -> np.ndarray:
    """Outward unit normal of the net at the ball's contact: across the fabric, or off the cord."""
    y, z = pos[:, 1], pos[:, 2]
    over = np.maximum(z - net_height(pos[:, 0]), 0.0)
    side = np.where(y != 0.0, np.sign(y), -np.sign(approach_vy))
    length = np.sqrt(y**2 + over**2)
    normal = np.zeros_like(pos)
    ok = length > 1e-12
    normal[:, 1] = np.where(ok, y / np.where(ok, length, 1.0), side)
    normal[:, 2] = np.where(ok, over / np.where(ok, length, 1.0), 0.0)
    return normal


def first_contact(gap_fn, path: HermitePath, spacing: float) -> np.ndarray:
    """Fraction of the step at which gap_fn(position) first reaches 0 on `path` (NaN if never).

    Samples the path no more than `spacing` apart (at least _SAMPLES times), then bisects the
    first sampled interval that ends touching.
    """
    samples = int(np.clip(np.ceil(path.speed_bound().max(initial=0.0) / spacing), _SAMPLES, _MAX_SAMPLES))
    grid = np.linspace(0.0, 1.0, samples + 1)
    gaps = gap_fn(path.at(np.broadcast_to(grid, (len(path.h), grid.size))))
    touching = gaps <= 0.0
    hit = touching.any(axis=1)
    j = np.argmax(touching, axis=1)
    lo = grid[np.maximum(j - 1, 0)]
    hi = grid[j]
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        inside = gap_fn(path.at(mid)) <= 0.0
        hi = np.where(inside, mid, hi)
        lo = np.where(inside, lo, mid)
    return np.where(hit, np.where(j == 0, 0.0, hi), np.nan)


def _ground_contact(path: HermitePath, radius: float) -> np.ndarray:
    """Fraction of the step at which the ball's height first falls to its radius.

    The height is a cubic in s that is close to linear over a substep: Newton from the secant
    guess converges in a few iterations. A ball already down at the start touches at s = 0.
    """
    z = path.coef[:, :, 2].copy()  # (M, 4) coefficients of the height
    z[:, 0] -= radius
    end = z.sum(axis=1)
    s = np.clip(z[:, 0] / np.maximum(z[:, 0] - end, 1e-300), 0.0, 1.0)
    for _ in range(_NEWTON):
        value = ((z[:, 3] * s + z[:, 2]) * s + z[:, 1]) * s + z[:, 0]
        slope = (3.0 * z[:, 3] * s + 2.0 * z[:, 2]) * s + z[:, 1]
        s = np.clip(s - value / np.where(slope < 0.0, slope, -1e-300), 0.0, 1.0)
    return np.where(z[:, 0] <= 0.0, 0.0, s)


@dataclasses.dataclass(frozen=True)
class BallFlight:
    """Batched ball dynamics on a court: eq. 10 flight, bounces on `surface`, the net."""

    surface: Surface = SURFACES["hard"]
    params: BallParams = BallParams()
    net: NetModel = NetModel()
    substep_hz: float = MIN_SUBSTEP_HZ
    rest_speed: float = 0.1
    """below this normal speed a court contact is resting/rolling, not a reported bounce"""

    def step(self, pos: np.ndarray, vel: np.ndarray, spin: np.ndarray, dt: float):
        """Advance balls (N, 3) by dt seconds; returns (pos, vel, spin, StepEvents)."""
        n_sub = substeps_for(dt, self.substep_hz)
        h = dt / n_sub
        # Component-major (3, N) copies for the hot loop (see ball.acceleration_t).
        p_t, v_t, w_t = (np.array(np.asarray(a, dtype=float).T, order="C") for a in (pos, vel, spin))
        spin_speed = spin_speed_of(w_t, self.params)
        parts: list[StepEvents] = []
        for k in range(n_sub):
            new_p, new_v = rk4_step_t(p_t, v_t, w_t, spin_speed, h, self.params)
            ground, net = self._maybe_contact(p_t, new_p)
            # Balls already resting on the court (see _resolve) stay on it: no new contact to find.
            resting = ground & (p_t[2] <= self.params.radius_m) & (v_t[2] == 0.0)
            if resting.any():
                new_p[2, resting] = self.params.radius_m
                np.maximum(new_v[2], 0.0, out=new_v[2], where=resting)
                ground &= ~resting
            maybe = ground | net
            if maybe.any():
                idx = np.nonzero(maybe)[0]
                p, v, w, ev = self._resolve(
                    idx, ground[idx], net[idx],
                    p_t[:, idx].T, v_t[:, idx].T, w_t[:, idx].T, new_p[:, idx].T, new_v[:, idx].T, h, k * h,
                )
                new_p[:, idx], new_v[:, idx], w_t[:, idx] = p.T, v.T, w.T
                spin_speed[idx] = spin_speed_of(w.T, self.params)
                if ev is not None:
                    parts.append(ev)
            p_t, v_t = new_p, new_v
        return p_t.T.copy(), v_t.T.copy(), w_t.T.copy(), StepEvents.concatenate(parts)

    def _maybe_contact(self, p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Component-major start and end positions (3, N) -> (may touch court, may touch net)."""
        r = self.params.radius_m
        ground = p1[2] < r
        crossed = (p0[1] * p1[1] <= 0.0) | (np.abs(p1[1]) < r)
        net = crossed & (np.minimum(np.abs(p0[0]), np.abs(p1[0])) <= NET_POST_X + r)
        net &= np.minimum(p0[2], p1[2]) < NET_HEIGHT_POST + r
        return ground, net

    def _resolve(self, idx, ground, net, p0, v0, w0, p1, v1, h, t0):
        """Contacts inside one substep for the balls `idx`; returns their end state and events."""
        r = self.params.radius_m
        path = HermitePath.between(p0, v0, p1, v1, h)
        s_ground = np.full(len(idx), np.nan)
        s_net = np.full(len(idx), np.nan)
        if ground.any():
            s_ground[ground] = _ground_contact(path.subset(ground), r)
        if net.any():
            s_net[net] = first_contact(lambda q: net_gap(q, r), path.subset(net), spacing=r)
        s = np.fmin(s_ground, s_net)
        has = ~np.isnan(s)
        if not has.any():
            return p1, v1, w0, None
        sel = np.nonzero(has)[0]
        tau = s[sel] * h
        pc, vc = rk4_step(p0[sel], v0[sel], w0[sel], tau, self.params)
        wc = w0[sel]
        is_net = s_net[sel] <= np.nan_to_num(s_ground[sel], nan=np.inf)
        va, wa = vc.copy(), wc.copy()
        g = ~is_net
        # A ball meeting the court slower than rest_speed grips and rolls instead of bouncing.
        resting = g & (vc[:, 2] > -self.rest_speed)
        if g.any():
            rest = resting[g]
            up = np.zeros((int(g.sum()), 3))
            up[:, 2] = 1.0
            surf = self.surface
            va[g], wa[g], _ = sphere_impact(
                vc[g], wc[g], up, 0.0, np.where(rest, 0.0, surf.restitution), np.where(rest, 1e9, surf.friction),
                np.where(rest, 0.0, surf.tangential_restitution), self.params,
            )
            pc[g, 2] = np.maximum(pc[g, 2], r)
        if is_net.any():
            normal = net_normal(pc[is_net], vc[is_net, 1])
            va[is_net], wa[is_net], _ = sphere_impact(
                vc[is_net], wc[is_net], normal, 0.0, self.net.restitution, self.net.friction, 0.0, self.params
            )
        # Finish the substep with the new state.
        pe, ve = rk4_step(pc, va, wa, h - tau, self.params)
        # A resting ball stays on the court rather than sinking by g h^2 / 2 each substep.
        pe[resting, 2] = np.maximum(pe[resting, 2], r)
        ve[resting, 2] = np.maximum(ve[resting, 2], 0.0)
        p1, v1, w1 = p1.copy(), v1.copy(), w0.copy()
        p1[sel], v1[sel], w1[sel] = pe, ve, wa
        report = ~resting & (np.einsum("ij,ij->i", va - vc, va - vc) > 0.0)
        kind = np.where(is_net, NET, BOUNCE).astype(np.int8)
        ev = StepEvents(
            idx[sel][report], kind[report], t0 + tau[report], pc[report],
            vc[report], va[report], wc[report], wa[report],
        )
        return p1, v1, w1, ev
