"""Batched forward kinematics of the 24-joint skeleton, in torch, matching MuJoCo's xpos/xquat.

Conventions are those of tennislab.humanoid.skeleton: `rotations[..., j]` is joint j's local
rotation relative to its parent (joint 0: the pelvis in the court frame), and
R_world[j] = R_world[parent] R_local[j], p_world[j] = p_world[parent] + R_world[parent] offsets[j].
A built humanoid (tennislab.humanoid.builder) has its body frames on these joint frames, so
`positions` and `world_rotations` equal MuJoCo's `xpos` and `xquat` of the 24 bodies.
"""

from __future__ import annotations

import numpy as np
import torch

from tennislab.humanoid.skeleton import NUM_JOINTS, PARENTS
from tennislab.kinematics.rotations import (
    euler_xyz_to_quat,
    quat_apply,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_axis_angle,
    quat_to_euler_xyz,
)

Tensor = torch.Tensor


def _depth_levels() -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
    """The skeleton's joints by depth (level 0: the pelvis), each joint's parent as an index into
    the level above, and the permutation back from level order to joint order."""
    depth = [0] * NUM_JOINTS
    for j in range(1, NUM_JOINTS):
        depth[j] = depth[PARENTS[j]] + 1
    levels = [[j for j in range(NUM_JOINTS) if depth[j] == d] for d in range(max(depth) + 1)]
    parent_in_level_above = [torch.tensor([levels[d - 1].index(PARENTS[j]) for j in levels[d]]) for d in range(1, len(levels))]
    order = [j for level in levels for j in level]
    return parent_in_level_above, torch.tensor([order.index(j) for j in range(NUM_JOINTS)]), torch.tensor(order)


_PARENT_ABOVE, _TO_JOINT_ORDER, _LEVEL_ORDER = _depth_levels()
_LEVEL_SIZES = [len(p) for p in _PARENT_ABOVE]


def forward_kinematics(
    root_pos: Tensor, rotations: Tensor, offsets: Tensor | np.ndarray
) -> tuple[Tensor, Tensor]:
    """World joint positions (...,24,3) and world rotations (...,24,4) of a batch of poses.

    root_pos (...,3): pelvis joint position; rotations (...,24,4): local (w,x,y,z) quaternions,
    normalised here; offsets (24,3): tennislab.humanoid.skeleton.joint_offsets(shape), or
    (...,24,3) for per-sample shapes. The loop runs over the skeleton's 8 depth levels below the
    pelvis, each a batched step for all its joints (the same arithmetic per joint as a joint-by-joint chain),
    never over the batch: on the small batches of play, op overhead is what FK costs.
    """
    if rotations.shape[-2:] != (NUM_JOINTS, 4) or root_pos.shape[-1] != 3:
        raise ValueError(f"expected root_pos (...,3) and rotations (...,{NUM_JOINTS},4), got {tuple(root_pos.shape)} and {tuple(rotations.shape)}")
    offsets = torch.as_tensor(offsets, dtype=root_pos.dtype, device=root_pos.device)
    rotations = quat_normalize(rotations)
    local_rot = rotations.index_select(-2, _LEVEL_ORDER.to(rotations.device)).split([1] + _LEVEL_SIZES, dim=-2)
    local_off = offsets.index_select(-2, _LEVEL_ORDER.to(offsets.device)).split([1] + _LEVEL_SIZES, dim=-2)
    world_rot, world_pos = [local_rot[0]], [root_pos[..., None, :]]
    for d, parent in enumerate(_PARENT_ABOVE, start=1):
        parent = parent.to(rotations.device)
        parent_rot = world_rot[-1].index_select(-2, parent)
        world_pos.append(world_pos[-1].index_select(-2, parent) + quat_apply(parent_rot, local_off[d]))
        world_rot.append(quat_multiply(parent_rot, local_rot[d]))
    back = _TO_JOINT_ORDER.to(rotations.device)
    return torch.cat(world_pos, dim=-2).index_select(-2, back), torch.cat(world_rot, dim=-2).index_select(-2, back)


