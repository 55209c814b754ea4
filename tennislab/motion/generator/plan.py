"""The schedule of one generated point: who hits when, which stroke, and where the ball is met.

Everything is planned for a right-handed near-side player (y < 0, facing +y); left-handed styles
are mirrored afterwards (see assemble.mirror_clip). Times follow published rally timing
(facts.md, "Tennis biomechanics"): groundstroke flight 0.85-1.2 s, rallies of ~5 shots, serve
contact at ~1.5 x body height.

The pelvis moves between rests along minimum-jerk paths (footwork.min_jerk), and every move is
planned to stay within a human's running speed and acceleration: balls are met no farther than
the time to the contact lets the player run, and between shots the player recovers only as far
as the time to the next split step allows. Without that the library asked for 10-14 m/s dashes
and 3-6 g stops that no simulated (or real) body can follow.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tennislab.court.geometry import BASELINE_Y
from tennislab.motion.generator.styles import Style

FPS = 30.0
STANCE_DEPTH = BASELINE_Y + 0.6
"""distance behind the net of the player's recovery position (0.6 m behind the baseline)"""
MAX_RUN_SPEED = 6.0
"""peak horizontal pelvis speed of a move, m/s (tennis players' sprints peak at ~5-6 m/s)"""
MAX_RUN_ACCELERATION = 15.0
"""peak horizontal pelvis acceleration of a move, m/s^2 (~1.5 g; the imported mocap's p99 is ~20
including the sway of its steps)"""
SPLIT_LANDING_S = 0.133
"""split-step landing after the opponent's contact (facts.md)"""
SETUP_LEAD_S = (0.18, 0.26)
"""the pelvis reaches its hitting position this long before contact (times the shot's tempo)"""
HOLD_AFTER_CONTACT_S = 0.3
"""the pelvis holds its hitting position this long after contact (times the tempo)"""
RECOVERY_LEAD_S = 0.28
"""recovery ends this long before the next split step lands"""
MIN_RECOVERY_S = 0.35
"""no recovery move in a shorter window: the player stays where it hit"""
FINAL_RECOVERY_S = 1.3
"""the recovery after a point's last shot"""
SERVE_STANCE = np.array([-0.1, -0.45])
"""serve stance centre minus the pelvis at contact, metres for a 1.85 m player"""
SERVE_LANDING = np.array([0.3, 0.3])
"""pelvis after the serve's landing minus the pelvis at contact, metres for a 1.85 m player"""
SERVE_LANDING_S = 0.45
"""the pelvis lands this long after the serve's contact"""
MIN_JERK_PEAK_SPEED = 1.875
"""peak speed of a rest-to-rest minimum-jerk move of D metres in T seconds, in units of D / T"""
MIN_JERK_PEAK_ACCELERATION = 10.0 / np.sqrt(3.0)
"""its peak acceleration, in units of D / T^2"""


def max_move(seconds: float) -> float:
    """The longest rest-to-rest minimum-jerk move (m) in `seconds` within the speed and acceleration limits."""
    t = max(seconds, 0.0)
    return min(MAX_RUN_SPEED * t / MIN_JERK_PEAK_SPEED, MAX_RUN_ACCELERATION * t * t / MIN_JERK_PEAK_ACCELERATION)


def toward(start: np.ndarray, goal: np.ndarray, seconds: float) -> np.ndarray:
    """As far from `start` toward `goal` as a move of `seconds` gets (all of it if it can)."""
    step = np.asarray(goal, float) - start
    dist = float(np.linalg.norm(step))
    reach = max_move(seconds)
    return np.asarray(goal, float).copy() if dist <= reach else start + step * (reach / dist)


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
    setup_lead: float
    """seconds before contact the pelvis reaches its hitting position (groundstrokes)"""


@dataclasses.dataclass(frozen=True)
class PointPlan:
    num_frames: int
    serving: bool
    shots: list[Shot]
    opponent_frames: list[int]
    recovery_xy: np.ndarray
    """(2,) where the player waits between shots, when there is time to get there"""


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
    """Sample the ball's contact point and the stroke that answers it; returns (stroke, contact, root).
    The pelvis moves from `from_xy` to `root` in `time_to_move` seconds: a ball beyond that run is
    met at its end (the player stretches as far as it gets)."""
    move = np.array([np.clip(rng.normal(0.0, 1.6), -3.2, 3.2), rng.uniform(-0.6, 1.4)])
    move = toward(np.zeros(2), move, time_to_move)
    dx = float(move[0])
    if dx > 0.25:
        stroke = "forehand"
    elif dx < -0.25:
        stroke = "backhand"
    else:
        stroke = "forehand" if rng.random() < 0.6 else "backhand"
    if stroke == "backhand" and rng.random() < style.slice_rate:
        stroke = "slice"
    offset = _reach_offset(stroke, style, rng)
    contact_xy = from_xy + move + offset[:2]
    contact_xy[0] = np.clip(contact_xy[0], -4.6, 4.6)
    contact = np.array([contact_xy[0], contact_xy[1], _contact_height(stroke, style, rng)])
    root = contact - offset
    root[2] = 0.0  # height chosen by the pose solver
    return stroke, contact, root


