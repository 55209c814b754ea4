"""The ball side of the tennis task: launches, flight, racket contact and the shot bookkeeping.

`BallRound` holds one ball per environment through its life, batched in numpy:
incoming (launched or hit toward the player) -> hit (flying back) or missed -> finished, when the
next ball comes or the episode ends; each finished ball becomes one row of the match record's
ShotTable (tennislab.eval.record). Everything is in the receiving player's own frame (near half).

Per control frame the ball is flown in `substeps` physics steps, each tested against the racket
head swept between its poses at the substep's ends (the kinematic world interpolates the head
between control frames; the physics world gives the true head poses).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from tennislab.court.geometry import in_singles
from tennislab.eval.record import ShotTable
from tennislab.kinematics.rotations import quat_slerp
from tennislab.physics.forecast import ESTIMATE_HZ, ShotForecast, forecast_shot
from tennislab.physics.racket import RacketHead, RacketHit, swept_racket_hit
from tennislab.physics.world import BOUNCE, BallFlight

INCOMING, HIT, MISSED, IDLE = 0, 1, 2, 3
"""a ball's state: on its way to the player, returned, gone past the player, out of play"""


@dataclasses.dataclass(frozen=True)
class BallRules:
    """When an incoming ball counts as missed."""

    behind_player_m: float = 1.5
    """it is this far behind the player's root (along -y)"""
    max_incoming_s: float = 3.5
    """or this long since its launch"""
    near_head_m: float = 1.5
    """the swept test only runs for balls this close to the head at the substep's start"""
    linger_s: float = 0.7
    """a missed ball flies on this long, a returned one this long after its bounce (then it is
    out of play: nothing more can happen to it, and flying it would only cost time)"""


def spin_sign(vel: np.ndarray, spin: np.ndarray) -> np.ndarray:
    """+1 topspin, -1 backspin, 0 none, per ball: the spin's component about z x the heading."""
    horizontal = vel[:, :2] / np.maximum(np.linalg.norm(vel[:, :2], axis=1, keepdims=True), 1e-9)
    axis = np.stack([-horizontal[:, 1], horizontal[:, 0]], axis=1)
    return np.sign(np.einsum("ij,ij->i", spin[:, :2], axis))


def spin_rps(vel: np.ndarray, spin: np.ndarray) -> np.ndarray:
    """Signed spin (rev/s, + topspin) about the axis across the flight."""
    horizontal = vel[:, :2] / np.maximum(np.linalg.norm(vel[:, :2], axis=1, keepdims=True), 1e-9)
    axis = np.stack([-horizontal[:, 1], horizontal[:, 0]], axis=1)
    return np.einsum("ij,ij->i", spin[:, :2], axis) / (2.0 * np.pi)


def forecast_returns(pos: np.ndarray, vel: np.ndarray, spin: np.ndarray, flight: BallFlight, side: np.ndarray) -> ShotForecast:
    """The eq. 9 estimate of returned balls (N,) just after contact: their flight to the first
    bounce, 3 s at most, judged in half `side` (+1 far)."""
    return forecast_shot(pos, vel, spin, flight, target_side=side, horizon_s=3.0, chunk_s=0.1)


CONTACT_KEYS = ("ball_pos", "ball_vel", "ball_spin", "normal", "head_vel", "head_quat")


def _contact_of(hit: RacketHit, spin_in: np.ndarray) -> dict[str, np.ndarray]:
    """The `BallRound.contact` entries of hits (their balls' spin before the impact given)."""
    return {"ball_pos": hit.ball_pos_in, "ball_vel": hit.ball_vel_in, "ball_spin": spin_in, "normal": hit.normal,
            "head_vel": hit.head_vel, "head_quat": hit.head_quat}