def joint_angles_to_rotations(root_quat: Tensor, angles: Tensor) -> Tensor:
    """Local rotations (...,24,4) from the root orientation (...,4) and hinge angles (...,23,3).

    angles[..., j - 1] are joint j's three hinge angles (x, y, z), as in MuJoCo's qpos.
    """
    return torch.cat([quat_normalize(root_quat)[..., None, :], euler_xyz_to_quat(angles)], dim=-2)


def rotations_to_joint_angles(rotations: Tensor) -> tuple[Tensor, Tensor]:
    """Inverse of joint_angles_to_rotations: (root quaternion (...,4), hinge angles (...,23,3)).

    Any rotation is reachable by three hinges; the angles are in (-pi, pi] x [-pi/2, pi/2] x (-pi, pi]
    (joint limits are not applied here).
    """
    return quat_normalize(rotations[..., 0, :]), quat_to_euler_xyz(rotations[..., 1:, :])


def linear_velocity(positions: Tensor, fps: float) -> Tensor:
    """Velocities of positions sampled at `fps` along dim -3 (time), e.g. (...,T,24,3).

    Central differences inside, one-sided at both ends (like numpy.gradient); needs T >= 2.
    """
    return _time_derivative(positions, fps, lambda later, earlier: later - earlier)


def angular_velocity(world_rotations: Tensor, fps: float) -> Tensor:
    """World-frame angular velocities (...,T,J,3) of world rotations (...,T,J,4) sampled at `fps`.

    Same stencil as linear_velocity, on the rotation between the neighbouring frames.
    """
    return _time_derivative(world_rotations, fps, lambda later, earlier: quat_to_axis_angle(quat_multiply(later, quat_conjugate(earlier))))


def pose_velocities(root_pos: Tensor, rotations: Tensor, fps: float) -> tuple[Tensor, Tensor, Tensor]:
    """MuJoCo's qvel terms of a motion sampled at `fps`, e.g. to start a simulation from a clip.

    root_pos (...,T,3), rotations (...,T,24,4) -> (root linear velocity (...,T,3), world frame;
    root angular velocity (...,T,3), pelvis frame; hinge rates (...,T,23,3), in qvel's order).
    Interior frames equal mujoco.mj_differentiatePos between frames t-1 and t+1 over 2/fps. Hinge
    rates differentiate the three-hinge angles, wrapped across +-pi; near gimbal lock (middle
    hinge at +-pi/2) the angles, and so their rates, are ill-defined.
    """
    linear = linear_velocity(root_pos[..., None, :], fps)[..., 0, :]
    root = quat_normalize(rotations[..., :1, :])
    local = _time_derivative(root, fps, lambda later, earlier: quat_to_axis_angle(quat_multiply(quat_conjugate(earlier), later)))
    _, angles = rotations_to_joint_angles(rotations)
    rates = _time_derivative(angles, fps, lambda later, earlier: torch.remainder(later - earlier + torch.pi, 2 * torch.pi) - torch.pi)
    return linear, local[..., 0, :], rates


def _time_derivative(x: Tensor, fps: float, difference) -> Tensor:
    """Rate of change along dim -3 of (...,T,J,C): `difference(later, earlier)` over the time between."""
    if x.dim() < 3 or x.shape[-3] < 2:
        raise ValueError(f"expected (...,T,J,C) with T >= 2 frames, got {tuple(x.shape)}")
    inner = difference(x[..., 2:, :, :], x[..., :-2, :, :]) * (0.5 * fps)
    first = difference(x[..., 1:2, :, :], x[..., :1, :, :]) * fps
    last = difference(x[..., -1:, :, :], x[..., -2:-1, :, :]) * fps
    return torch.cat([first, inner, last], dim=-3)
