"""The imitation environment (paper section 5): a batch of simulated players tracking reference motion.

One control step (30 Hz) = one reference frame. Per step, batched over all environments in torch:
- action (75): 69 PD offsets, target = reference angle of the next frame + offset, clamped to the
  current angle +- pi/2 (facts.md), and 6 residual root force/torque values in the heading frame,
  times `residual_scale` (annealable to zero), turned into the actuators' frames (force: world,
  torque: pelvis) and geared by the humanoid's residual_force_scale (31.85);
- observation (in the root's heading frame): root height, body positions, 6D rotations, linear and
  angular velocities, joint angles and velocities, and the next target frame (root height,
  rotation, xy and heading; joint angles and their difference to ours; body positions, their
  difference to ours, and rotations);
- reward, paper eq. 2-7 with the coded weights of facts.md: rotation, joint velocity, position and
  body rotation terms, the 2D keypoint term on frames with keypoints and a camera, and the power
  penalty (fine-tuning); the tracking terms are normalised by their active weights, so a character
  that matches its reference exactly earns 1;
- early termination when the mean joint position error exceeds `termination_distance_m`;
- resets to a segment's first frame or to random frames (reference-state initialisation).

Body velocities are the backward difference over the last control step (for the simulation and,
after a reset, from the reference's previous frame), so the policy sees one consistent definition.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import torch

from tennislab.errors import UserError
from tennislab.humanoid.builder import NUM_HINGES, HumanoidConfig, pd_gains
from tennislab.humanoid.skeleton import NUM_JOINTS, joint_offsets
from tennislab.imitation.reference import ReferenceBank
from tennislab.kinematics.fk import forward_kinematics, joint_angles_to_rotations
from tennislab.kinematics.rotations import (
    quat_apply,
    quat_conjugate,
    quat_geodesic,
    quat_multiply,
    quat_to_6d,
    quat_to_axis_angle,
)
from tennislab.sim.core import SimConfig
from tennislab.sim.world import make_sim, standing_qpos
from tennislab.video.ik import MAPPED_JOINTS

NUM_RESIDUAL = 6


@dataclasses.dataclass
class RewardConfig:
    """Weights w and scales alpha of r = sum w exp(-alpha d^2) (d^2: mean over joints) - power."""

    rotation_weight: float = 0.6
    rotation_scale: float = 60.0
    """local joint rotation error, radians"""
    velocity_weight: float = 0.1
    velocity_scale: float = 0.2
    """joint angular velocity error, rad/s"""
    position_weight: float = 0.2
    position_scale: float = 100.0
    """world joint position error, metres"""
    body_rotation_weight: float = 0.1
    body_rotation_scale: float = 40.0
    """world body rotation error, radians"""
    keypoint_weight: float = 0.1
    """2D reprojection term, only on frames with keypoints and a camera"""
    keypoint_scale: float = 1.0
    keypoint_unit_px: float = 50.0
    """the reprojection error is measured in units of this many pixels"""
    min_keypoint_confidence: float = 0.3
    power_weight: float = 0.0
    """coefficient of sum_j (qdot_j tau_j)^2 (W^2); 0 in pre-training, positive when fine-tuning"""


@dataclasses.dataclass
class ImitationEnvConfig:
    num_envs: int = 256
    physics_hz: int = 120
    nthread: int | None = None
    """simulation threads; None = all cores"""
    max_episode_frames: int = 300
    """episode cap (10 s at 30 Hz); a segment's end also ends an episode (a time-out, not a fall)"""
    first_frame_prob: float = 0.1
    """share of resets to a segment's first frame; the rest start at random frames"""
    termination_distance_m: float = 0.5
    """end an episode when the mean joint position error exceeds this"""
    action_clip: float = 3.0
    """clamp every action component to +- this (radians for PD offsets, gear units for residuals)"""
    residual: bool = True
    """residual root force and torque actions (6 more)"""
    residual_scale: float = 1.0
    """multiplies the residual actions; anneal toward 0 to wean the policy off them"""
    reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.num_envs < 1 or self.max_episode_frames < 1:
            raise UserError("num_envs and max_episode_frames must be positive")
        if not 0.0 <= self.first_frame_prob <= 1.0:
            raise UserError(f"first_frame_prob must lie in [0, 1], got {self.first_frame_prob}")
        if self.termination_distance_m <= 0:
            raise UserError("termination_distance_m must be positive")


