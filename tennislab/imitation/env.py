"""The imitation environment (paper section 5): a batch of simulated players tracking reference motion.

One control step (30 Hz) = one reference frame. Per step, batched over all environments in torch:
- observation and action map: tennislab.imitation.tracking (shared with the low-level tracker the
  high-level controller runs): PD offsets on the next frame's joint angles plus residual root
  force and torque in body-weight units, times `residual_scale` (annealable to zero);
- reward, paper eq. 2-7 with the coded weights of facts.md: rotation, joint velocity, position and
  body rotation terms, the 2D keypoint term on frames with keypoints and a camera, and the power
  penalty (fine-tuning); beyond the paper, an optional racket term (the racket head's centre and
  face, which a swing must bring onto the ball and which joint errors weigh as one body among
  24); the tracking terms are normalised by their active weights, so a character
  that matches its reference exactly earns 1;
- early termination when the mean joint position error exceeds `termination_distance_m`;
- resets to a segment's first frame or to random frames (reference-state initialisation).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from tennislab.errors import UserError
from tennislab.humanoid.builder import HumanoidConfig, pd_gains
from tennislab.humanoid.racket import WristHead
from tennislab.humanoid.skeleton import NUM_JOINTS
from tennislab.imitation.reference import ReferenceBank
from tennislab.imitation.tracking import BodyState, PlayerControl, TargetFrame, observation
from tennislab.kinematics.rotations import quat_geodesic
from tennislab.sim.core import SimConfig
from tennislab.sim.world import make_sim, standing_qpos
from tennislab.video.ik import MAPPED_JOINTS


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
    racket_weight: float = 0.0
    """beyond the paper: the racket head's error (0: off, the paper's reward)"""
    racket_scale: float = 10.0
    """of d^2 = |head centre error|^2 + (RACKET_FACE_LEVER_M |face normal change|)^2, in m^2:
    exp(-10 d^2) is 0.9 at 0.1 m off and 0.4 at 0.3 m"""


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
    """clamp every action component to +- this (radians for PD offsets, units below for residuals)"""
    residual: bool = True
    """residual root force and torque actions (6 more)"""
    residual_force_unit_mg: float = 1.0
    """residual force per unit action, in body weights (m g): enough to hold the body up"""
    residual_torque_unit_mgm: float = 0.5
    """residual torque per unit action, in m g times metres (body weight on a 0.5 m lever by default)"""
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


RACKET_FACE_LEVER_M = 0.3
"""the racket term weighs a turn of the face like a shift of the head on this lever: 10 degrees ~ 5 cm"""

POLICY_ENV_FIELDS = (
    "physics_hz", "termination_distance_m", "action_clip", "residual", "residual_scale",
    "residual_force_unit_mg", "residual_torque_unit_mgm",
)
"""the task settings a trained policy depends on: running it elsewhere must repeat them"""


def trained_env_config(meta: dict, path: str | Path) -> ImitationEnvConfig:
    """The POLICY_ENV_FIELDS the meta of the checkpoint at `path` records (defaults for the rest)."""
    if meta.get("task") == "tennis":
        raise UserError(f"{path} is a high-level tennis controller, not a low-level imitation policy (a tracker: models/imitation/)")
    if "env" in meta and "residual_force_unit_mg" not in meta["env"]:
        raise UserError(f"{path} was trained by an older tennislab (31.85 N residual units, another observation): retrain it")
    return ImitationEnvConfig(**{k: v for k, v in meta.get("env", {}).items() if k in POLICY_ENV_FIELDS})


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
        self.max_episode_length = cfg.max_episode_frames
        self.residual_scale = cfg.residual_scale
        self.auto_reset = True
        """False: done environments keep their state until reset_to (used to replay whole clips)"""
        sim_cfg = SimConfig(num_worlds=cfg.num_envs, physics_hz=cfg.physics_hz, control_hz=round(bank.fps), nthread=cfg.nthread)
        self.sim, (self.layout,) = make_sim([humanoid], sim_cfg)
        self.control = PlayerControl(
            self.layout, humanoid, bank.fps, cfg.action_clip, cfg.residual, cfg.residual_force_unit_mg, cfg.residual_torque_unit_mgm
        )
        self.num_actions = self.control.num_actions
        self.sim_seconds = 0.0
        """wall time spent inside the physics rollout (for the benchmark)"""
        self._qpos0 = standing_qpos(self.sim.model)
        kp, kd = pd_gains(humanoid)
        self._kp, self._kd = torch.as_tensor(kp).float(), torch.as_tensor(kd).float()
        self._keypoint_joints = torch.as_tensor(MAPPED_JOINTS)
        self._racket_head = WristHead.of(humanoid.racket, humanoid.handedness, humanoid.grip, bank.shape)
        self._has_keypoints = bank.has_keypoints
        self._generator = torch.Generator().manual_seed(cfg.seed)
        n = cfg.num_envs
        self.frame = torch.zeros(n, dtype=torch.long)
        self.segment_last = torch.zeros(n, dtype=torch.long)
        self.episode_length_buf = torch.zeros(n, dtype=torch.long)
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

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        """Advance one control step: (obs, reward, terminated, truncated, info); done envs reset."""
        ctrl = np.zeros((self.num_envs, self.sim.model.nu))
        target = self.control.apply(self.state, self.target(), actions, self.residual_scale, ctrl)
        started = time.perf_counter()
        step_info = self.sim.step(ctrl)
        self.sim_seconds += time.perf_counter() - started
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

    def _read_state(self) -> None:
        state = self.sim.get_state()
        self.state: BodyState = self.control.read(state.qpos, state.qvel)

    @property
    def root_pos(self) -> torch.Tensor:
        return self.state.root_pos

    @property
    def local_rot(self) -> torch.Tensor:
        return self.state.local_rot

    @property
    def body_pos(self) -> torch.Tensor:
        return self.state.body_pos

    @property
    def angles(self) -> torch.Tensor:
        return self.state.angles

    def target(self) -> TargetFrame:
        """The reference frame every environment should reach at the next control step."""
        nxt = torch.minimum(self.frame + 1, self.segment_last)
        return TargetFrame(body_pos=self.bank.body_pos[nxt], body_rot=self.bank.body_rot[nxt], hinge=self.bank.hinge[nxt])

    # -- reward and observation -----------------------------------------------------------------

    def position_error(self) -> torch.Tensor:
        """(N,) mean joint position error (m) against the current reference frame (MPJPE)."""
        return (self.body_pos - self.bank.body_pos[self.frame]).norm(dim=-1).mean(dim=-1)

    def racket_error(self) -> torch.Tensor:
        """(N,) the racket term's d^2 (m^2) against the current reference frame."""
        (c, n, _), (c_ref, n_ref, _) = (self._racket_head.world(self.state.body_pos, self.state.body_rot),
                                        self._racket_head.world(self.bank.body_pos[self.frame], self.bank.body_rot[self.frame]))
        return (c - c_ref).square().sum(-1) + RACKET_FACE_LEVER_M**2 * (n - n_ref).square().sum(-1)

    def _reward(self, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        rc, bank, f, st = self.cfg.reward, self.bank, self.frame, self.state
        rot = quat_geodesic(st.local_rot, bank.local_rot[f]).square().mean(-1)
        vel = (st.hinge_vel - bank.hinge_rate[f]).view(-1, NUM_JOINTS - 1, 3).square().sum(-1).mean(-1)
        pos = (st.body_pos - bank.body_pos[f]).square().sum(-1).mean(-1)
        body_rot = quat_geodesic(st.body_rot, bank.body_rot[f]).square().mean(-1)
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
        if rc.racket_weight > 0:
            terms["racket"] = torch.exp(-rc.racket_scale * self.racket_error())
            tracking = tracking + rc.racket_weight * terms["racket"]
            weight = weight + rc.racket_weight
        with_kp = self._has_keypoints[f]
        if rc.keypoint_weight > 0 and bool(with_kp.any()):
            terms["keypoint"] = torch.where(with_kp, self._keypoint_reward(f), torch.zeros_like(tracking))
            tracking = tracking + rc.keypoint_weight * terms["keypoint"]
            weight = weight + rc.keypoint_weight * with_kp.float()
        reward = tracking / weight
        if rc.power_weight > 0:
            torque = self._kp * (target - st.angles) - self._kd * st.hinge_vel
            terms["power"] = (st.hinge_vel * torque).square().sum(-1)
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
        return observation(self.state, self.target())

    def close(self) -> None:
        self.sim.close()
