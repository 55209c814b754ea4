"""The racket turn that sends a return onto its target, solved at its contact: labels, and the face aim.

Beyond the paper, for our budget. At the shipped rh1's contacts the face is a median 36 degrees
off the ball's velocity relative to the head, and a face within 40 degrees of the one each contact
had would have landed 59 of 104 returns in where 3 did (`scripts/policy_contacts.py`, docs/RESULTS.md); the
faces that land a contact in form a cone about 15 degrees wide. A racket turned about its head
centre (`CharacterConfig.racket_turn`) keeps the head's path, so the contact stays where it was
and only the face changes: a turn solved at a recorded contact is a label the policy can be cloned
on (`tennislab control refine --labels face`).

The solve tilts the contact normal by two small angles and takes Newton steps on the return's
estimated bounce point, each bounce estimated with the same impact (`surface.sphere_impact`: the
head's restitution, friction and effective mass, the head's velocity at the contact point) and
flight forecast (`balls.forecast_returns`) the tennis environment scores returns with.

`aim_faces` uses the same solve at play time (`ConstraintConfig.aim_face`): before a frame is
played it probes the contacts the racket would have in this frame or the next, and turns the
racket toward the solved face a frame ahead, so that the turn is whole at the contact. The solve
holds the contact fixed, which a turn made within the frame does not (the contact point and the
head's velocity there move with it): at the shipped rh1's kinematic contacts the solved face was
still a median 10 to 14 degrees away after the passes (sessions 21 and 23), so a compass search on the probe
itself follows them (`FaceAim.search_deg`, session 23).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np
import torch

from tennislab.control.balls import INCOMING, BallRound, forecast_returns, swept_heads
from tennislab.kinematics.rotations import quat_apply, quat_conjugate, quat_multiply, quat_normalize
from tennislab.physics.forecast import ShotForecast
from tennislab.physics.racket import RacketHead
from tennislab.physics.surface import sphere_impact
from tennislab.physics.world import BallFlight


@dataclasses.dataclass(frozen=True)
class FaceSolve:
    max_turn_deg: float = 40.0
    """the largest turn of the face considered"""
    grid: int = 9
    """the solve starts from the best of a grid x grid set of turns within max_turn_deg (1: from the face it had)"""
    newton_steps: int = 6
    probe_rad: float = 0.02
    """tilt of the finite-difference probes of the bounce point"""
    max_step_rad: float = 0.15
    """the largest tilt of one Newton step: the bounce point is far from linear in the face"""


@dataclasses.dataclass
class SolvedTurns:
    turn: np.ndarray      # (M, 3) rotation vectors in the head's frame (x the shaft, z the face normal)
    lands_in: np.ndarray  # (M,) the turned face's return lands in the court
    error_m: np.ndarray   # (M,) its estimated bounce from the target (inf: it does not bounce)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def returned_balls(contact: dict[str, np.ndarray], normals: np.ndarray, head: RacketHead, flight: BallFlight) -> tuple[np.ndarray, np.ndarray]:
    """The velocities and spins (M, 3) M contacts send their balls off with if the ball meets face
    `normals` (M, 3) instead: the swept test's impact."""
    vel, spin, _ = sphere_impact(contact["ball_vel"], contact["ball_spin"], normals, contact["head_vel"], head.restitution, head.friction,
                                 0.0, flight.params, head.effective_mass_kg)
    return vel, spin


def return_shot(contact: dict[str, np.ndarray], normals: np.ndarray, side: np.ndarray, head: RacketHead, flight: BallFlight) -> ShotForecast:
    """Where the returns of M contacts go if the ball meets face `normals` (M, 3) instead: the
    swept test's impact and the environment's bounce estimate, in half `side` (M,; +1 far)."""
    return forecast_returns(contact["ball_pos"], *returned_balls(contact, normals, head, flight), flight, side)


