"""The schedule of one generated point: who hits when, which stroke, and where the ball is met.

Everything is planned for a right-handed near-side player (y < 0, facing +y); left-handed styles
are mirrored afterwards (see assemble.mirror_clip). Times follow published rally timing
(facts.md, "Tennis biomechanics"): groundstroke flight 0.85-1.2 s, rallies of ~5 shots, serve
contact at ~1.5 x body height.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tennislab.court.geometry import BASELINE_Y
from tennislab.motion.generator.styles import Style

FPS = 30.0
STANCE_DEPTH = BASELINE_Y + 0.6
"""distance behind the net of the player's recovery position (0.6 m behind the baseline)"""
MAX_RUN_SPEED = 5.0
"""m/s a player covers between the split step and the hitting position"""


@dataclasses.dataclass(frozen=True)
class Shot:
    """One of the player's own hits, as planned (before the pose solver places the body)."""

    stroke: str
    """forehand, backhand, slice or serve"""
    contact_frame: int
    contact: np.ndarray
    """(3,) where the racket head centre meets the ball, court frame"""
    root_guess: np.ndarray
    """(3,) pelvis position at contact that puts the contact at a natural reach"""
    tempo: float
    """swing-duration scale (1 = nominal); <1 is a quicker swing"""
    prev_opponent_frame: int | None
    """frame of the opponent's contact that sent this ball (None for a serve)"""


@dataclasses.dataclass(frozen=True)
class PointPlan:
    num_frames: int
    serving: bool
    shots: list[Shot]
    opponent_frames: list[int]
    recovery_xy: np.ndarray
    """(2,) where the player waits between shots"""


def _frame(t: float) -> int:
    return int(round(t * FPS))


def _reach_offset(stroke: str, style: Style, rng: np.random.Generator) -> np.ndarray:
    """Contact point minus pelvis position at contact (court frame, right-handed player)."""
    height = style.shape.height_m
    if stroke == "serve":
        return np.array([rng.uniform(0.05, 0.3), rng.uniform(0.35, 0.6), 0.0])
    side = rng.uniform(0.62, 0.82)
    front = {
        "forehand": rng.uniform(0.35, 0.65),
        "backhand": rng.uniform(0.45, 0.7) if style.backhand == "one" else rng.uniform(0.3, 0.5),
        "slice": rng.uniform(0.35, 0.6),
    }[stroke]
    sign = 1.0 if stroke == "forehand" else -1.0
    return np.array([sign * side, front, 0.0]) * (height / 1.85)


def _contact_height(stroke: str, style: Style, rng: np.random.Generator) -> float:
    scale = style.shape.height_m / 1.85
    if stroke == "serve":
        return 1.5 * style.shape.height_m + rng.uniform(-0.08, 0.05)
    low, mode, high = (0.5, 0.75, 1.05) if stroke == "slice" else (0.6, 0.9, 1.25)
    return rng.triangular(low, mode, high) * scale


def _groundstroke(style: Style, rng: np.random.Generator, from_xy: np.ndarray, time_to_move: float) -> tuple[str, np.ndarray, np.ndarray]:
    """Sample the ball's contact point and the stroke that answers it; returns (stroke, contact, root)."""
    reach = MAX_RUN_SPEED * max(time_to_move, 0.1)
    dx = float(np.clip(rng.normal(0.0, 1.6), -min(3.2, reach), min(3.2, reach)))
    if dx > 0.25:
        stroke = "forehand"
    elif dx < -0.25:
        stroke = "backhand"
    else:
        stroke = "forehand" if rng.random() < 0.6 else "backhand"
    if stroke == "backhand" and rng.random() < style.slice_rate:
        stroke = "slice"
    offset = _reach_offset(stroke, style, rng)
    contact_xy = from_xy + np.array([dx, rng.uniform(-0.6, 1.4)]) + offset[:2]
    contact_xy[0] = np.clip(contact_xy[0], -4.6, 4.6)
    contact = np.array([contact_xy[0], contact_xy[1], _contact_height(stroke, style, rng)])
    root = contact - offset
    root[2] = 0.0  # height chosen by the pose solver
    return stroke, contact, root


def plan_point(style: Style, rng: np.random.Generator) -> PointPlan:
    """One point: a serve or a return, then groundstrokes alternating with the opponent's hits."""
    serving = bool(rng.random() < 0.5)
    recovery = np.array([rng.uniform(-0.4, 0.4), -STANCE_DEPTH + rng.uniform(-0.3, 0.3)])
    shots: list[Shot] = []
    opponent: list[int] = []
    t = rng.uniform(0.6, 1.0)
    if serving:
        # Deuce or ad court: stand just behind the baseline beside the centre mark.
        side = 1.0 if rng.random() < 0.5 else -1.0
        offset = _reach_offset("serve", style, rng)
        root = np.array([side * rng.uniform(0.4, 1.0), -BASELINE_Y - 0.35, 0.0])
        contact = root + offset
        contact[2] = _contact_height("serve", style, rng)
        t_contact = t + rng.uniform(1.25, 1.45)  # toss release ~0.85 s before contact, stance before
        shots.append(Shot("serve", _frame(t_contact), contact, root, 1.0, None))
        t = t_contact + rng.uniform(0.9, 1.15)  # serve flight plus the return's swing
    else:
        t += rng.uniform(0.3, 0.6)
    opponent.append(_frame(t))
    rally_length = int(rng.integers(1, 6))
    here = recovery.copy()
    for k in range(rally_length):
        flight = rng.uniform(0.75, 0.95) if (k == 0 and not serving) else rng.uniform(0.85, 1.2)
        t_contact = t + flight
        stroke, contact, root = _groundstroke(style, rng, here, flight - 0.35)
        tempo = rng.uniform(0.88, 1.12)
        shots.append(Shot(stroke, _frame(t_contact), contact, root, tempo, opponent[-1]))
        t = t_contact + rng.uniform(0.9, 1.2)
        if k < rally_length - 1:
            opponent.append(_frame(t))
        here = recovery
    # The point ends with the player's last shot (a winner or the opponent's error) and a recovery.
    end = shots[-1].contact_frame + _frame(rng.uniform(1.5, 2.0))
    return PointPlan(num_frames=end, serving=serving, shots=shots, opponent_frames=opponent, recovery_xy=recovery)
