"""The reference motion an imitation policy tracks: every clip of a dataset as flat frame tensors.

Clips are split into runs of valid frames and stacked end to end, so that a batch of environments
looks up its reference with one gather per quantity (no per-environment Python). Everything a
step needs is precomputed once: the hinge angles the PD targets start from, the qvel terms a reset
starts from (tennislab.kinematics.fk.pose_velocities), and the world joint positions and rotations
of the *simulated* body (forward kinematics with the humanoid's own offsets, so a clip recorded on
another body shape is tracked by joint angles and root trajectory, not by its original positions).

Video clips carry 2D keypoints (mediapipe's 33 landmarks) and a per-frame camera; they are reduced
to the joints they locate (tennislab.video.ik.landmarks_to_joints) for the keypoint reward.
"""

from __future__ import annotations

import dataclasses
from typing import Iterable

import numpy as np
import torch

from tennislab.errors import UserError
from tennislab.humanoid.skeleton import BodyShape, joint_offsets
from tennislab.kinematics.fk import forward_kinematics, pose_velocities, rotations_to_joint_angles
from tennislab.kinematics.rotations import quat_normalize
from tennislab.motion.clip import MotionClip
from tennislab.video.ik import MAPPED_JOINTS, landmarks_to_joints

NUM_KEYPOINT_JOINTS = len(MAPPED_JOINTS)


@dataclasses.dataclass
class ReferenceBank:
    """Frames of many clips stacked along dim 0; segment s covers [start[s], start[s] + length[s])."""

    fps: float
    shape: BodyShape
    root_pos: torch.Tensor  # (F, 3) court frame
    local_rot: torch.Tensor  # (F, 24, 4) local joint rotations, [:, 0] the pelvis in the court frame
    hinge: torch.Tensor  # (F, 69) three-hinge angles, qpos order
    hinge_rate: torch.Tensor  # (F, 69)
    root_linvel: torch.Tensor  # (F, 3) world frame
    root_angvel: torch.Tensor  # (F, 3) pelvis frame (MuJoCo's free-joint qvel)
    body_pos: torch.Tensor  # (F, 24, 3) world joint positions of the simulated body
    body_rot: torch.Tensor  # (F, 24, 4) world joint rotations
    keypoints: torch.Tensor  # (F, K, 3) pixel x, y, confidence of the mapped joints; NaN where none
    camera: torch.Tensor  # (F, 3, 4) projection matrices; NaN where unknown
    start: torch.Tensor  # (S,) long, first frame of each segment
    length: torch.Tensor  # (S,) long
    segment_clip: list[int]
    """index of the source clip of each segment"""
    segment_offset: list[int]
    """first frame of each segment inside its source clip"""

    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def num_segments(self) -> int:
        return int(self.start.shape[0])

    @property
    def has_keypoints(self) -> torch.Tensor:
        """(F,) bool: frames with a camera and at least one keypoint."""
        seen = torch.isfinite(self.keypoints).all(-1).any(-1)
        return seen & torch.isfinite(self.camera).flatten(1).all(-1)

    def sample_starts(self, count: int, first_frame_prob: float, generator: torch.Generator) -> torch.Tensor:
        """Global start frames for `count` episodes: a segment's first frame with probability
        `first_frame_prob`, else a uniformly random frame (reference-state initialisation).

        Segments are drawn in proportion to their length either way; the last frame of a segment is
        never a start (the policy always sees a next target frame)."""
        spans = (self.length - 1).to(torch.float64)
        segment = torch.multinomial(spans, count, replacement=True, generator=generator)
        offset = (torch.rand(count, generator=generator, dtype=torch.float64) * spans[segment]).long()
        first = torch.rand(count, generator=generator) < first_frame_prob
        return self.start[segment] + torch.where(first, torch.zeros_like(offset), offset)

    def segment_of(self, frames: torch.Tensor) -> torch.Tensor:
        """Index of the segment that holds each global frame."""
        return torch.searchsorted(self.start, frames, right=True) - 1

    def segment_first(self, frames: torch.Tensor) -> torch.Tensor:
        return self.start[self.segment_of(frames)]

    def segment_end(self, frames: torch.Tensor) -> torch.Tensor:
        """Last frame index of the segment that holds each global frame."""
        segment = self.segment_of(frames)
        return self.start[segment] + self.length[segment] - 1


def build_bank(
    clips: Iterable[MotionClip], shape: BodyShape, fps: float, min_frames: int = 10
) -> ReferenceBank:
    """Stack the valid runs (at least `min_frames` long) of `clips`, which must all be at `fps`."""
    parts: list[dict[str, torch.Tensor]] = []
    segment_clip: list[int] = []
    segment_offset: list[int] = []
    offsets = joint_offsets(shape)
    for index, clip in enumerate(clips):
        if abs(clip.fps - fps) > 1e-6:
            raise UserError(f"clip {index} ({clip.meta.get('name', '?')}) is at {clip.fps} fps; the policy runs at {fps}")
        for lo, hi in _valid_runs(clip.valid, min_frames):
            parts.append(_clip_frames(clip.slice(lo, hi), offsets))
            segment_clip.append(index)
            segment_offset.append(lo)
    if not parts:
        raise UserError(f"no clip holds a run of {min_frames} or more valid frames to imitate")
    lengths = torch.tensor([p["root_pos"].shape[0] for p in parts])
    starts = torch.cat([torch.zeros(1, dtype=torch.long), torch.cumsum(lengths, 0)[:-1]])
    stacked = {k: torch.cat([p[k] for p in parts]).float() for k in parts[0]}
    return ReferenceBank(
        fps=fps, shape=shape, start=starts, length=lengths, segment_clip=segment_clip,
        segment_offset=segment_offset, **stacked,
    )


def _valid_runs(valid: np.ndarray, min_frames: int) -> list[tuple[int, int]]:
    """[lo, hi) runs of consecutive valid frames at least min_frames long."""
    edges = np.diff(np.concatenate([[0], valid.astype(np.int8), [0]]))
    runs = zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))
    return [(int(lo), int(hi)) for lo, hi in runs if hi - lo >= min_frames]


def _clip_frames(clip: MotionClip, offsets: np.ndarray) -> dict[str, torch.Tensor]:
    root_pos = torch.as_tensor(clip.root_pos, dtype=torch.float64)
    rotations = quat_normalize(torch.as_tensor(clip.rotations, dtype=torch.float64))
    _, angles = rotations_to_joint_angles(rotations)
    linvel, angvel, rates = pose_velocities(root_pos, rotations, clip.fps)
    body_pos, body_rot = forward_kinematics(root_pos, rotations, offsets)
    frames = clip.num_frames
    keypoints = torch.full((frames, NUM_KEYPOINT_JOINTS, 3), float("nan"), dtype=torch.float64)
    camera = torch.full((frames, 3, 4), float("nan"), dtype=torch.float64)
    if clip.keypoints2d is not None and clip.camera is not None and np.asarray(clip.keypoints2d).shape[1] == 33:
        keypoints = torch.as_tensor(landmarks_to_joints(np.asarray(clip.keypoints2d, dtype=np.float64)))
        camera = torch.as_tensor(np.asarray(clip.camera, dtype=np.float64))
    return {
        "root_pos": root_pos, "local_rot": rotations, "hinge": angles.reshape(frames, -1),
        "hinge_rate": rates.reshape(frames, -1), "root_linvel": linvel, "root_angvel": angvel,
        "body_pos": body_pos, "body_rot": body_rot, "keypoints": keypoints, "camera": camera,
    }
