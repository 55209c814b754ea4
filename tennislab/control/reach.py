"""The racket reach: the head moved onto a ball it would just miss (beyond the paper, for our budget).

At the shipped rh1's misses in the physics world the racket head centre passes a median 0.4 m
from the ball at the frames' ends, 124 of 171 misses within 0.5 m (16 protocol sessions with the
face aim, 2026-12-22): the swing is timed, but a little off the ball's line, where the paper's
policy learns to be on it from ~5e9 samples. Like the gaze and the two-hand grip (paper 7.4), the
reach is a kinematic constraint on the target pose: before a frame is played, an incoming ball
that the racket swept through this frame and, moving on as it moves now, the next would miss by
less than `BallReach.max_gap_m` has the head centre moved toward the ball's path at their
closest approach, the swing arm following by IK (`KinematicCharacter.turn_racket` with a shift).
The shift is set at this frame's end, scaled so that it is whole at the closest approach, and
passes re-probe and add what is still missing (in the physics world the simulated arm follows a
moved target late). It is held while the ball comes and let go after it.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from tennislab.control.balls import INCOMING, BallRound

ShiftSweep = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""shift (N, 3) of the head centre at this frame's end -> the racket heads swept through this
frame and the next ones, as `face.HeadSweep`: (S + 1, N, 3) centres and (S + 1, N, 4) quaternions"""


@dataclasses.dataclass(frozen=True)
class BallReach:
    """The racket reach of `reach_balls`."""

    passes: int = 3
    """probe, shift, probe again: each pass adds the gap the last one left"""
    max_gap_m: float = 0.75
    """balls the swept head centre passes farther from than this are left alone"""
    max_shift_m: float = 0.6
    """the largest move of the head centre"""
    min_fraction: float = 0.2
    """a closest approach this early in the swept frames or earlier is scaled as if it came here"""
    release: float = 0.5
    """share of the last frame's shift kept on a frame whose ball is not coming"""


def closest_approach(path: np.ndarray, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For balls along `path` (S + 1, N, 3) and head centres `centres` (S + 1, N, 3): the least
    distance (N,; inf: no ball), the substep it falls on (N,) and the ball's offset there (N, 3)."""
    offset = path - centres
    gap = np.linalg.norm(offset, axis=-1)
    gap = np.where(np.isfinite(gap), gap, np.inf)
    at = gap.argmin(0)
    rows = np.arange(path.shape[1])
    return gap[at, rows], at, np.nan_to_num(offset[at, rows])


def reach_balls(balls: BallRound, sweep: ShiftSweep, dt: float, held: np.ndarray, substeps: int,
                cfg: BallReach = BallReach()) -> np.ndarray:
    """The racket reach, before a frame is played: the head-centre shifts (N, 3) taken, the last
    `sweep` call having applied them. `held`: the last frame's shifts, kept while the ball comes;
    `substeps`: the sweep's substeps per frame (a shift at this frame's end moves the head by
    i / substeps of it at substep i, the frames after it being extrapolated)."""
    released = held * cfg.release
    released[np.linalg.norm(released, axis=1) < 1e-3] = 0.0
    shift = np.where((balls.state == INCOMING)[:, None], held, released)
    applied = shift
    centres, quats = sweep(shift)
    will_hit, _, _ = balls.probe(centres, quats, dt)
    path = balls.path(len(centres) - 1, dt)
    gap, at, offset = closest_approach(path, centres)
    rows = np.flatnonzero((balls.state == INCOMING) & ~will_hit & (gap < cfg.max_gap_m))
    for _ in range(cfg.passes if len(rows) else 0):
        reach = np.maximum(at[rows] / substeps, cfg.min_fraction)
        trial = shift.copy()
        trial[rows] += offset[rows] / reach[:, None]
        trial *= np.minimum(1.0, cfg.max_shift_m / np.maximum(np.linalg.norm(trial, axis=1), 1e-12))[:, None]
        centres, quats = sweep(trial)
        applied = trial
        hits, _, _ = balls.probe(centres, quats, dt)
        new_gap, new_at, new_offset = closest_approach(path, centres)
        better = rows[hits[rows] | (new_gap[rows] < gap[rows])]
        shift[better] = trial[better]
        gap[better], at[better], offset[better] = new_gap[better], new_at[better], new_offset[better]
        rows = better[~hits[better]]
        if not len(rows):
            break
    if not np.array_equal(applied, shift):
        sweep(shift)
    return shift
