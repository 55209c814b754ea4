"""Retarget motion from another skeleton (BVH, DeepMimic) onto ours, and stand it on the ground.

The source motion must already be in our axes (z up, facing +y, x to the right). Each of our
joints that has a counterpart takes the counterpart's *world* orientation, corrected by a fixed
rest-pose alignment: the rotation that turns our rest bone (toward the joint's main child) onto
the source's rest bone, so an I-pose source drives our T-pose arms correctly. Joints without a
counterpart keep an identity local rotation, except spine chains, which share the source's single
rotation evenly. The root trajectory is scaled by the ratio of leg lengths, and the clip is shifted
vertically so the soles touch the ground.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, Optional, Sequence

import numpy as np
import torch
from scipy.ndimage import maximum_filter1d, uniform_filter1d

from tennislab.court.geometry import BASELINE_Y
from tennislab.humanoid.skeleton import FOOT_JOINTS, JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS, BodyShape, joint_offsets, rest_positions_from_offsets
from tennislab.kinematics.rotations import (
    axis_angle_to_quat,
    quat_apply,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_slerp,
    quat_standardize,
    quat_to_axis_angle,
)
from tennislab.motion.clip import MotionClip
from tennislab.motion.metrics import sole_points

# Our joint -> the child whose offset defines its bone direction.
BONE_CHILD = {
    "L_Hip": "L_Knee", "R_Hip": "R_Knee", "L_Knee": "L_Ankle", "R_Knee": "R_Ankle",
    "L_Ankle": "L_Toe", "R_Ankle": "R_Toe", "Torso": "Spine", "Spine": "Chest", "Chest": "Neck",
    "Neck": "Head", "L_Thorax": "L_Shoulder", "R_Thorax": "R_Shoulder",
    "L_Shoulder": "L_Elbow", "R_Shoulder": "R_Elbow", "L_Elbow": "L_Wrist", "R_Elbow": "R_Wrist",
    "L_Wrist": "L_Hand", "R_Wrist": "R_Hand",
}
BODY_RADIUS_M = 0.05
"""how far the body surface lies outside a non-foot joint, for keeping rolls and crawls above ground"""
GROUND_BAND_M = 0.02
"""the ground goes under the densest band of this height among the per-frame lowest points"""
DEFAULT_START_XY = (0.0, -BASELINE_Y - 1.0)
"""where imported mocap starts on the court: a metre behind the near baseline's centre mark"""
LIFT_SMOOTHING_S = 0.1
"""frames that still sink into the ground are lifted, eased in and out over this time"""


@dataclasses.dataclass(frozen=True)
class SourceSkeleton:
    """A foreign joint tree, in our axes: names, parent indices (-1 for the root), rest offsets."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    """(J, 3) each joint's rest position in its parent's frame (any unit)"""

    def index(self, name: str) -> int:
        return self.names.index(name)


def tree_forward_kinematics(root_pos: torch.Tensor, rotations: torch.Tensor, offsets: torch.Tensor, parents: Sequence[int]) -> tuple[torch.Tensor, torch.Tensor]:
    """World positions and rotations (..., J, 3/4) of any joint tree (parents before children);
    offsets are (J, 3), or (..., J, 3) where they change per pose."""
    world_rot = [rotations[..., 0, :]]
    world_pos = [root_pos]
    for j in range(1, len(parents)):
        p = parents[j]
        world_pos.append(world_pos[p] + quat_apply(world_rot[p], offsets[..., j, :]))
        world_rot.append(quat_multiply(world_rot[p], rotations[..., j, :]))
    return torch.stack(world_pos, -2), torch.stack(world_rot, -2)


def resample(times: np.ndarray, root: np.ndarray, rotations: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Root positions and local rotations sampled at `times` (K,), resampled to a steady `fps`
    from t = 0 to the last keyframe (linear / slerp between keyframes)."""
    target = np.arange(0.0, times[-1] + 1e-9, 1.0 / fps)
    seg = np.clip(np.searchsorted(times, target, side="right") - 1, 0, len(times) - 2)
    frac = np.clip((target - times[seg]) / (times[seg + 1] - times[seg]), 0.0, 1.0)
    root_out = root[seg] + frac[:, None] * (root[seg + 1] - root[seg])
    q = torch.as_tensor(rotations)
    t = torch.as_tensor(frac)[:, None].expand(len(frac), rotations.shape[1])
    rot_out = quat_slerp(q[seg], q[seg + 1], t).numpy()
    return root_out, rot_out