def swept_heads(c0, q0, c1, q1, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """The racket head between two control frames (centres (N, 3) and wxyz quaternions (N, 4) at
    each end) at the substeps' ends: (k+1, N, 3) centres along the line and (k+1, N, 4)
    orientations turning at a constant rate, float64."""
    c0, c1, q0, q1 = (torch.as_tensor(np.asarray(v), dtype=torch.float64) for v in (c0, c1, q0, q1))
    s = torch.arange(substeps + 1, dtype=torch.float64)[:, None] / substeps
    centres = c0 + (c1 - c0) * s[..., None]
    quats = quat_slerp(q0.expand(substeps + 1, -1, -1), q1.expand(substeps + 1, -1, -1), s.expand(substeps + 1, len(c0)))
    return centres.numpy(), quats.numpy()


class BallRound:
    """N balls, one per environment (or rally), with their shots' bookkeeping, in the court frame.

    `side` is the receiving player's half per row (-1 near, +1 far). The current row belongs to
    the receiver; in a rally, `handoff` passes a returned ball on to the other player at once and
    keeps the hitter's row `pending` until the ball's first bounce tells how the shot ended.
    """

    def __init__(self, n: int, flight: BallFlight, head: RacketHead, rules: BallRules = BallRules()) -> None:
        self.n, self.flight, self.head, self.rules = n, flight, head, rules
        self.estimate_flight = dataclasses.replace(flight, substep_hz=ESTIMATE_HZ)
        self.pos, self.vel, self.spin = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        self.side = np.full(n, -1)
        self.state = np.full(n, IDLE)
        self.age_s = np.zeros(n)
        """seconds since the current ball was launched (or handed over)"""
        self.linger_s = np.zeros(n)
        """seconds since it was missed or bounced after the return"""
        self.estimated_bounce = np.full((n, 2), np.nan)
        """where the returned ball will bounce, estimated at contact"""
        self.estimated_in = np.zeros(n, bool)
        self.estimated_topspin = np.zeros(n, bool)
        self.contact = {key: np.full((n, 4 if key == "head_quat" else 3), np.nan) for key in CONTACT_KEYS}
        """the last contact of each row: the ball's state just before the impact, the contact
        normal, the head's velocity and orientation then (what a face solve needs)"""
        self.launch_root = np.zeros((n, 2))
        self.shots = ShotTable.empty(n)
        """the current ball of each row"""
        self.pending = ShotTable.empty(n)
        """rallies: the hitter's shot, until its first bounce"""
        self.finished: list[ShotTable] = []
        self.frame = np.zeros(n, int)
        self._free_flights: tuple[tuple, dict] = ((), {})
        """`_free_flight`'s memo: the balls' state it was flown from, and its flights by (steps, dt)"""

    @property
    def in_play(self) -> np.ndarray:
        """Balls flying (missed ones fly on for a while too)."""
        return self.state != IDLE

    @property
    def returned(self) -> np.ndarray:
        """The current ball was hit (until the next one comes)."""
        return self.shots["hit"]

    def _close(self, table: ShotTable, mask: np.ndarray) -> None:
        mask = mask & (table["launch_frame"] >= 0)
        if mask.any():
            self.finished.append(table.select(mask))
        for k, v in ShotTable.empty(int(mask.sum())).columns.items():
            table.columns[k][mask] = v

    def finish(self, mask: np.ndarray) -> None:
        """Close the shots of `mask` (the rows of launched balls are kept). A return still in the
        air is flown to its first bounce first (nothing else can touch it), so that its shot is
        scored where it lands, not cut short by the next launch or the episode's end."""
        self._land_in_flight(mask)
        self._close(self.pending, mask)
        self._close(self.shots, mask)

    def _land_in_flight(self, mask: np.ndarray) -> None:
        own = mask & (self.state == HIT) & np.isnan(self.shots["bounce"][:, 0])
        waiting = mask & (self.pending["launch_frame"] >= 0) & np.isnan(self.pending["bounce"][:, 0])
        rows = np.flatnonzero(own | waiting)
        if not len(rows):
            return
        shot = forecast_shot(self.pos[rows], self.vel[rows], self.spin[rows], self.estimate_flight, horizon_s=5.0, chunk_s=0.1)
        landed = rows[shot.bounced]
        where = shot.bounce_pos[shot.bounced, :2]
        self._land(self.shots, landed[own[landed]], where[own[landed]])
        self._land(self.pending, landed[waiting[landed]], where[waiting[landed]])

    def _open(self, mask: np.ndarray, target: np.ndarray, target_topspin: np.ndarray, root_xy: np.ndarray,
              session: np.ndarray, hitter: np.ndarray | int) -> None:
        self.state[mask] = INCOMING
        self.age_s[mask] = 0.0
        self.linger_s[mask] = 0.0
        self.estimated_bounce[mask] = np.nan
        self.estimated_in[mask] = False
        self.estimated_topspin[mask] = False
        for value in self.contact.values():
            value[mask] = np.nan
        self.launch_root[mask] = root_xy
        s = self.shots.columns
        s["session"][mask] = session
        s["hitter"][mask] = hitter
        s["launch_frame"][mask] = self.frame[mask]
        s["incoming_speed"][mask] = np.linalg.norm(self.vel[mask], axis=1)
        s["incoming_spin_rps"][mask] = spin_rps(self.vel[mask], self.spin[mask])
        s["target"][mask] = target
        s["target_topspin"][mask] = target_topspin

    def launch(self, mask: np.ndarray, pos, vel, spin, target: np.ndarray, target_topspin: np.ndarray,
               root_xy: np.ndarray, session: np.ndarray, hitter: np.ndarray | int = 0) -> None:
        """Start new incoming balls in `mask` (arrays given for those rows only)."""
        self.finish(mask)
        self.pos[mask], self.vel[mask], self.spin[mask] = pos, vel, spin
        self._open(mask, target, target_topspin, root_xy, session, hitter)

    def handoff(self, mask: np.ndarray, target: np.ndarray, target_topspin: np.ndarray, root_xy: np.ndarray,
                hitter: np.ndarray) -> None:
        """Rallies: the balls of `mask` were just returned; they now come to the other player
        (`hitter` (k,): that player's index), whose target and wanted spin are given."""
        self._close(self.pending, mask)
        fresh = ShotTable.empty(int(mask.sum())).columns
        for k, v in self.shots.columns.items():
            self.pending.columns[k][mask] = v[mask]
            v[mask] = fresh[k]  # the receiver's row starts empty: nothing of the hitter's shot carries over
        self.side[mask] = -self.side[mask]
        self._open(mask, target, target_topspin, root_xy, self.pending["session"][mask], hitter)

    def clear(self, mask: np.ndarray) -> None:
        """Episode reset: close the shots, nothing in play."""
        self.finish(mask)
        self.state[mask] = IDLE
        self.pos[mask] = self.vel[mask] = self.spin[mask] = 0.0

    def step(self, head0: tuple[np.ndarray, np.ndarray], head1: tuple[np.ndarray, np.ndarray], dt: float,
             root_xy: np.ndarray, stroke: np.ndarray) -> np.ndarray:
        """Fly every ball in play by dt, testing it against its receiver's racket head between poses
        head0 -> head1 ((N,3) centres, (N,4) quaternions, court frame); `root_xy` (N,2) is the
        receiver's root, `stroke` (N,) labels a hit. Returns the mask of balls hit now."""
        active = np.nonzero(self.in_play)[0]
        hit_now = np.zeros(self.n, bool)
        if not len(active):
            return hit_now
        p0, v0, w0 = self.pos[active], self.vel[active], self.spin[active]
        p1, v1, w1, events = self.flight.step(p0, v0, w0, dt)
        s = self.shots.columns
        got, hit = self._touch(active, p0, v0, p1, v1, w0, head0, head1, dt)
        if len(got):
            p1[got], v1[got], w1[got] = hit.pos, hit.vel, hit.spin
            h_idx = active[got]
            hit_now[h_idx] = True
            s["hit"][h_idx] = True
            s["hit_frame"][h_idx] = self.frame[h_idx]
            s["out_speed"][h_idx] = np.linalg.norm(v1[got], axis=1)
            s["out_spin_rps"][h_idx] = spin_rps(v1[got], w1[got])
            s["stroke"][h_idx] = stroke[h_idx]
            s["reaction_distance"][h_idx] = np.linalg.norm(hit.contact_point[:, :2] - self.launch_root[h_idx], axis=1)
            for key, value in _contact_of(hit, w0[got]).items():
                self.contact[key][h_idx] = value
        t_b, p_b = events.first(BOUNCE, len(active))
        bounced = ~np.isnan(t_b)
        if bounced.any():
            idx, where = active[bounced], p_b[bounced][:, :2]
            first_in = (self.state[idx] == INCOMING) & np.isnan(s["incoming_bounce"][idx, 0])
            s["incoming_bounce"][idx[first_in]] = where[first_in]
            # The returned shot's first bounce: the current row's (single player) or the pending one's (rally).
            own = (self.state[idx] == HIT) & ~hit_now[idx] & np.isnan(s["bounce"][idx, 0])
            self._land(self.shots, idx[own], where[own])
            waiting = (self.pending["launch_frame"][idx] >= 0) & np.isnan(self.pending["bounce"][idx, 0]) & ~hit_now[idx]
            self._land(self.pending, idx[waiting], where[waiting])
            closed = np.zeros(self.n, bool)
            closed[idx[waiting]] = True
            self._close(self.pending, closed)
        self.pos[active], self.vel[active], self.spin[active] = p1, v1, w1
        self.state[hit_now] = HIT
        self.age_s[active] += dt
        # Missed: past the receiver, or too long in the air (it flies on, for the record's sake).
        behind = (self.state == INCOMING) & ((self.side * (root_xy[:, 1] - self.pos[:, 1]) < -self.rules.behind_player_m) | (self.age_s > self.rules.max_incoming_s))
        self.state[behind] = MISSED
        lingering = (self.state == MISSED) | ((self.state == HIT) & ~np.isnan(s["bounce"][:, 0]))
        self.linger_s[lingering] += dt
        self.state[lingering & (self.linger_s > self.rules.linger_s)] = IDLE
        return hit_now

    def _touch(self, rows: np.ndarray, p0, v0, p1, v1, w0, head0, head1, dt: float) -> tuple[np.ndarray, RacketHit | None]:
        """The swept test of the incoming balls among `rows` (ball states (len(rows), 3) over one
        step, heads (N, ...) at its ends): which of the given positions hit, and those hits."""
        near = (self.state[rows] == INCOMING) & (np.linalg.norm(p0 - head0[0][rows], axis=1) < self.rules.near_head_m)
        at = np.flatnonzero(near)
        if not len(at):
            return at, None
        idx = rows[at]
        hit = swept_racket_hit(p0[at], v0[at], p1[at], v1[at], w0[at], head0[0][idx], head0[1][idx],
                               head1[0][idx], head1[1][idx], dt, self.head, self.flight.params)
        return at[hit.hit], RacketHit(**{f.name: getattr(hit, f.name)[hit.hit] for f in dataclasses.fields(RacketHit)})

    def probe(self, centres: np.ndarray, quats: np.ndarray, dt: float) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
        """Which incoming balls the racket head swept through this frame's poses (as `fly_frame`
        takes them) would meet, the contact each would have (`contact` rows, NaN where none) and
        when (the fraction of the frame), changing nothing: what a face aimed before the frame is
        played needs."""
        contact = {key: np.full_like(value, np.nan) for key, value in self.contact.items()}
        will_hit = np.zeros(self.n, bool)
        when = np.full(self.n, np.nan)
        rows, pos, vel, spin = self._free_flight(len(centres) - 1, dt)
        left = np.arange(len(rows))
        for i in range(len(centres) - 1):
            if not len(left):
                break
            got, hit = self._touch(rows[left], pos[i, left], vel[i, left], pos[i + 1, left], vel[i + 1, left], spin[i, left],
                                   (centres[i], quats[i]), (centres[i + 1], quats[i + 1]), dt)
            if len(got):
                hitters = rows[left[got]]
                will_hit[hitters] = True
                when[hitters] = (i + hit.time_fraction) / (len(centres) - 1)
                for key, value in _contact_of(hit, spin[i, left[got]]).items():
                    contact[key][hitters] = value
                left = np.delete(left, got)
        return will_hit, contact, when

    def path(self, steps: int, dt: float) -> np.ndarray:
        """(steps + 1, N, 3) where the incoming balls fly over the next `steps` substeps if nothing
        meets them (NaN rows: no incoming ball), changing nothing: what the racket reach aims at."""
        out = np.full((steps + 1, self.n, 3), np.nan)
        rows, pos, _, _ = self._free_flight(steps, dt)
        out[:, rows] = pos
        return out

    def _free_flight(self, steps: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The incoming balls' rows and their states (steps + 1, len(rows), 3: pos, vel, spin) over
        the next `steps` substeps if nothing meets them. The face aim and the reach probe one
        frame's flight many times over (each turn of the racket they try), so it is flown once
        per state of the balls and kept."""
        state = (self.state.tobytes(), self.pos.tobytes(), self.vel.tobytes(), self.spin.tobytes())
        if self._free_flights[0] != state:
            self._free_flights = (state, {})
        flights = self._free_flights[1]
        key = (steps, dt)
        if key not in flights:
            rows = np.flatnonzero(self.state == INCOMING)
            pos, vel, spin = (np.empty((steps + 1, len(rows), 3)) for _ in range(3))
            pos[0], vel[0], spin[0] = self.pos[rows], self.vel[rows], self.spin[rows]
            for i in range(steps):
                pos[i + 1], vel[i + 1], spin[i + 1], _ = self.flight.step(pos[i], vel[i], spin[i], dt)
            flights[key] = (rows, pos, vel, spin)
        return flights[key]

    def fly_frame(self, centres: np.ndarray, quats: np.ndarray, dt: float, root_xy: np.ndarray, stroke: np.ndarray) -> np.ndarray:
        """One control frame: a physics step between each consecutive pair of the head poses
        `centres` (k+1, N, 3), `quats` (k+1, N, 4) (see `swept_heads`), each of dt seconds;
        returns which balls were hit in the frame."""
        hit_any = np.zeros(self.n, bool)
        for i in range(len(centres) - 1):
            hit_any |= self.step((centres[i], quats[i]), (centres[i + 1], quats[i + 1]), dt, root_xy, stroke)
        return hit_any

    def _land(self, table: ShotTable, rows: np.ndarray, where: np.ndarray) -> None:
        """Write the first bounce after a return: in the hitter's opponent's court, and its error."""
        t = table.columns
        t["bounce"][rows] = where
        landed_in = in_singles(where, -self.side[rows] if table is self.shots else self.side[rows])
        t["bounce_in"][rows] = landed_in
        t["bounce_error"][rows] = np.where(landed_in, np.linalg.norm(where - t["target"][rows], axis=1), np.nan)

    def estimate_returns(self, mask: np.ndarray) -> None:
        """At contact: where the returned balls of `mask` will bounce (the eq. 9 estimate) and their spin."""
        if not mask.any():
            return
        shot = forecast_returns(self.pos[mask], self.vel[mask], self.spin[mask], self.estimate_flight, -self.side[mask])
        self.estimated_bounce[mask] = shot.bounce_xy
        self.estimated_in[mask] = shot.lands_in
        self.estimated_topspin[mask] = spin_sign(self.vel[mask], self.spin[mask]) > 0

    def take_finished(self) -> ShotTable:
        out = ShotTable.concatenate(self.finished)
        self.finished = []
        return out