def _miss_score(points: np.ndarray, lands: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Ranks returns (..., M): in the court by distance to the target, then out by distance, then
    those that never bounce."""
    dist = np.linalg.norm(points - target, axis=-1)
    return np.where(lands, dist, np.where(np.isfinite(dist), 1e3 + dist, 1e9))


def solve_turns(contact: dict[str, np.ndarray], target: np.ndarray, side: np.ndarray, head: RacketHead, flight: BallFlight,
                cfg: FaceSolve = FaceSolve()) -> SolvedTurns:
    """For M contacts (`BallRound.contact` rows: the ball just before the impact, the contact
    normal, the head's velocity and orientation), the turn of the racket that sends each return
    nearest its target (M, 2) in half `side` (M,; +1 far)."""
    normal = _unit(np.asarray(contact["normal"], float))
    m = len(normal)
    helper = np.where(np.abs(normal[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = _unit(np.cross(normal, helper))
    e2 = np.cross(normal, e1)
    limit = math.tan(math.radians(cfg.max_turn_deg))

    def faces(ab: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return _unit(normal[rows] + ab[:, :1] * e1[rows] + ab[:, 1:] * e2[rows])

    def bounce(ab: np.ndarray, reps: int) -> tuple[np.ndarray, np.ndarray]:
        rows = np.tile(np.arange(m), reps)
        shot = return_shot({k: v[rows] for k, v in contact.items()}, faces(ab, rows), side[rows], head, flight)
        return shot.bounce_xy.reshape(reps, m, 2), shot.lands_in.reshape(reps, m)

    ab = np.zeros((m, 2))
    if cfg.grid > 1:
        # Start each solve from the best face of a grid over the allowed turns: from a face whose
        # return goes into the net or behind the player, Newton steps find no way into the court.
        side_ = np.linspace(-limit, limit, cfg.grid)
        grid = np.stack(np.meshgrid(side_, side_), -1).reshape(-1, 2)
        grid = grid[np.linalg.norm(grid, axis=1) <= limit * (1 + 1e-9)]
        points, lands = bounce(np.repeat(grid, m, axis=0), len(grid))
        ab = grid[_miss_score(points, lands, target).argmin(0)]
    start = ab.copy()
    probes = np.array([[0.0, 0.0], [cfg.probe_rad, 0.0], [0.0, cfg.probe_rad]])
    for _ in range(cfg.newton_steps):
        points, _ = bounce(np.concatenate([ab + p for p in probes]), len(probes))
        jac = np.stack([points[1] - points[0], points[2] - points[0]], axis=2) / cfg.probe_rad  # (M, 2, 2)
        ok = np.isfinite(jac).all((1, 2)) & np.isfinite(points[0]).all(1)
        ok[ok] &= np.abs(np.linalg.det(jac[ok])) > 1e-6
        step = np.zeros((m, 2))
        if ok.any():
            step[ok] = np.linalg.solve(jac[ok], (target[ok] - points[0][ok])[..., None])[..., 0]
        step *= np.minimum(1.0, cfg.max_step_rad / np.maximum(np.linalg.norm(step, axis=1), 1e-12))[:, None]
        ab = ab + step
        ab *= np.minimum(1.0, limit / np.maximum(np.linalg.norm(ab, axis=1), 1e-12))[:, None]
    ends, lands = bounce(np.concatenate([start, ab]), 2)
    newton_better = _miss_score(ends, lands, target).argmin(0) == 1
    ab = np.where(newton_better[:, None], ab, start)
    where = np.where(newton_better[:, None], ends[1], ends[0])
    lands = np.where(newton_better, lands[1], lands[0])
    error = np.linalg.norm(where - target, axis=1)
    aimed = faces(ab, np.arange(m))
    # The shortest turn taking the normal onto the aimed one, from the world into the head's frame.
    axis = np.cross(normal, aimed)
    angle = np.arctan2(np.linalg.norm(axis, axis=1), np.einsum("ij,ij->i", normal, aimed))
    world = _unit(axis) * angle[:, None]
    to_head = quat_conjugate(torch.as_tensor(contact["head_quat"], dtype=torch.float64))
    turn = quat_apply(to_head, torch.as_tensor(world, dtype=torch.float64)).numpy()
    return SolvedTurns(turn=turn, lands_in=lands, error_m=np.where(np.isfinite(error), error, np.inf))


HeadSweep = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""turn (N, 3) -> the racket heads swept through this frame and, extrapolated, the next ones
(`FaceAim.frames` in all), with the turn applied at this frame's end: (frames k + 1, N, 3) centres
and (frames k + 1, N, 4) quaternions"""


@dataclasses.dataclass(frozen=True)
class FaceAim:
    """The face aim of `aim_faces`."""

    passes: int = 3
    """solve, apply, probe again: each pass corrects the last (the contact moves with the face,
    and a turn given at the frame's end reaches a contact inside the frame only in part)"""
    max_turn_deg: float = 60.0
    """the largest turn of the racket"""
    min_fraction: float = 0.2
    """a contact this early in the frame or earlier is scaled up as if it came at this fraction"""
    release: float = 0.5
    """share of the last frame's turn kept on a frame with no contact ahead (the racket turns back
    over a few frames after the shot)"""
    min_turn_deg: float = 0.5
    """a turn going back ends when it is smaller than this"""
    frames: int = 2
    """frames looked over for a contact: this one and, extrapolated, the ones after it"""
    search_deg: tuple[float, ...] = (16.0, 8.0, 4.0, 2.0)
    """after the passes, a compass search of the face on the probe itself: each step tilts the
    face at the contact by this many degrees each way about its two axes and keeps what the probe
    scores better (the solve holds the contact fixed, but a turn made within the frame moves the
    contact and the head's velocity there too; empty: no search)"""
    lead: float = 1.0
    """physics world: the simulated arm's PD targets move this many times the turned target's
    change (`physics.Lead`), so that the turn reaches the simulated racket within the frame"""
    solve: FaceSolve = FaceSolve()


PHYSICS_FACE_AIM = FaceAim(max_turn_deg=60.0, lead=3.0, passes=6)
"""The physics world's face aim (and racket reach): the simulated arm follows a moved target late,
about a quarter of a one-step racket turn within the step (the tracker's PD joints are
overdamped, kd / kp = 0.1 s), so its PD targets lead the move threefold (about 0.6 of the turn;
measured on the shipped rh1, 2026-12-22), and six passes correct what is left. On rh1's 720 physics
protocol balls this aim hits 172 and lands 21 in, against 166 and 16 turning the target up to 90
degrees with no lead (session 19): within chance. With the racket reach the lead is worth more: 108
hits of 240 with it, 80 with session 19's no-lead aim (docs/RESULTS.md)."""


def extrapolated_heads(c0: np.ndarray, q0: np.ndarray, c1: np.ndarray, q1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The head pose one frame after (c1, q1) if it kept moving and turning as from (c0, q0)."""
    t0, t1 = torch.as_tensor(q0, dtype=torch.float64), torch.as_tensor(q1, dtype=torch.float64)
    step = quat_multiply(t1, quat_multiply(quat_conjugate(t0), t1))
    return 2.0 * c1 - c0, quat_normalize(step).numpy()


def sweep_ahead(c0, q0, c1, q1, substeps: int, frames: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Racket heads (centres (N, 3), quaternions (N, 4)) of two frames swept through the frame
    between them and `frames` - 1 more, extrapolated: what `aim_faces` probes."""
    c0, q0, c1, q1 = (np.asarray(v, dtype=np.float64) for v in (c0, q0, c1, q1))
    centres, quats = swept_heads(c0, q0, c1, q1, substeps)
    centres, quats = [centres], [quats]
    for _ in range(frames - 1):
        c0, q0, (c1, q1) = c1, q1, extrapolated_heads(c0, q0, c1, q1)
        then = swept_heads(c0, q0, c1, q1, substeps)
        centres.append(then[0][1:])
        quats.append(then[1][1:])
    return np.concatenate(centres), np.concatenate(quats)


def within_reach(balls: BallRound, centres: np.ndarray, frames: int) -> np.ndarray:
    """(N,) incoming balls a racket head at `centres` (N, 3) could meet in the `frames` frames
    `aim_faces` looks over: within 3 m a frame (a 40 m/s ball and a 30 m/s head close 2.3 m in a
    30 Hz frame), so the physics world's trial steps are run for these alone."""
    return (balls.state == INCOMING) & (np.linalg.norm(balls.pos - centres, axis=1) < 3.0 * frames)


def _shot_score(balls: BallRound, rows: np.ndarray, contact: dict[str, np.ndarray]) -> np.ndarray:
    """`_miss_score` of the returns rows' contacts would give (the environment's estimate)."""
    c = {k: v[rows] for k, v in contact.items()}
    shot = return_shot(c, c["normal"], -balls.side[rows], balls.head, balls.estimate_flight)
    return _miss_score(shot.bounce_xy, shot.lands_in, balls.shots["target"][rows])


def aim_faces(balls: BallRound, sweep: HeadSweep, dt: float, held: np.ndarray, cfg: FaceAim = FaceAim()) -> np.ndarray:
    """The face aim (beyond the paper), before a frame is played. A receiver whose racket would
    meet its ball this frame or, moving on as it moves now, the next (`BallRound.probe` over both)
    has its racket turned about the head centre toward the turn that lands the return nearest its
    target (`solve_turns` at that contact): set a frame ahead, the turn is whole at the contact.
    The contact is looked for with the last frame's turn `held` (N, 3) kept on incoming balls'
    rackets, and a new turn is kept only where the racket still meets the ball and the return is
    estimated better than with that; with no contact ahead the turn goes back by `release`. The
    passes end in a compass search of the face on the probe (`FaceAim.search_deg`).
    Returns the turns taken (N, 3), the last `sweep` call having applied them."""
    released = held * cfg.release
    released[np.linalg.norm(released, axis=1) < math.radians(cfg.min_turn_deg)] = 0.0
    turn = np.where((balls.state == INCOMING)[:, None], held, released)
    applied = turn
    centres, quats = sweep(turn)
    frames = cfg.frames
    substeps = (len(centres) - 1) // frames
    will_hit, contact, when = balls.probe(centres, quats, dt)
    end_quat = _end_quats(quats, when, substeps, frames)
    dropped = ~will_hit & (turn != released).any(1)
    turn = np.where(will_hit[:, None], turn, released)
    if dropped.any():
        # A held turn that meets nothing goes back, and the racket that plays is then another one,
        # which may meet its ball after all: probe that one too.
        applied = turn
        centres, quats = sweep(turn)
        hits, tried, tried_when = balls.probe(centres, quats, dt)
        found = dropped & hits
        will_hit |= found
        for key, value in contact.items():
            value[found] = tried[key][found]
        when[found] = tried_when[found]
        end_quat[found] = _end_quats(quats, tried_when, substeps, frames)[found]
    rows = np.flatnonzero(will_hit)
    score = np.full(balls.n, np.inf)
    score[rows] = _shot_score(balls, rows, contact)
    gain = np.ones(balls.n)
    limit = math.radians(cfg.max_turn_deg)
    for _ in range(cfg.passes if len(rows) else 0):
        # Solved in the head's frame at the end of the frame of the contact; a contact in this
        # frame gets only the share of the change the head has made by then.
        at_end = {**{k: v[rows] for k, v in contact.items()}, "head_quat": end_quat[rows]}
        solved = solve_turns(at_end, balls.shots["target"][rows], -balls.side[rows], balls.head, balls.estimate_flight, cfg.solve)
        trial = turn.copy()
        trial[rows] += solved.turn * (gain[rows] / _contact_share(when[rows], cfg))[:, None]
        trial = _within(trial, limit)
        centres, quats = sweep(trial)
        applied = trial
        hits, tried, tried_when = balls.probe(centres, quats, dt)
        ok = rows[hits[rows]]
        scored = _shot_score(balls, ok, tried)
        improved = scored < score[ok]
        better = ok[improved]
        score[better] = scored[improved]
        turn[better] = trial[better]
        for key, value in contact.items():
            value[better] = tried[key][better]
        when[better] = tried_when[better]
        end_quat[better] = _end_quats(quats, tried_when, substeps, frames)[better]
        # A step that made things worse is tried again at half its length.
        worse = np.setdiff1d(rows, better)
        gain[worse] *= 0.5
        rows = np.concatenate([better, worse[gain[worse] >= 0.25]])
        if not len(rows):
            break
    applied = _compass_search(balls, sweep, dt, turn, score, when, applied, cfg)
    if not np.array_equal(applied, turn):
        sweep(turn)
    return turn


_TILTS = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
"""the compass directions of `FaceAim.search_deg`: turns about the head's shaft and cross axes,
which tilt the face normal (its own axis, z, would only spin the face)"""


def _compass_search(balls: BallRound, sweep: HeadSweep, dt: float, turn: np.ndarray, score: np.ndarray, when: np.ndarray,
                    applied: np.ndarray, cfg: FaceAim) -> np.ndarray:
    """`aim_faces`'s search after its passes: updates `turn` (and `score`, `when`) in place where
    a tilt of the face scores better on the probe; returns the turns the last sweep applied."""
    rows = np.flatnonzero(np.isfinite(score))
    if not len(rows) or not cfg.search_deg:
        return applied
    limit = math.radians(cfg.max_turn_deg)
    for step_deg in cfg.search_deg:
        step = math.radians(step_deg) / _contact_share(when[rows], cfg)
        for tilt in _TILTS:
            trial = turn.copy()
            trial[rows] += tilt * step[:, None]
            applied = trial = _within(trial, limit)
            hits, tried, tried_when = balls.probe(*sweep(trial), dt)
            ok = rows[hits[rows]]
            scored = _shot_score(balls, ok, tried)
            improved = scored < score[ok]
            better = ok[improved]
            score[better] = scored[improved]
            turn[better], when[better] = trial[better], tried_when[better]
    return applied


def _contact_share(when: np.ndarray, cfg: FaceAim) -> np.ndarray:
    """The share of a turn set at this frame's end that contacts at `when` (fractions of the
    swept frames) get: a contact in this frame only the part the head has turned by then (at
    least `min_fraction`), one in a frame after it all."""
    in_frame = when * cfg.frames
    return np.where(in_frame < 1.0, np.maximum(in_frame, cfg.min_fraction), 1.0)


def _within(turn: np.ndarray, limit: float) -> np.ndarray:
    """Turns (N, 3) scaled down to at most `limit` radians."""
    return turn * np.minimum(1.0, limit / np.maximum(np.linalg.norm(turn, axis=1), 1e-12))[:, None]


def _end_quats(quats: np.ndarray, when: np.ndarray, substeps: int, frames: int) -> np.ndarray:
    """(N, 4) the head's orientation at the end of the frame each contact falls in (fraction
    `when` of the swept frames; NaN rows: the last frame's)."""
    at = np.minimum(np.floor(np.nan_to_num(when, nan=1.0) * frames).astype(int), frames - 1)
    return quats[(at + 1) * substeps, np.arange(quats.shape[1])]
