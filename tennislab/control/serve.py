"""Serve episodes (paper 7.1): the player starts in a pre-serve pose with the ball tossed.

Pre-serve poses come from the generated library's serves, `TOSS_LEAD_S` before their contact: the
free hand's position there releases the toss, which is aimed (shooting through the court's own
ball flight, drag and all) to pass the serve's contact point halfway through the step of its
contact. The served ball is asked into the diagonal service box.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from tennislab.court.geometry import SERVICE_LINE_Y
from tennislab.embedding.features import pose_features
from tennislab.embedding.rollout import MotionEmbedding
from tennislab.humanoid.skeleton import JOINT_INDEX, joint_offsets
from tennislab.kinematics.fk import forward_kinematics
from tennislab.motion.generator import generate_clips
from tennislab.physics.launcher import Launch

TOSS_LEAD_S = 0.85
"""the toss leaves the hand this long before contact (facts.md, "Tennis biomechanics")"""
SERVE_BOX_X = (0.3, 3.8)
"""|x| of the asked bounce, on the side diagonal to the server"""
SERVE_BOX_Y = (1.5, SERVICE_LINE_Y - 0.4)


@dataclasses.dataclass
class ServeStarts:
    """S pre-serve states of one player style (the near half, facing +y)."""

    features: torch.Tensor  # (S, 288) the pose an episode starts from
    toss: Launch            # the tossed balls, one per pose, launched at the end of the first step
    contact_frame: np.ndarray  # (S,) episode frame of the serve's contact
    contact: np.ndarray     # (S, 3) where the racket met the ball in the generated serve


def aim_toss(start: np.ndarray, goal: np.ndarray, seconds: np.ndarray, flight, substeps_hz: float, iterations: int = 6) -> np.ndarray:
    """Launch velocities (S, 3) that fly balls from `start` to `goal` in `seconds` (no spin),
    by shooting: a vacuum throw, corrected by the miss of each flight."""
    g = np.array([0.0, 0.0, -9.81])
    vel = (goal - start) / seconds[:, None] - 0.5 * g * seconds[:, None]
    steps = np.round(seconds * substeps_hz).astype(int)
    for _ in range(iterations):
        pos, v, spin = start.copy(), vel.copy(), np.zeros_like(start)
        end = pos.copy()
        for k in range(int(steps.max())):
            pos, v, spin, _ = flight.step(pos, v, spin, 1.0 / substeps_hz)
            done = steps == k + 1
            end[done] = pos[done]
        vel = vel + (goal - end) / seconds[:, None]
    return vel


def serve_starts(embedding: MotionEmbedding, flight, physics_hz: int, count: int = 64, seed: int = 0) -> ServeStarts:
    """`count` pre-serve states from generated serves of the embedding's style."""
    fps = embedding.fps
    lead = int(round(TOSS_LEAD_S * fps))
    offsets = joint_offsets(embedding.shape)
    offsets_t = torch.as_tensor(offsets, dtype=torch.float32)
    free_hand = JOINT_INDEX["L_Hand" if embedding.handedness == "right" else "R_Hand"]
    feats, hands, contacts, frames = [], [], [], []
    for attempt in range(8):  # about one point in two is a serve, one point ~10 s
        for clip in generate_clips(embedding.style, max(0.4 * (count - len(feats)), 0.5), seed + attempt):
            serve = next((c for c in clip.contacts if c.own and c.stroke == "serve"), None)
            if serve is None or serve.frame - lead < 2:
                continue
            s = serve.frame - lead
            root = torch.as_tensor(clip.root_pos[s - 1:s + 2], dtype=torch.float32)
            rot = torch.as_tensor(clip.rotations[s - 1:s + 2], dtype=torch.float32)
            feats.append(pose_features(root, rot, offsets_t, fps)[0])
            positions, _ = forward_kinematics(root[2:3], rot[2:3], offsets)
            hands.append(positions[0, free_hand].double().numpy())
            contacts.append(np.asarray(serve.position, float))
            frames.append(lead)
            if len(feats) == count:
                break
        if len(feats) == count:
            break
    if not feats:
        raise RuntimeError(f"the generator gave no serves for style {embedding.style}")
    hands, contacts, frames = np.stack(hands), np.stack(contacts), np.asarray(frames)
    # The toss leaves the hand at frame 1 (launches come at the end of a step) and meets the
    # contact halfway through the step that reaches the contact frame: (frames - 1.5) frames on.
    seconds = (frames - 1.5) / fps
    vel = aim_toss(hands, contacts, seconds, flight, float(physics_hz))
    n = len(hands)
    toss = Launch(pos=hands, vel=vel, spin=np.zeros((n, 3)), bounce_pos=contacts * np.array([1.0, 1.0, 0.0]),
                  bounce_time=np.full(n, np.inf), interval=np.zeros(n), acceptance=1.0)
    return ServeStarts(features=torch.stack(feats), toss=toss, contact_frame=frames, contact=contacts)


def serve_targets(root_x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(k, 2) asked bounces in the service box diagonal to servers standing at root_x."""
    side = np.where(root_x >= 0.0, 1.0, -1.0)
    x = -side * rng.uniform(*SERVE_BOX_X, len(root_x))
    return np.stack([x, rng.uniform(*SERVE_BOX_Y, len(root_x))], axis=1)