def recovery_start(shot: Shot, hit_xy: np.ndarray, scale: float) -> tuple[float, np.ndarray]:
    """When and where the pelvis starts its recovery after `shot`: its hitting position `hit_xy`
    once the hold after contact is over, or the serve's landing (`scale`: body height / 1.85 m)."""
    tc = shot.contact_frame / FPS
    if shot.stroke == "serve":
        return tc + SERVE_LANDING_S, hit_xy[:2] + SERVE_LANDING * scale
    return tc + HOLD_AFTER_CONTACT_S * shot.tempo, np.asarray(hit_xy[:2], float).copy()


def recovery_window(after_hit: float, next_opponent_frame: int | None, end_frame: int | None) -> float:
    """Seconds from the pelvis leaving its hitting (or serve landing) position to the end of the
    recovery: until shortly before the next split step, or the point's end after its last shot."""
    if next_opponent_frame is not None:
        t_end = next_opponent_frame / FPS + SPLIT_LANDING_S - RECOVERY_LEAD_S
    else:
        t_end = after_hit + FINAL_RECOVERY_S
    if end_frame is not None:
        t_end = min(t_end, end_frame / FPS - 0.05)
    return t_end - after_hit


def approach_window(contact_frame: int, setup_lead: float, prev_opponent_frame: int) -> float:
    """Seconds the pelvis has to run from its split step to its hitting position."""
    return contact_frame / FPS - setup_lead - (prev_opponent_frame / FPS + SPLIT_LANDING_S)


def recovery_target(hit_xy: np.ndarray, recovery_xy: np.ndarray, window: float) -> np.ndarray:
    """Where the pelvis recovers to in `window` seconds: toward the waiting position as far as it gets."""
    return toward(hit_xy, recovery_xy, window) if window > MIN_RECOVERY_S else np.asarray(hit_xy, float).copy()


def rest_position(goal: np.ndarray, reaches: list[tuple[np.ndarray, float]], iterations: int = 50) -> np.ndarray:
    """The point nearest `goal` within reach (a move of the given seconds) of every (centre,
    seconds): where the pelvis can wait between leaving one hitting position and running to the
    next (Dykstra's alternating projections onto the discs). When two discs do not meet, the point
    between their centres that overshoots both runs' limits by the same factor."""
    if len(reaches) == 2:
        (a, ta), (b, tb) = ((np.asarray(c, float), t) for c, t in reaches)
        ra, rb = max_move(ta), max_move(tb)
        if np.linalg.norm(b - a) > ra + rb:
            return a + (b - a) * (ra / max(ra + rb, 1e-9))
    point = np.asarray(goal, float).copy()
    fixes = [np.zeros(2) for _ in reaches]
    for _ in range(iterations):
        for k, (centre, seconds) in enumerate(reaches):
            moved = point + fixes[k]
            projected = toward(np.asarray(centre, float), moved, seconds)
            fixes[k] = moved - projected
            point = projected
    return point


def plan_point(style: Style, rng: np.random.Generator) -> PointPlan:
    """One point: a serve or a return, then groundstrokes alternating with the opponent's hits."""
    scale = style.shape.height_m / 1.85
    serving = bool(rng.random() < 0.5)
    recovery = np.array([rng.uniform(-0.4, 0.4), -STANCE_DEPTH + rng.uniform(-0.3, 0.3)])
    shots: list[Shot] = []
    opponent: list[int] = []
    leave: tuple[float, np.ndarray] | None = None
    """when and where the last shot's recovery starts (its hitting position, or the serve's landing)"""
    t = rng.uniform(0.6, 1.0)
    if serving:
        # Deuce or ad court: stand just behind the baseline beside the centre mark.
        side = 1.0 if rng.random() < 0.5 else -1.0
        offset = _reach_offset("serve", style, rng)
        root = np.array([side * rng.uniform(0.4, 1.0), -BASELINE_Y - 0.35, 0.0])
        contact = root + offset
        contact[2] = _contact_height("serve", style, rng)
        t_contact = t + rng.uniform(1.25, 1.45)  # toss release ~0.85 s before contact, stance before
        shots.append(Shot("serve", _frame(t_contact), contact, root, 1.0, None, 0.0))
        leave = recovery_start(shots[-1], root, scale)
        t = t_contact + rng.uniform(0.9, 1.15)  # serve flight plus the return's swing
    else:
        t += rng.uniform(0.3, 0.6)
    opponent.append(_frame(t))
    rally_length = int(rng.integers(1, 6))
    here = recovery.copy()
    for k in range(rally_length):
        if leave is not None:  # where the previous shot's recovery gets to, now that the next opponent contact is known
            here = recovery_target(leave[1], recovery, recovery_window(leave[0], opponent[-1], None))
        flight = rng.uniform(0.75, 0.95) if (k == 0 and not serving) else rng.uniform(0.85, 1.2)
        frame = _frame(t + flight)
        tempo = rng.uniform(0.88, 1.12)
        setup_lead = rng.uniform(*SETUP_LEAD_S) * tempo
        stroke, contact, root = _groundstroke(style, rng, here, approach_window(frame, setup_lead, opponent[-1]))
        shots.append(Shot(stroke, frame, contact, root, tempo, opponent[-1], setup_lead))
        leave = recovery_start(shots[-1], root, scale)
        t = frame / FPS + rng.uniform(0.9, 1.2)
        if k < rally_length - 1:
            opponent.append(_frame(t))
    # The point ends with the player's last shot (a winner or the opponent's error) and a recovery.
    end = shots[-1].contact_frame + _frame(rng.uniform(1.5, 2.0))
    return PointPlan(num_frames=end, serving=serving, shots=shots, opponent_frames=opponent, recovery_xy=recovery)
