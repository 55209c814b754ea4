"""What the imitation policy sees and how its action drives one player: shared by the training
environment (tennislab.imitation.env) and the low-level tracker the high-level controller calls
(tennislab.imitation.tracker), so that both build bit-identical observations and controls.

- BodyState: one player's simulated state read from qpos/qvel, with its world joint positions and
  rotations (forward kinematics on the simulated body) and body velocities. Velocities are the
  difference to the pose one control step back along the current qvel (so they depend on the
  state alone: no history to keep, the same after a reset as in the middle of an episode).
- TargetFrame: the reference frame to reach at the next control step.
- observation(state, target): the policy input, in the root's heading frame.
- PlayerControl: action -> MuJoCo ctrl. 69 PD offsets on the target's joint angles (clamped to the
  current angle +- pi/2, facts.md) and 6 residual root force/torque values in the heading frame.
  The residual is given in body-weight units (a unit action is `force_unit_mg` m g newtons and
  `torque_unit_mgm` m g newton-metres), so that the policy can hold the body up and balance it
  from its first iterations; the humanoid's actuator gear (residual_force_scale) only converts
  those newtons into ctrl values.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from tennislab.errors import UserError
from tennislab.humanoid.builder import NUM_HINGES, HumanoidConfig, HumanoidLayout
from tennislab.humanoid.skeleton import NUM_JOINTS, joint_offsets
from tennislab.kinematics.fk import forward_kinematics, joint_angles_to_rotations, rotations_to_joint_angles
from tennislab.kinematics.rotations import (
    axis_angle_to_quat,
    quat_apply,
    quat_conjugate,
    quat_multiply,
    quat_to_6d,
    quat_to_axis_angle,
)

NUM_RESIDUAL = 6
GRAVITY = 9.81


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Angles mapped into [-pi, pi): a hinge that wound past a half turn looks like the same rotation."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def heading_inverse(root_quat: torch.Tensor) -> torch.Tensor:
    """Quaternions (N, 4) taking world vectors into the heading frame (yaw only; facing +y = identity)."""
    forward = quat_apply(root_quat, root_quat.new_tensor([0.0, 1.0, 0.0]).expand_as(root_quat[:, 1:]))
    yaw = torch.atan2(-forward[:, 0], forward[:, 1])
    zero = torch.zeros_like(yaw)
    return torch.stack([torch.cos(-0.5 * yaw), zero, zero, torch.sin(-0.5 * yaw)], dim=-1)


def _pose(root_pos: torch.Tensor, root_quat: torch.Tensor, angles: torch.Tensor, offsets: torch.Tensor):
    local_rot = joint_angles_to_rotations(root_quat, angles.view(-1, NUM_JOINTS - 1, 3))
    body_pos, body_rot = forward_kinematics(root_pos, local_rot, offsets)
    return local_rot, body_pos, body_rot


@dataclasses.dataclass
class BodyState:
    """One player's state, float32, one row per world."""

    root_pos: torch.Tensor  # (N, 3)
    root_quat: torch.Tensor  # (N, 4)
    angles: torch.Tensor  # (N, 69) hinge angles, qpos order
    root_linvel: torch.Tensor  # (N, 3) world frame
    hinge_vel: torch.Tensor  # (N, 69)
    local_rot: torch.Tensor  # (N, 24, 4)
    body_pos: torch.Tensor  # (N, 24, 3) world joint positions
    body_rot: torch.Tensor  # (N, 24, 4) world joint rotations
    body_linvel: torch.Tensor  # (N, 24, 3)
    body_angvel: torch.Tensor  # (N, 24, 3)

    @classmethod
    def read(cls, layout: HumanoidLayout, qpos: np.ndarray, qvel: np.ndarray, offsets: torch.Tensor, dt: float) -> "BodyState":
        """The player of `layout` in rows qpos (N, nq), qvel (N, nv); velocities over `dt` seconds."""
        root_pos, root_quat, angles = (torch.as_tensor(x, dtype=torch.float32) for x in layout.get_pose(qpos))
        adr = layout.root_dof_adr
        linvel = torch.as_tensor(qvel[:, adr : adr + 3], dtype=torch.float32)
        angvel = torch.as_tensor(qvel[:, adr + 3 : adr + 6], dtype=torch.float32)  # pelvis frame
        hinge_vel = torch.as_tensor(qvel[:, layout.hinge_dof_adr], dtype=torch.float32)
        local_rot, body_pos, body_rot = _pose(root_pos, root_quat, angles, offsets)
        back_quat = quat_multiply(root_quat, axis_angle_to_quat(-dt * angvel))
        _, back_pos, back_rot = _pose(root_pos - dt * linvel, back_quat, angles - dt * hinge_vel, offsets)
        return cls(
            root_pos=root_pos, root_quat=root_quat, angles=angles, root_linvel=linvel, hinge_vel=hinge_vel,
            local_rot=local_rot, body_pos=body_pos, body_rot=body_rot,
            body_linvel=(body_pos - back_pos) / dt,
            body_angvel=quat_to_axis_angle(quat_multiply(body_rot, quat_conjugate(back_rot))) / dt,
        )


