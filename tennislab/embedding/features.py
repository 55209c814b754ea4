"""The motion VAE's pose features, in global court coordinates (paper section 6), and back.

One frame is 288 numbers (facts.md, "Motion VAE"), in this order:

    root position (3) | root velocity (3) | joint positions relative to the root (23 x 3) |
    joint velocities (23 x 3) | local joint rotations in 6D, the root's first (24 x 6)

All vectors are in court axes (not the character's heading frame): conditioning on where the
player stands and faces on the court is what keeps generated motion from drifting. Velocities are
backward differences (frame t minus frame t-1, times fps), so a frame's features need only the
frame before it: a clip of T frames gives T-1 feature frames.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from tennislab.humanoid.skeleton import NUM_JOINTS
from tennislab.kinematics.fk import forward_kinematics
from tennislab.kinematics.rotations import quat_to_6d, sixd_to_quat

Tensor = torch.Tensor

NUM_BODY = NUM_JOINTS - 1
ROOT_POS = slice(0, 3)
ROOT_VEL = slice(3, 6)
JOINT_POS = slice(6, 6 + 3 * NUM_BODY)
JOINT_VEL = slice(JOINT_POS.stop, JOINT_POS.stop + 3 * NUM_BODY)
ROT6D = slice(JOINT_VEL.stop, JOINT_VEL.stop + 6 * NUM_JOINTS)
POSE_DIM = ROT6D.stop
PHASE_DIM = 2
"""the decoder also predicts (sin, cos) of the motion phase"""


def pose_features(root_pos: Tensor, rotations: Tensor, offsets: Tensor | np.ndarray, fps: float) -> Tensor:
    """(..., T-1, 288) features of frames 1..T-1 of poses (..., T, 3) / (..., T, 24, 4)."""
    if root_pos.shape[-2] < 2:
        raise ValueError(f"pose features need at least 2 frames, got {root_pos.shape[-2]}")
    positions, _ = forward_kinematics(root_pos, rotations, offsets)
    body = positions[..., 1:, :]
    relative = body - root_pos[..., None, :]
    root_vel = (root_pos[..., 1:, :] - root_pos[..., :-1, :]) * fps
    joint_vel = (body[..., 1:, :, :] - body[..., :-1, :, :]) * fps
    sixd = quat_to_6d(rotations[..., 1:, :, :])
    lead = relative.shape[:-3]
    frames = root_vel.shape[-2]
    return torch.cat(
        [
            root_pos[..., 1:, :],
            root_vel,
            relative[..., 1:, :, :].reshape(*lead, frames, 3 * NUM_BODY),
            joint_vel.reshape(*lead, frames, 3 * NUM_BODY),
            sixd.reshape(*lead, frames, 6 * NUM_JOINTS),
        ],
        dim=-1,
    )


def features_to_pose(features: Tensor, previous_root: Tensor | None, fps: float) -> tuple[Tensor, Tensor]:
    """Root position (..., 3) and local rotations (..., 24, 4) of (..., 288) features.

    The rotations are the decoded 6D rotations (Gram-Schmidt, so any 6 numbers give a rotation).
    The root is the mean of the predicted root position and the previous root advanced by the
    predicted velocity, where the previous root is known: both are predictions of the same point,
    and their mean damps the frame-to-frame noise either has alone.
    """
    root = features[..., ROOT_POS]
    if previous_root is not None:
        root = 0.5 * (root + previous_root + features[..., ROOT_VEL] / fps)
    rotations = sixd_to_quat(features[..., ROT6D].reshape(*features.shape[:-1], NUM_JOINTS, 6))
    return root, rotations


@dataclasses.dataclass
class Normalizer:
    """Per-feature mean and standard deviation of the training frames (the network sees z-scores)."""

    mean: Tensor
    std: Tensor

    MIN_STD = 1e-3
    """features that hardly vary (a hinge the data never moves) are scaled as if they varied this much"""

    @classmethod
    def fit(cls, frames: Tensor) -> "Normalizer":
        flat = frames.reshape(-1, frames.shape[-1]).double()
        return cls(flat.mean(0).float(), flat.std(0).clamp_min(cls.MIN_STD).float())

    def normalize(self, x: Tensor) -> Tensor:
        return (x - self.mean) / self.std

    def denormalize(self, x: Tensor) -> Tensor:
        return x * self.std + self.mean

    def state_dict(self) -> dict[str, Tensor]:
        return {"mean": self.mean, "std": self.std}

    @classmethod
    def from_state_dict(cls, state: dict[str, Tensor]) -> "Normalizer":
        return cls(state["mean"].float(), state["std"].float())


def feature_positions(features: Tensor) -> Tensor:
    """World joint positions (..., 24, 3) of feature frames (the root and root + relative positions)."""
    root = features[..., ROOT_POS]
    relative = features[..., JOINT_POS].reshape(*features.shape[:-1], NUM_BODY, 3)
    return torch.cat([root[..., None, :], root[..., None, :] + relative], dim=-2)