def _rest_world_positions(offsets: np.ndarray, parents: Sequence[int]) -> np.ndarray:
    pos = np.zeros_like(offsets)
    for j in range(1, len(parents)):
        pos[j] = pos[parents[j]] + offsets[j]
    return pos


def _align(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The smallest rotation (quaternion) turning direction `src` onto direction `dst`."""
    a, b = src / np.linalg.norm(src), dst / np.linalg.norm(dst)
    axis = np.cross(a, b)
    angle = np.arctan2(np.linalg.norm(axis), np.dot(a, b))
    if np.linalg.norm(axis) < 1e-9:
        if np.dot(a, b) > 0:
            return np.array([1.0, 0.0, 0.0, 0.0])
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    axis = axis / np.linalg.norm(axis) * angle
    return axis_angle_to_quat(torch.as_tensor(axis)).numpy()


def _leg_length(rest: np.ndarray, hip: int, ankle: int) -> float:
    return float(np.linalg.norm(rest[ankle] - rest[hip]))


def retarget(
    skeleton: SourceSkeleton,
    root_pos: np.ndarray,
    rotations: np.ndarray,
    joint_map: Mapping[str, str],
    fps: float,
    shape: BodyShape = BodyShape(),
    spine_chains: Sequence[Sequence[str]] = (),
    start_xy: Optional[tuple[float, float]] = None,
    **clip_fields,
) -> MotionClip:
    """A grounded clip of our skeleton playing the source motion.

    root_pos (T, 3) is the position of the source joint mapped to our Pelvis and rotations
    (T, J, 4) the source's local rotations, all in our axes. `joint_map` maps our joint names to source joint names and must include Pelvis and
    both hips and ankles. Each chain in `spine_chains` (ours, parent first) ends at a mapped joint
    whose local rotation is spread evenly over the chain. With `start_xy` the clip is placed on the
    court to start there facing the net (a studio's origin and axes mean nothing on a court).
    Extra keyword arguments go to MotionClip.
    """
    for required in ("Pelvis", "L_Hip", "R_Hip", "L_Ankle", "R_Ankle"):
        if required not in joint_map:
            raise ValueError(f"joint_map needs a source joint for {required}")
    src_rest = _rest_world_positions(np.asarray(skeleton.offsets, dtype=np.float64), skeleton.parents)
    our_offsets = joint_offsets(shape)
    our_rest = rest_positions_from_offsets(our_offsets)
    q_src = quat_normalize(torch.as_tensor(rotations, dtype=torch.float64))
    t = q_src.shape[0]
    offsets_src = torch.as_tensor(skeleton.offsets, dtype=torch.float64)
    _, world_src = tree_forward_kinematics(torch.zeros(t, 3, dtype=torch.float64), q_src, offsets_src, skeleton.parents)

    # World rotation per mapped joint, aligned for rest-pose differences; unmapped joints follow their parent.
    world = [None] * NUM_JOINTS
    for j, name in enumerate(JOINT_NAMES):
        if name not in joint_map:
            world[j] = world[PARENTS[j]]
            continue
        s = skeleton.index(joint_map[name])
        child = BONE_CHILD.get(name)
        align = np.array([1.0, 0.0, 0.0, 0.0])
        if child is not None and child in joint_map:
            ours = our_rest[JOINT_INDEX[child]] - our_rest[j]
            theirs = src_rest[skeleton.index(joint_map[child])] - src_rest[s]
            align = _align(ours, theirs)
        world[j] = quat_multiply(world_src[:, s], torch.as_tensor(align).expand(t, 4))
    world_t = torch.stack(world, dim=1)
    parents = torch.as_tensor([0] + list(PARENTS[1:]))
    local = quat_multiply(quat_conjugate(world_t[:, parents]), world_t)
    local[:, 0] = world_t[:, 0]
    for chain in spine_chains:
        ids = [JOINT_INDEX[n] for n in chain]
        share = quat_to_axis_angle(local[:, ids[-1]]) / len(ids)
        for j in ids:
            local[:, j] = axis_angle_to_quat(share)
    local = quat_standardize(local)

    scale = _leg_length(our_rest, JOINT_INDEX["L_Hip"], JOINT_INDEX["L_Ankle"]) / _leg_length(
        src_rest, skeleton.index(joint_map["L_Hip"]), skeleton.index(joint_map["L_Ankle"])
    )
    root_pos = np.asarray(root_pos, dtype=np.float64) * scale
    clip = MotionClip(fps=fps, root_pos=root_pos, rotations=local.numpy(), shape=shape, **clip_fields)
    if start_xy is not None:
        clip = place_on_court(clip, start_xy)
    return ground(clip)


def place_on_court(clip: MotionClip, start_xy: tuple[float, float], facing_window_s: float = 0.5) -> MotionClip:
    """Move and turn the clip about the vertical so that it starts at `start_xy` facing the net
    (+y). The facing is the mean over the first `facing_window_s` (the pelvis sways in a gait)."""
    head = clip.slice(0, max(1, min(clip.num_frames, round(facing_window_s * clip.fps)))).joint_positions()
    right = (head[:, JOINT_INDEX["R_Hip"]] - head[:, JOINT_INDEX["L_Hip"]]).mean(0)
    forward_angle = np.arctan2(right[0], -right[1])  # up x right = (-right_y, right_x)
    yaw = np.pi / 2 - forward_angle
    c, s = np.cos(yaw), np.sin(yaw)
    turn = np.array([[c, -s], [s, c]])
    root = clip.root_pos.copy()
    root[:, :2] = (root[:, :2] - root[0, :2]) @ turn.T + np.asarray(start_xy)
    rotations = clip.rotations.copy()
    q_yaw = torch.tensor([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], dtype=torch.float64)
    rotations[:, 0] = quat_multiply(q_yaw.expand(clip.num_frames, 4), torch.as_tensor(rotations[:, 0])).numpy()
    return dataclasses.replace(clip, root_pos=root, rotations=rotations)


def lowest_body_height(clip: MotionClip) -> np.ndarray:
    """(T,) height of the lowest body point per frame: the soles, or a joint less the body radius."""
    pos = clip.joint_positions()
    soles = sole_points(pos, clip.shape)[..., 2].min(-1)
    body = np.delete(pos[..., 2], FOOT_JOINTS, axis=-1).min(-1) - BODY_RADIUS_M
    return np.minimum(soles, body)


def ground_level(lowest: np.ndarray, band: float = GROUND_BAND_M) -> float:
    """The height the ground should have under per-frame lowest points (T,): the bottom of the band
    holding the most frames. Stance phases cluster there; a heel strike dipping below it or flight
    phases above it do not move it (unlike the minimum or a percentile)."""
    v = np.sort(lowest)
    counts = np.searchsorted(v, v + band, side="right") - np.arange(len(v))
    return float(v[np.argmax(counts)])


def ground(clip: MotionClip) -> MotionClip:
    """Shift the clip vertically onto the ground (see ground_level), then lift the frames that
    still sink into it, smoothly (a max filter then a box filter of the same width never lifts less
    than needed)."""
    lowest = lowest_body_height(clip)
    shift = -ground_level(lowest)
    sink = np.maximum(0.0, -(lowest + shift))
    width = 2 * max(1, round(LIFT_SMOOTHING_S * clip.fps)) + 1
    lift = uniform_filter1d(maximum_filter1d(sink, width, mode="nearest"), width, mode="nearest")
    root = clip.root_pos.copy()
    root[:, 2] += shift + lift
    return dataclasses.replace(clip, root_pos=root)
