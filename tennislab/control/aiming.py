"""Aimed demonstrations: corrections at each demonstrated contact that send the ball into the court.

The generated library lays its swings out for where the racket meets the ball, not for where the
ball goes next: replayed as they are, a few per cent of the returns land in (measured on 4 min of
rh1 rallies: 1 of 40). For every contact this searches a small grid of
- offsets of the three corrections, added over a smooth window of frames around the contact (the
  wrist turns into the ball rather than jumping), and
- the contact's timing: the ball met a frame earlier or later in the swing, where the head moves
  and faces differently,
plays every candidate's contact exactly as the tennis environment would
(tennislab.control.demos.contact_outcomes: the same swept contact and bounce estimate the policy
will meet), and keeps the one whose return lands in the court nearest a target drawn for that
contact; a radian of offset and a frame of timing cost as much as `radian_cost_m` and
`frame_cost_m` metres of landing error. Contacts no candidate lands in keep the clip's own swing.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import torch
from tqdm import tqdm

from tennislab.control.env import TaskConfig


@dataclasses.dataclass(frozen=True)
class AimRules:
    """The candidates of the aim search and how they are ranked."""

    timing_frames: tuple[int, ...] = (-1, 0, 1)
    """the contact moved by this many frames"""
    wrist_rad: tuple[float, ...] = (-0.6, -0.3, 0.0, 0.3, 0.6)
    """offsets of each of the two wrist angles"""
    elbow_rad: tuple[float, ...] = (-0.6, -0.3, 0.0, 0.3, 0.6)
    """offsets of the elbow twist"""
    window: tuple[float, ...] = (0.25, 0.75, 1.0, 1.0, 0.75, 0.25)
    """share of the offset given to the actions of steps k-4 .. k+1 around a contact reached after
    k steps: the racket poses either side of the contact step get all of it"""
    radian_cost_m: float = 2.0
    frame_cost_m: float = 1.0
    batch: int = 2048
    """environments evaluated at once"""


def candidate_grid(rules: AimRules) -> tuple[np.ndarray, np.ndarray]:
    """(C,) timing shifts and (C, 3) correction offsets; candidate 0 is the clip's own swing."""
    grid = [(0, 0.0, 0.0, 0.0)] + [g for g in itertools.product(rules.timing_frames, rules.wrist_rad, rules.wrist_rad, rules.elbow_rad)
                                   if g != (0, 0.0, 0.0, 0.0)]
    grid = np.array(grid, float)
    return grid[:, 0].astype(int), grid[:, 1:]


def offset_actions(actions: torch.Tensor, contacts: list[list[int]], offsets: np.ndarray, window: tuple[float, ...],
                   latent_dim: int) -> torch.Tensor:
    """Actions (B, T, A) with each clip's contact-j offset `offsets[b][j]` (3,) added to the
    corrections over the window around contact frame contacts[b][j]."""
    out = actions.clone()
    steps = actions.shape[1]
    weights = torch.tensor(window, dtype=actions.dtype)
    lead = len(window) - 2  # the window ends one step after the contact step
    for b, frames in enumerate(contacts):
        for k, offset in zip(frames, offsets[b]):
            t = torch.arange(k - lead, k + 2)
            inside = (t >= 0) & (t < steps)
            out[b, t[inside], latent_dim:] += weights[inside, None] * torch.as_tensor(offset, dtype=actions.dtype)
    return out


@dataclasses.dataclass
class AimChoice:
    """Per clip and contact: the chosen candidate's contact frame and offset, and whether it lands in."""

    contacts: list[list[int]]
    shifted: list[np.ndarray]  # per clip (J,) bool: the contact was retimed
    offsets: list[np.ndarray]  # per clip (J, 3)
    lands_in: list[np.ndarray]  # per clip (J,) bool
    base_in: list[np.ndarray]   # per clip (J,) bool: the clip's own swing already lands in

    def stats(self) -> dict:
        lands, base = np.concatenate(self.lands_in), np.concatenate(self.base_in)
        shifted = np.concatenate(self.shifted)
        return {"contacts": int(len(lands)), "own_swing_in": float(base.mean()) if len(base) else 0.0,
                "aimed_in": float(lands.mean()) if len(lands) else 0.0,
                "retimed": float(shifted.mean()) if len(shifted) else 0.0,
                "mean_offset_rad": float(np.abs(np.concatenate(self.offsets)).mean()) if len(lands) else 0.0}


def search(evaluate, contacts: list[list[int]], steps: int, task: TaskConfig, rules: AimRules, rng: np.random.Generator,
           progress: bool = True) -> AimChoice:
    """Rank every candidate for every contact.

    `evaluate(clips, contacts, offsets)` plays the clips (indices) with those contact frames and
    per-contact offsets and returns, per clip, (J,) arrays of whether each contact's return
    landed in and where (J, 2) (NaN: that contact got no ball). `steps`: the demonstrations'
    length; targets are drawn from `task`'s."""
    timing, offsets = candidate_grid(rules)
    num = len(contacts)
    sizes = [len(c) for c in contacts]
    wanted = [np.stack([rng.uniform(*task.target_x, n), rng.uniform(*task.target_y, n)], 1) for n in sizes]
    best = [np.full(n, np.inf) for n in sizes]
    choice = [np.zeros(n, int) for n in sizes]
    base_in = [np.zeros(n, bool) for n in sizes]
    cost = rules.radian_cost_m * np.abs(offsets).sum(1) + rules.frame_cost_m * np.abs(timing)
    pairs = list(itertools.product(range(len(timing)), range(num)))
    for i in tqdm(range(0, len(pairs), rules.batch), desc="aim", unit="batch", disable=not progress):
        chunk = pairs[i:i + rules.batch]
        cands = np.array([c for c, _ in chunk])
        clips = np.array([b for _, b in chunk])
        moved = [[_retimed(k, timing[c], steps) for k in contacts[b]] for c, b in chunk]
        landed, landing = evaluate(clips, moved, [np.tile(offsets[c], (sizes[b], 1)) for c, b in chunk])
        for c, b, inn, where in zip(cands, clips, landed, landing):
            score = np.where(inn, np.linalg.norm(where - wanted[b], axis=1) + cost[c], np.inf)
            better = score < best[b]
            best[b][better], choice[b][better] = score[better], c
            if c == 0:
                base_in[b] = inn.copy()
    return AimChoice(contacts=[[_retimed(k, timing[c], steps) for k, c in zip(contacts[b], choice[b])] for b in range(num)],
                     shifted=[timing[choice[b]] != 0 for b in range(num)], offsets=[offsets[choice[b]] for b in range(num)],
                     lands_in=[np.isfinite(x) for x in best], base_in=base_in)


def playable(frame: int, steps: int) -> bool:
    """A contact at frame k can be played in a demonstration of `steps` steps: its three contact
    steps (frames k-2 .. k+1) and the actions that make them lie inside it."""
    return 3 <= frame <= steps - 1


def _retimed(frame: int, shift: int, steps: int) -> int:
    """A contact frame moved by `shift`; one moved out of what can be played keeps its own frame."""
    return int(frame + shift) if playable(frame + shift, steps) else int(frame)