@dataclasses.dataclass
class TargetFrame:
    """The reference frame the player should reach at the next control step."""

    body_pos: torch.Tensor  # (N, 24, 3); [:, 0] is the root position
    body_rot: torch.Tensor  # (N, 24, 4)
    hinge: torch.Tensor  # (N, 69) three-hinge angles of the local rotations

    @classmethod
    def from_pose(cls, root_pos: torch.Tensor, local_rot: torch.Tensor, offsets: torch.Tensor) -> "TargetFrame":
        """From a root position (N, 3) and local joint rotations (N, 24, 4) (joint 0: the pelvis in the world)."""
        root_pos = torch.as_tensor(root_pos, dtype=torch.float32)
        local_rot = torch.as_tensor(local_rot, dtype=torch.float32)
        if root_pos.dim() != 2 or root_pos.shape[1] != 3 or local_rot.shape != (root_pos.shape[0], NUM_JOINTS, 4):
            raise UserError(f"target root position must be (N, 3) and local rotations (N, {NUM_JOINTS}, 4); got {tuple(root_pos.shape)} and {tuple(local_rot.shape)}")
        body_pos, body_rot = forward_kinematics(root_pos, local_rot, offsets)
        _, angles = rotations_to_joint_angles(local_rot)
        return cls(body_pos=body_pos, body_rot=body_rot, hinge=angles.reshape(-1, NUM_HINGES))


def observation(state: BodyState, target: TargetFrame) -> torch.Tensor:
    """(N, D) policy input: our state and the target frame in our heading frame.

    Ours: root height, body positions relative to the root, 6D rotations, linear and angular
    velocities, joint angles and velocities. Target: root height, xy offset and heading, joint
    angles and their difference to ours, body positions (relative to our root and to our bodies)
    and 6D rotations."""
    inv = heading_inverse(state.root_quat)
    inv_b = inv[:, None, :].expand(-1, NUM_JOINTS, -1)
    root = state.root_pos[:, None, :]
    target_root = target.body_pos[:, 0]
    target_heading = quat_multiply(inv, quat_conjugate(heading_inverse(target.body_rot[:, 0])))
    parts = [
        state.root_pos[:, 2:3],
        quat_apply(inv_b, state.body_pos - root).flatten(1),
        quat_to_6d(quat_multiply(inv_b, state.body_rot)).flatten(1),
        quat_apply(inv_b, state.body_linvel).flatten(1),
        quat_apply(inv_b, state.body_angvel).flatten(1),
        wrap_angle(state.angles),
        state.hinge_vel,
        target_root[:, 2:3],
        quat_apply(inv, target_root - state.root_pos)[:, :2],
        torch.stack([target_heading[:, 0], target_heading[:, 3]], dim=-1),
        wrap_angle(target.hinge),
        wrap_angle(target.hinge - state.angles),
        quat_apply(inv_b, target.body_pos - root).flatten(1),
        quat_apply(inv_b, target.body_pos - state.body_pos).flatten(1),
        quat_to_6d(quat_multiply(inv_b, target.body_rot)).flatten(1),
    ]
    return torch.nan_to_num(torch.cat(parts, dim=-1), nan=0.0, posinf=0.0, neginf=0.0)


