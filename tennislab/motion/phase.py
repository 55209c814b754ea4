"""The paper's motion phase: a cyclic variable over the shot-to-shot cycle of a rally.

theta = pi at the player's own ball contact and 0 (= 2 pi) at the opponent's contact (when the
player recovers), linear in between. Contact labels are sparse (the paper labels ~20% of shots),
so phase is only defined where the number of cycles between two labels is unambiguous: between an
own contact and an opponent contact next to each other, or, when shots are assumed to alternate,
between two consecutive contacts of the same player (one full cycle). Everything else is
unknown and masked out, for the semi-supervised phase loss.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from tennislab.motion.clip import Contact, MotionClip

TWO_PI = 2.0 * np.pi


def phase_labels(
    num_frames: int,
    contacts: Sequence[Contact],
    fps: float,
    max_gap_s: float = 3.0,
    assume_alternating: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Phase per frame in [0, 2 pi) and a mask of the frames where it is known.

    Two neighbouring labels further apart than `max_gap_s` (a break between points, or unlabelled
    shots in between) leave the frames between them unknown. With `assume_alternating`, two
    consecutive contacts of the same player are one full cycle apart (the opponent's unlabelled hit
    lies between them); without it such spans stay unknown.
    """
    theta = np.zeros(num_frames)
    known = np.zeros(num_frames, dtype=bool)
    anchors = sorted(contacts, key=lambda c: c.frame)
    frames = [c.frame for c in anchors]
    if len(set(frames)) != len(frames):
        raise ValueError(f"two contacts share a frame: {sorted(frames)}")
    for c in anchors:
        theta[c.frame] = np.pi if c.own else 0.0
        known[c.frame] = True
    max_gap = max_gap_s * fps
    for a, b in zip(anchors[:-1], anchors[1:]):
        if b.frame - a.frame > max_gap:
            continue
        start = np.pi if a.own else 0.0
        if a.own != b.own:
            span = np.pi
        elif assume_alternating:
            span = TWO_PI
        else:
            continue
        t = np.arange(a.frame, b.frame + 1)
        theta[t] = np.mod(start + span * (t - a.frame) / (b.frame - a.frame), TWO_PI)
        known[t] = True
    return theta, known


def clip_phase(clip: MotionClip, max_gap_s: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """phase_labels of a clip's own contact labels."""
    return phase_labels(clip.num_frames, clip.contacts, clip.fps, max_gap_s)


def phase_features(theta: np.ndarray) -> np.ndarray:
    """(sin theta, cos theta) in the last axis: the encoding without a jump at 2 pi."""
    theta = np.asarray(theta)
    return np.stack([np.sin(theta), np.cos(theta)], axis=-1)