def heading_inverse(root_quat: torch.Tensor) -> torch.Tensor:
    """Quaternions (N, 4) taking world vectors into the heading frame (yaw only; facing +y = identity)."""
    forward = quat_apply(root_quat, root_quat.new_tensor([0.0, 1.0, 0.0]).expand_as(root_quat[:, 1:]))
    yaw = torch.atan2(-forward[:, 0], forward[:, 1])
    zero = torch.zeros_like(yaw)
    return torch.stack([torch.cos(-0.5 * yaw), zero, zero, torch.sin(-0.5 * yaw)], dim=-1)


class ImitationEnv:
    """N players tracking frames of a ReferenceBank; torch tensors in, torch tensors out (CPU)."""

    def __init__(self, bank: ReferenceBank, cfg: ImitationEnvConfig, humanoid: HumanoidConfig | None = None) -> None:
        if abs(bank.fps - round(bank.fps)) > 1e-6 or cfg.physics_hz % round(bank.fps):
            raise UserError(f"the reference's {bank.fps} fps must divide the physics rate {cfg.physics_hz} Hz")
        humanoid = humanoid or HumanoidConfig()
        humanoid = dataclasses.replace(humanoid, shape=bank.shape, residual_root_force=cfg.residual, racket_sensors=False)
        self.cfg = cfg
        self.bank = bank
        self.num_envs = cfg.num_envs
        self.num_actions = NUM_HINGES + (NUM_RESIDUAL if cfg.residual else 0)
        self.max_episode_length = cfg.max_episode_frames
        self.residual_scale = cfg.residual_scale
        self.auto_reset = True
        """False: done environments keep their state until reset_to (used to replay whole clips)"""
        sim_cfg = SimConfig(num_worlds=cfg.num_envs, physics_hz=cfg.physics_hz, control_hz=round(bank.fps), nthread=cfg.nthread)
        self.sim, (self.layout,) = make_sim([humanoid], sim_cfg)
        self.sim_seconds = 0.0
        """wall time spent inside the physics rollout (for the benchmark)"""
        self._qpos0 = standing_qpos(self.sim.model)
        kp, kd = pd_gains(humanoid)
        self._kp, self._kd = torch.as_tensor(kp).float(), torch.as_tensor(kd).float()
        self._offsets = torch.as_tensor(joint_offsets(bank.shape)).float()
        self._keypoint_joints = torch.as_tensor(MAPPED_JOINTS)
        self._has_keypoints = bank.has_keypoints
        self._generator = torch.Generator().manual_seed(cfg.seed)
        n = cfg.num_envs
        self.frame = torch.zeros(n, dtype=torch.long)
        self.segment_last = torch.zeros(n, dtype=torch.long)
        self.episode_length_buf = torch.zeros(n, dtype=torch.long)
        self._prev_pos = torch.zeros(n, NUM_JOINTS, 3)
        self._prev_rot = torch.zeros(n, NUM_JOINTS, 4)
        self.reset_to(bank.sample_starts(n, cfg.first_frame_prob, self._generator))
        self.num_obs = int(self.observe().shape[1])

    # -- episode control ------------------------------------------------------------------------

    def reset_to(self, frames: torch.Tensor, envs: torch.Tensor | None = None) -> None:
        """Put environments `envs` (all if None) at reference frames `frames` (global indices)."""
        envs = torch.arange(self.num_envs) if envs is None else envs
        if len(envs) == 0:
            return
        bank, lay = self.bank, self.layout
        frames = frames.long()
        self.frame[envs] = frames
        self.segment_last[envs] = bank.segment_end(frames)
        self.episode_length_buf[envs] = 0
        qpos = np.tile(self._qpos0, (len(envs), 1))
        lay.set_pose(qpos, bank.root_pos[frames].numpy(), bank.local_rot[frames, 0].numpy(), bank.hinge[frames].numpy())
        qvel = np.zeros((len(envs), self.sim.model.nv))
        qvel[:, lay.root_dof_adr : lay.root_dof_adr + 3] = bank.root_linvel[frames].numpy()
        qvel[:, lay.root_dof_adr + 3 : lay.root_dof_adr + 6] = bank.root_angvel[frames].numpy()
        qvel[:, lay.hinge_dof_adr] = bank.hinge_rate[frames].numpy()
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[envs.numpy()] = True
        order = np.argsort(envs.numpy())  # sim.reset takes rows in world order
        self.sim.reset(mask, qpos[order], qvel[order])
        self._read_state()
        previous = torch.maximum(frames - 1, bank.segment_first(frames))
        self._prev_pos[envs] = bank.body_pos[previous]
        self._prev_rot[envs] = bank.body_rot[previous]

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        """Advance one control step: (obs, reward, terminated, truncated, info); done envs reset."""
        actions = actions.detach().float().clamp(-self.cfg.action_clip, self.cfg.action_clip)
        target = self._pd_targets(actions[:, :NUM_HINGES])
        ctrl = np.zeros((self.num_envs, self.sim.model.nu))
        ctrl[:, self.layout.pd_actuator_ids] = target.numpy()
        if self.cfg.residual:
            ctrl[:, self.layout.residual_actuator_ids] = self._residual_controls(actions[:, NUM_HINGES:]).numpy()
        started = time.perf_counter()
        step_info = self.sim.step(ctrl)
        self.sim_seconds += time.perf_counter() - started
        self._prev_pos, self._prev_rot = self.body_pos, self.body_rot
        self.frame = torch.minimum(self.frame + 1, self.segment_last)
        self.episode_length_buf += 1
        self._read_state()
        reward, terms = self._reward(target)
        error = self.position_error()
        unstable = torch.as_tensor(step_info.unstable)
        terminated = (error > self.cfg.termination_distance_m) | unstable | ~torch.isfinite(reward)
        reward = torch.nan_to_num(reward, nan=0.0, posinf=0.0, neginf=0.0)
        truncated = ~terminated & ((self.frame >= self.segment_last) | (self.episode_length_buf >= self.max_episode_length))
        info = {"terms": terms, "mpjpe_m": error, "unstable": unstable}
        done = (terminated | truncated).nonzero()[:, 0]
        if self.auto_reset and len(done):
            self.reset_to(self.bank.sample_starts(len(done), self.cfg.first_frame_prob, self._generator), done)
        return self.observe(), reward, terminated, truncated, info

    # -- physics --------------------------------------------------------------------------------

    def _pd_targets(self, offsets: torch.Tensor) -> torch.Tensor:
        reference = self.bank.hinge[torch.minimum(self.frame + 1, self.segment_last)]
        return torch.clamp(reference + offsets, self.angles - math.pi / 2, self.angles + math.pi / 2)

    def _residual_controls(self, residual: torch.Tensor) -> torch.Tensor:
        """Heading-frame force and torque -> (world force, pelvis-frame torque), in gear units."""
        heading = quat_conjugate(heading_inverse(self.root_quat))
        force = quat_apply(heading, residual[:, :3])
        torque = quat_apply(quat_conjugate(self.root_quat), quat_apply(heading, residual[:, 3:]))
        return torch.cat([force, torque], dim=-1) * self.residual_scale

    def _read_state(self) -> None:
        state = self.sim.get_state()
        root_pos, root_quat, angles = self.layout.get_pose(state.qpos)
        adr = self.layout.root_dof_adr
        self.root_pos = torch.as_tensor(root_pos, dtype=torch.float32)
        self.root_quat = torch.as_tensor(root_quat, dtype=torch.float32)
        self.angles = torch.as_tensor(angles, dtype=torch.float32)
        self.root_linvel = torch.as_tensor(state.qvel[:, adr : adr + 3], dtype=torch.float32)
        self.hinge_vel = torch.as_tensor(state.qvel[:, self.layout.hinge_dof_adr], dtype=torch.float32)
        self.local_rot = joint_angles_to_rotations(self.root_quat, self.angles.view(-1, NUM_JOINTS - 1, 3))
        self.body_pos, self.body_rot = forward_kinematics(self.root_pos, self.local_rot, self._offsets)

    # -- reward and observation -----------------------------------------------------------------

    def position_error(self) -> torch.Tensor:
        """(N,) mean joint position error (m) against the current reference frame (MPJPE)."""
        return (self.body_pos - self.bank.body_pos[self.frame]).norm(dim=-1).mean(dim=-1)

    def _reward(self, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        rc, bank, f = self.cfg.reward, self.bank, self.frame
        rot = quat_geodesic(self.local_rot, bank.local_rot[f]).square().mean(-1)
        vel = (self.hinge_vel - bank.hinge_rate[f]).view(-1, NUM_JOINTS - 1, 3).square().sum(-1).mean(-1)
        pos = (self.body_pos - bank.body_pos[f]).square().sum(-1).mean(-1)
        body_rot = quat_geodesic(self.body_rot, bank.body_rot[f]).square().mean(-1)
        terms = {
            "rotation": torch.exp(-rc.rotation_scale * rot),
            "velocity": torch.exp(-rc.velocity_scale * vel),
            "position": torch.exp(-rc.position_scale * pos),
            "body_rotation": torch.exp(-rc.body_rotation_scale * body_rot),
        }
        tracking = (
            rc.rotation_weight * terms["rotation"] + rc.velocity_weight * terms["velocity"]
            + rc.position_weight * terms["position"] + rc.body_rotation_weight * terms["body_rotation"]
        )
        weight = torch.full_like(tracking, rc.rotation_weight + rc.velocity_weight + rc.position_weight + rc.body_rotation_weight)
        with_kp = self._has_keypoints[f]
        if rc.keypoint_weight > 0 and bool(with_kp.any()):
            terms["keypoint"] = torch.where(with_kp, self._keypoint_reward(f), torch.zeros_like(tracking))
            tracking = tracking + rc.keypoint_weight * terms["keypoint"]
            weight = weight + rc.keypoint_weight * with_kp.float()
        reward = tracking / weight
        if rc.power_weight > 0:
            torque = self._kp * (target - self.angles) - self._kd * self.hinge_vel
            terms["power"] = (self.hinge_vel * torque).square().sum(-1)
            reward = reward - rc.power_weight * terms["power"]
        return reward, terms

    def _keypoint_reward(self, frames: torch.Tensor) -> torch.Tensor:
        rc = self.cfg.reward
        camera = torch.nan_to_num(self.bank.camera[frames])
        points = self.body_pos[:, self._keypoint_joints]
        homogeneous = torch.cat([points, torch.ones_like(points[..., :1])], dim=-1)
        image = torch.einsum("nij,nkj->nki", camera, homogeneous)
        pixels = image[..., :2] / image[..., 2:].clamp_min(1e-6)
        keypoints = self.bank.keypoints[frames]
        seen = torch.isfinite(keypoints).all(-1) & (torch.nan_to_num(keypoints[..., 2]) >= rc.min_keypoint_confidence)
        error = ((pixels - torch.nan_to_num(keypoints[..., :2])) / rc.keypoint_unit_px).square().sum(-1)
        mean = (error * seen).sum(-1) / seen.sum(-1).clamp_min(1)
        return torch.exp(-rc.keypoint_scale * mean)

    def observe(self) -> torch.Tensor:
        """(N, num_obs) observation of the current state and the next target frame."""
        bank, fps = self.bank, self.bank.fps
        nxt = torch.minimum(self.frame + 1, self.segment_last)
        inv = heading_inverse(self.root_quat)
        inv_b = inv[:, None, :].expand(-1, NUM_JOINTS, -1)
        root = self.root_pos[:, None, :]
        lin_vel = (self.body_pos - self._prev_pos) * fps
        ang_vel = quat_to_axis_angle(quat_multiply(self.body_rot, quat_conjugate(self._prev_rot))) * fps
        target_pos = bank.body_pos[nxt]
        target_rot = bank.body_rot[nxt]
        target_heading = quat_multiply(inv, quat_conjugate(heading_inverse(target_rot[:, 0])))
        parts = [
            self.root_pos[:, 2:3],
            quat_apply(inv_b, self.body_pos - root).flatten(1),
            quat_to_6d(quat_multiply(inv_b, self.body_rot)).flatten(1),
            quat_apply(inv_b, lin_vel).flatten(1),
            quat_apply(inv_b, ang_vel).flatten(1),
            self.angles,
            self.hinge_vel,
            target_pos[:, 0, 2:3],
            quat_apply(inv, target_pos[:, 0] - self.root_pos)[:, :2],
            torch.stack([target_heading[:, 0], target_heading[:, 3]], dim=-1),
            bank.hinge[nxt],
            bank.hinge[nxt] - self.angles,
            quat_apply(inv_b, target_pos - root).flatten(1),
            quat_apply(inv_b, target_pos - self.body_pos).flatten(1),
            quat_to_6d(quat_multiply(inv_b, target_rot)).flatten(1),
        ]
        return torch.nan_to_num(torch.cat(parts, dim=-1), nan=0.0, posinf=0.0, neginf=0.0)

    def close(self) -> None:
        self.sim.close()