class PlayerControl:
    """Turns one player's policy actions into its columns of BatchedSim ctrl, batched over worlds."""

    def __init__(
        self, layout: HumanoidLayout, humanoid: HumanoidConfig, fps: float, action_clip: float = 3.0,
        residual: bool = True, force_unit_mg: float = 1.0, torque_unit_mgm: float = 0.5,
    ) -> None:
        if residual and len(layout.residual_actuator_ids) != NUM_RESIDUAL:
            raise UserError(f"player {layout.prefix or '(unprefixed)'} has no residual root actuators: build it with residual_root_force=True")
        if action_clip <= 0 or force_unit_mg < 0 or torque_unit_mgm < 0:
            raise UserError("action_clip must be positive and the residual units non-negative")
        self.layout = layout
        self.dt = 1.0 / fps
        self.action_clip = action_clip
        self.residual = residual
        self.num_actions = NUM_HINGES + (NUM_RESIDUAL if residual else 0)
        self.offsets = torch.as_tensor(joint_offsets(humanoid.shape)).float()
        weight = humanoid.shape.mass_kg * GRAVITY
        # ctrl values per unit action: newtons (newton-metres) over the actuators' gear
        self.force_gain = force_unit_mg * weight / humanoid.residual_force_scale
        self.torque_gain = torque_unit_mgm * weight / humanoid.residual_force_scale

    def read(self, qpos: np.ndarray, qvel: np.ndarray) -> BodyState:
        return BodyState.read(self.layout, qpos, qvel, self.offsets, self.dt)

    def pd_targets(self, state: BodyState, target_hinge: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
        """Target angle + offset, taken as the turn nearest our angle, within our angle +- pi/2."""
        wanted = state.angles + wrap_angle(target_hinge - state.angles) + offsets
        return torch.clamp(wanted, state.angles - math.pi / 2, state.angles + math.pi / 2)

    def lead(self, state: BodyState, target_hinge: torch.Tensor, plain_hinge: torch.Tensor, gain: float, ctrl: np.ndarray) -> None:
        """Move the PD targets in `ctrl` `gain` times as far as the target's hinges moved from
        `plain_hinge` (N, 69) instead of once, within our angle +- pi/2: a change given to the
        target for this step alone (the face aim's racket turn) is reached within the step, where
        the overdamped PD joints (kd / kp = 0.1 s) would cover only about a third of it."""
        ids = self.layout.pd_actuator_ids
        wanted = torch.as_tensor(ctrl[:, ids], dtype=torch.float32) + (gain - 1.0) * wrap_angle(target_hinge - plain_hinge)
        ctrl[:, ids] = torch.clamp(wanted, state.angles - math.pi / 2, state.angles + math.pi / 2).numpy()

    def residual_controls(self, root_quat: torch.Tensor, residual: torch.Tensor, scale: float) -> torch.Tensor:
        """Heading-frame force and torque actions -> ctrl of (world force, pelvis-frame torque)."""
        heading = quat_conjugate(heading_inverse(root_quat))
        force = quat_apply(heading, residual[:, :3]) * self.force_gain
        torque = quat_apply(quat_conjugate(root_quat), quat_apply(heading, residual[:, 3:])) * self.torque_gain
        return torch.cat([force, torque], dim=-1) * scale

    def apply(self, state: BodyState, target: TargetFrame, actions: torch.Tensor, residual_scale: float, ctrl: np.ndarray) -> torch.Tensor:
        """Write this player's ctrl columns for `actions` (N, num_actions) into `ctrl` (N, nu);
        returns the PD target angles (for the power penalty)."""
        if actions.shape != (state.angles.shape[0], self.num_actions):
            raise UserError(f"actions must have shape ({state.angles.shape[0]}, {self.num_actions}), got {tuple(actions.shape)}")
        actions = actions.detach().float().clamp(-self.action_clip, self.action_clip)
        target_angles = self.pd_targets(state, target.hinge, actions[:, :NUM_HINGES])
        ctrl[:, self.layout.pd_actuator_ids] = target_angles.numpy()
        if self.residual:
            ctrl[:, self.layout.residual_actuator_ids] = self.residual_controls(state.root_quat, actions[:, NUM_HINGES:], residual_scale).numpy()
        return target_angles
