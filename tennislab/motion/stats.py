"""Dataset statistics: how much motion, of which kind, how clean (jitter, foot sliding) and how
hard to run (pelvis speed and acceleration, and how fast the joints turn: a simulated body has
to follow both).

The quality figures pool every frame of every clip (a long clip weighs more than a short one)
and skip the frames the clips mark invalid.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from typing import Iterable

import numpy as np

from tennislab.humanoid.skeleton import JOINT_NAMES
from tennislab.motion.clip import MotionClip
from tennislab.motion.dataset import shot_counts, style_code
from tennislab.motion.metrics import foot_slide_terms, jitter_terms, joint_turn_rates, masked, pelvis_run_terms, sole_points


@dataclasses.dataclass
class MotionStats:
    clips: int = 0
    frames: int = 0
    minutes: float = 0.0
    minutes_by_style: dict[str, float] = dataclasses.field(default_factory=dict)
    minutes_by_source: dict[str, float] = dataclasses.field(default_factory=dict)
    shots: dict[str, int] = dataclasses.field(default_factory=dict)
    jitter_1e3_m_s3: float = float("nan")
    """mean |third derivative| of joint positions over all valid frames, 10^3 m/s^3"""
    foot_sliding_cm: float = float("nan")
    """mean horizontal slide per frame of the grounded sole points, cm"""
    foot_contact_share: float = float("nan")
    """share of sole-point frame pairs in ground contact"""
    pelvis_speed_p99_m_s: float = float("nan")
    pelvis_speed_max_m_s: float = float("nan")
    """horizontal pelvis speed over valid frame pairs"""
    pelvis_acceleration_p99_m_s2: float = float("nan")
    pelvis_acceleration_max_m_s2: float = float("nan")
    """horizontal pelvis acceleration over valid frame triples"""
    joint_turn_p99_rad_s: float = float("nan")
    joint_turn_max_rad_s: float = float("nan")
    """how fast the joints' local rotations turn, over valid frame pairs and joints 1-23; the
    fastest a human joint is measured to turn is ~42 rad/s (shoulder internal rotation in the
    serve, Fleisig et al. 2003)"""
    joint_turn_max_joint: str = ""


def motion_stats(clips: Iterable[MotionClip]) -> MotionStats:
    """Aggregate statistics over `clips` (streamed: one clip in memory at a time)."""
    stats = MotionStats()
    by_style: Counter[str] = Counter()
    by_source: Counter[str] = Counter()
    shots: Counter[str] = Counter()
    jitter_sum = jitter_count = slide_sum = contact_count = pair_count = 0.0
    speeds: list[np.ndarray] = []
    accelerations: list[np.ndarray] = []
    turns: list[np.ndarray] = []
    for clip in clips:
        minutes = clip.duration_s / 60.0
        stats.clips += 1
        stats.frames += clip.num_frames
        stats.minutes += minutes
        by_style[style_code(clip.handedness, clip.backhand)] += minutes
        by_source[clip.source] += minutes
        shots.update(shot_counts(clip))
        pos = clip.joint_positions()
        valid = clip.valid
        if clip.num_frames >= 4:
            windows = valid[3:] & valid[2:-1] & valid[1:-2] & valid[:-3]
            terms = jitter_terms(pos, clip.fps)[windows]
            jitter_sum += float(terms.sum())
            jitter_count += terms.size
        if clip.num_frames >= 2:
            displacement, contact = foot_slide_terms(sole_points(pos, clip.shape))
            contact = contact & (valid[1:] & valid[:-1])[:, None]
            slide_sum += float(masked(displacement, contact).sum())
            contact_count += float(contact.sum())
            pair_count += float(((valid[1:] & valid[:-1]).sum()) * contact.shape[1])
            turns.append(joint_turn_rates(clip.rotations, clip.fps)[valid[1:] & valid[:-1]])
        if clip.num_frames >= 3:
            speed, acceleration = pelvis_run_terms(clip.root_pos, clip.fps)
            speeds.append(speed[valid[1:] & valid[:-1]])
            accelerations.append(acceleration[valid[2:] & valid[1:-1] & valid[:-2]])
    stats.minutes_by_style = dict(sorted(by_style.items()))
    stats.minutes_by_source = dict(sorted(by_source.items()))
    stats.shots = dict(sorted(shots.items()))
    if jitter_count:
        stats.jitter_1e3_m_s3 = jitter_sum / jitter_count / 1000.0
    if contact_count:
        stats.foot_sliding_cm = 100.0 * slide_sum / contact_count
    if pair_count:
        stats.foot_contact_share = contact_count / pair_count
    for values, p99, top in ((speeds, "pelvis_speed_p99_m_s", "pelvis_speed_max_m_s"),
                             (accelerations, "pelvis_acceleration_p99_m_s2", "pelvis_acceleration_max_m_s2")):
        pooled = np.concatenate(values) if values else np.zeros(0)
        if pooled.size:
            setattr(stats, p99, float(np.percentile(pooled, 99)))
            setattr(stats, top, float(pooled.max()))
    pooled = np.concatenate(turns) if turns else np.zeros((0, len(JOINT_NAMES) - 1))
    if pooled.size:
        stats.joint_turn_p99_rad_s = float(np.percentile(pooled, 99))
        stats.joint_turn_max_rad_s = float(pooled.max())
        stats.joint_turn_max_joint = JOINT_NAMES[1 + int(np.argmax(pooled.max(0)))]
    return stats


def format_stats(stats: MotionStats) -> str:
    """A short human-readable summary."""

    def parts(d: dict, fmt: str) -> str:
        return ", ".join(f"{k} {fmt.format(v)}" for k, v in d.items()) or "none"

    return "\n".join([
        f"clips        {stats.clips} ({stats.frames} frames, {stats.minutes:.1f} min)",
        f"by style     {parts(stats.minutes_by_style, '{:.1f} min')}",
        f"by source    {parts(stats.minutes_by_source, '{:.1f} min')}",
        f"shots        {sum(stats.shots.values())}: {parts(stats.shots, '{}')}",
        f"jitter       {stats.jitter_1e3_m_s3:.3f} x 10^3 m/s^3",
        f"foot sliding {stats.foot_sliding_cm:.3f} cm ({100 * stats.foot_contact_share:.0f}% of sole points grounded)",
        f"pelvis run   speed p99 {stats.pelvis_speed_p99_m_s:.2f}, max {stats.pelvis_speed_max_m_s:.2f} m/s; "
        f"acceleration p99 {stats.pelvis_acceleration_p99_m_s2:.1f}, max {stats.pelvis_acceleration_max_m_s2:.1f} m/s^2",
        f"joint turns  p99 {stats.joint_turn_p99_rad_s:.1f}, max {stats.joint_turn_max_rad_s:.1f} rad/s ({stats.joint_turn_max_joint or '-'})",
    ])
