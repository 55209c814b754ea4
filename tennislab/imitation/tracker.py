"""The trained imitation policy as a player's low-level controller (paper section 5 -> section 6).

The high-level controller picks the next kinematic frame for each player every control step; a
LowLevelTracker turns (simulated state, that target frame) into the player's PD targets and
residual root force and torque, batched over worlds, with the very observation and action map
the policy was trained on (tennislab.imitation.tracking). It works on any BatchedSim that holds
the player, e.g. the court of tennislab.sim.world.make_sim with one or two players: one tracker
per player, each writing its own columns of the shared ctrl array.

    sim, (layout,) = make_sim([humanoid], SimConfig(num_worlds=n))
    tracker = LowLevelTracker.load("models/imitation/policy.pt", humanoid, layout)
    ctrl = np.zeros((n, sim.model.nu))
    tracker.act(sim.get_state(), target_root_pos, target_local_rot, ctrl)
    sim.step(ctrl)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from tennislab.errors import UserError
from tennislab.humanoid.builder import HumanoidConfig, HumanoidLayout
from tennislab.imitation.env import trained_env_config
from tennislab.imitation.tracking import BodyState, PlayerControl, TargetFrame, observation
from tennislab.kinematics.fk import rotations_to_joint_angles
from tennislab.rl.ppo import load_actor
from tennislab.rl.vecenv import policy_observation
from tennislab.sim.core import SimState


class LowLevelTracker:
    """One player driven by a trained imitation policy toward given target frames."""

    def __init__(self, actor: torch.nn.Module, control: PlayerControl, num_obs: int, residual_scale: float = 1.0) -> None:
        self.actor = actor
        self.control = control
        self.num_obs = num_obs
        self.residual_scale = residual_scale
        """multiplies the residual force and torque (the policy's training value by default)"""

    @classmethod
    def load(
        cls, policy_path: str | Path, humanoid: HumanoidConfig, layout: HumanoidLayout,
        control_hz: float = 30.0, residual_scale: float | None = None,
    ) -> "LowLevelTracker":
        """The policy in `policy_path` (a checkpoint or exported policy) for the player of `layout`,
        whose body was built from `humanoid`; control_hz: how often act() is called."""
        actor, state = load_actor(policy_path)
        meta = state.get("meta", {})
        trained_hz = meta.get("fps", control_hz)
        if abs(trained_hz - control_hz) > 1e-6:
            raise UserError(f"{policy_path} was trained at {trained_hz} Hz; the tracker is called at {control_hz} Hz")
        env = trained_env_config(meta, policy_path)
        if env.residual and not humanoid.residual_root_force:
            raise UserError(f"{policy_path} uses residual root forces: build the player with residual_root_force=True")
        control = PlayerControl(layout, humanoid, control_hz, env.action_clip, env.residual, env.residual_force_unit_mg, env.residual_torque_unit_mgm)
        if control.num_actions != state["num_actions"]:
            raise UserError(f"{policy_path} has {state['num_actions']} actions; this player takes {control.num_actions}")
        scale = env.residual_scale if residual_scale is None else residual_scale
        return cls(actor, control, int(state["num_obs"]), scale)

    def _inputs(self, state: SimState, target_root_pos, target_local_rot) -> tuple[BodyState, TargetFrame, torch.Tensor]:
        body = self.control.read(state.qpos, state.qvel)
        target = TargetFrame.from_pose(target_root_pos, target_local_rot, self.control.offsets)
        if target.hinge.shape[0] != body.angles.shape[0]:
            raise UserError(f"targets for {target.hinge.shape[0]} worlds, the simulation has {body.angles.shape[0]}")
        obs = observation(body, target)
        if obs.shape[1] != self.num_obs:
            raise UserError(f"the policy expects {self.num_obs} observations, this player gives {obs.shape[1]}")
        return body, target, obs

    def observe(self, state: SimState, target_root_pos: torch.Tensor, target_local_rot: torch.Tensor) -> torch.Tensor:
        """(N, num_obs) policy input for this player in every world of `state`."""
        return self._inputs(state, target_root_pos, target_local_rot)[2]

    def act(self, state: SimState, target_root_pos: torch.Tensor, target_local_rot: torch.Tensor, ctrl: np.ndarray,
            lead: tuple[torch.Tensor, float] | None = None) -> np.ndarray:
        """Write this player's controls for the next control step into `ctrl` (N, nu) and return it.

        target_root_pos (N, 3) and target_local_rot (N, 24, 4) (wxyz; joint 0 the pelvis in the
        world frame, the others relative to their parents) are the frame to reach one control
        step from now. Other players' columns of ctrl are left as they are. `lead` (plain local
        rotations (N, 24, 4), gain): the PD targets move `gain` times the target's change from
        that plain frame (`PlayerControl.lead`)."""
        body, target, obs = self._inputs(state, target_root_pos, target_local_rot)
        if ctrl.shape[0] != obs.shape[0]:
            raise UserError(f"ctrl has {ctrl.shape[0]} rows for {obs.shape[0]} worlds")
        with torch.inference_mode():
            actions = self.actor(policy_observation(obs))
        self.control.apply(body, target, actions, self.residual_scale, ctrl)
        if lead is not None and lead[1] != 1.0:
            _, plain = rotations_to_joint_angles(torch.as_tensor(lead[0], dtype=torch.float32))
            self.control.lead(body, target.hinge, plain.reshape(len(ctrl), -1), lead[1], ctrl)
        return ctrl
