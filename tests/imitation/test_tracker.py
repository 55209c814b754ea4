"""The low-level tracker: same observation and controls as training, any player of any world."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tennislab.config import to_dict
from tennislab.errors import UserError
from tennislab.humanoid.builder import HumanoidConfig
from tennislab.imitation.env import ImitationEnv, ImitationEnvConfig
from tennislab.imitation.reference import build_bank
from tennislab.imitation.tracker import LowLevelTracker
from tennislab.kinematics.fk import joint_angles_to_rotations
from tennislab.kinematics.rotations import quat_apply
from tennislab.rl.ppo import PPOConfig, Trainer
from tennislab.rl.vecenv import RslVecEnv
from tennislab.sim.core import SimConfig
from tennislab.sim.world import make_sim, standing_qpos


@pytest.fixture(scope="module")
def trained(tmp_path_factory, sway_clips):
    """An env after a few random steps, and an (untrained) policy checkpoint of its task."""
    cfg = ImitationEnvConfig(num_envs=5, nthread=1, seed=3)
    env = ImitationEnv(build_bank(sway_clips, sway_clips[0].shape, 30.0), cfg)
    generator = torch.Generator().manual_seed(0)
    env.auto_reset = False
    for _ in range(3):
        env.step(0.2 * torch.randn(5, env.num_actions, generator=generator))
    path = tmp_path_factory.mktemp("tracker") / "policy.pt"
    Trainer(RslVecEnv(env), PPOConfig(hidden_dims=(16,)), path.parent, meta={"env": to_dict(cfg), "fps": 30.0}).save(path)
    yield env, path
    env.close()


def test_tracker_observation_equals_the_training_observation(trained):
    env, path = trained
    tracker = LowLevelTracker.load(path, HumanoidConfig(shape=env.bank.shape), env.layout)
    nxt = torch.minimum(env.frame + 1, env.segment_last)
    obs = tracker.observe(env.sim.get_state(), env.bank.root_pos[nxt], env.bank.local_rot[nxt])
    assert obs.shape == (5, env.num_obs)
    assert torch.allclose(obs, env.observe(), atol=1e-4)


def test_body_velocities_come_from_the_current_qvel(trained):
    env, _ = trained
    state = env.state
    assert torch.allclose(state.body_linvel[:, 0], state.root_linvel, atol=1e-4)
    qvel = env.sim.get_state().qvel[:, env.layout.root_dof_adr + 3 : env.layout.root_dof_adr + 6]
    world = quat_apply(state.root_quat, torch.as_tensor(qvel, dtype=torch.float32))
    assert torch.allclose(state.body_angvel[:, 0], world, atol=1e-3)


def test_controls_are_clamped_and_fill_only_their_player(trained):
    env, path = trained
    humanoid = HumanoidConfig(shape=env.bank.shape)
    sim, layouts = make_sim([humanoid, humanoid], SimConfig(num_worlds=3, nthread=1))
    trackers = [LowLevelTracker.load(path, humanoid, layout) for layout in layouts]
    for tracker in trackers:  # a policy that asks for far too much
        torch.nn.init.constant_(tracker.actor.mlp[-1].bias, 100.0)
    state = sim.get_state()
    ctrl = np.full((3, sim.model.nu), np.nan)
    for tracker, layout in zip(trackers, layouts):
        root_pos, root_quat, angles = layout.get_pose(state.qpos)
        rotations = joint_angles_to_rotations(torch.as_tensor(root_quat), torch.as_tensor(angles).view(3, 23, 3))
        assert tracker.act(state, torch.as_tensor(root_pos), rotations, ctrl) is ctrl
    for layout in layouts:
        assert np.allclose(ctrl[:, layout.pd_actuator_ids], layout.get_pose(state.qpos)[2] + math.pi / 2, atol=1e-5)
        weight = humanoid.shape.mass_kg * 9.81 / humanoid.residual_force_scale
        residual = ctrl[:, layout.residual_actuator_ids]
        assert np.allclose(np.linalg.norm(residual[:, :3], axis=1), 3.0 * math.sqrt(3) * weight, rtol=1e-4)
    assert np.isfinite(ctrl).all()  # the two players' columns cover every actuator
    sim.close()


def test_a_lead_moves_the_pd_targets_gain_times_the_targets_change(trained):
    """The face aim's lead: toward a target changed on a few hinges from a plain frame, the PD
    targets move `gain` times that change (not once), only there, never past the +- pi/2 clamp;
    a gain of 1 or an unchanged target leaves the controls as they were."""
    env, path = trained
    humanoid = HumanoidConfig(shape=env.bank.shape)
    sim, (layout,) = make_sim([humanoid], SimConfig(num_worlds=2, nthread=1))
    tracker = LowLevelTracker.load(path, humanoid, layout)
    state = sim.get_state()
    root_pos, root_quat, angles = (torch.as_tensor(x).float() for x in layout.get_pose(state.qpos))
    plain = joint_angles_to_rotations(root_quat, angles.view(2, 23, 3))
    changed = [60, 61, 62]  # one wrist's three hinges
    turned_angles = angles.clone()
    turned_angles[:, changed] += 0.1
    turned = joint_angles_to_rotations(root_quat, turned_angles.view(2, 23, 3))
    pd = layout.pd_actuator_ids
    alone = tracker.act(state, root_pos, turned, np.zeros((2, sim.model.nu)))
    led = tracker.act(state, root_pos, turned, np.zeros((2, sim.model.nu)), (plain, 3.0))
    shift = led[:, pd] - alone[:, pd]
    assert np.allclose(shift[:, changed], 0.2, atol=1e-4)
    assert np.allclose(np.delete(shift, changed, axis=1), 0.0, atol=1e-5)
    assert np.array_equal(tracker.act(state, root_pos, turned, np.zeros((2, sim.model.nu)), (plain, 1.0)), alone)
    assert np.allclose(tracker.act(state, root_pos, plain, np.zeros((2, sim.model.nu)), (plain, 3.0)),
                       tracker.act(state, root_pos, plain, np.zeros((2, sim.model.nu))), atol=1e-5)
    far = tracker.act(state, root_pos, turned, np.zeros((2, sim.model.nu)), (plain, 100.0))
    assert np.allclose(far[:, pd][:, changed], angles[:, changed].numpy() + math.pi / 2, atol=1e-5)
    sim.close()


def test_a_resting_policy_holds_both_players_on_their_standing_targets(trained):
    env, path = trained
    humanoid = HumanoidConfig(shape=env.bank.shape)
    sim, layouts = make_sim([humanoid, humanoid], SimConfig(num_worlds=2, nthread=1))
    trackers = [LowLevelTracker.load(path, humanoid, layout) for layout in layouts]
    for tracker in trackers:
        torch.nn.init.zeros_(tracker.actor.mlp[-1].weight)
        torch.nn.init.zeros_(tracker.actor.mlp[-1].bias)
    qpos0 = standing_qpos(sim.model)
    targets = []
    for layout in layouts:
        root_pos, root_quat, angles = (torch.as_tensor(x).float().expand(2, -1) for x in layout.get_pose(qpos0))
        targets.append((root_pos, joint_angles_to_rotations(root_quat, angles.reshape(2, 23, 3))))
    ctrl = np.zeros((2, sim.model.nu))
    for _ in range(20):
        state = sim.get_state()
        for tracker, (root_pos, rotations) in zip(trackers, targets):
            tracker.act(state, root_pos, rotations, ctrl)
        sim.step(ctrl)
    state = sim.get_state()
    for layout, (root_pos, _) in zip(layouts, targets):
        assert torch.allclose(torch.as_tensor(layout.get_pose(state.qpos)[0]).float(), root_pos, atol=0.05)
    sim.close()


def test_the_far_player_sees_its_target_in_its_own_heading_frame(trained):
    env, path = trained
    humanoid = HumanoidConfig(shape=env.bank.shape)
    sim, layouts = make_sim([humanoid, humanoid], SimConfig(num_worlds=1, nthread=1))
    state = sim.get_state()
    observations = []
    for layout, forward in zip(layouts, (1.0, -1.0)):  # the near player faces +y, the far one -y
        root_pos, root_quat, angles = (torch.as_tensor(x).float()[None] for x in layout.get_pose(state.qpos[0]))
        target_pos = root_pos + torch.tensor([0.0, 0.1 * forward, 0.0])  # 10 cm ahead of each
        rotations = joint_angles_to_rotations(root_quat, angles.reshape(1, 23, 3))
        observations.append(LowLevelTracker.load(path, humanoid, layout).observe(state, target_pos, rotations))
    assert torch.allclose(observations[0], observations[1], atol=1e-4)
    sim.close()


def test_bad_inputs_are_one_line_errors(trained):
    env, path = trained
    humanoid = HumanoidConfig(shape=env.bank.shape)
    tracker = LowLevelTracker.load(path, humanoid, env.layout)
    state = env.sim.get_state()
    with pytest.raises(UserError):
        tracker.act(state, torch.zeros(5, 3), torch.zeros(5, 23, 4), np.zeros((5, env.sim.model.nu)))
    with pytest.raises(UserError):
        tracker.act(state, torch.zeros(4, 3), torch.zeros(4, 24, 4), np.zeros((4, env.sim.model.nu)))
    with pytest.raises(UserError):
        LowLevelTracker.load(path, humanoid, env.layout, control_hz=60.0)
    with pytest.raises(UserError):
        LowLevelTracker.load(path, HumanoidConfig(shape=env.bank.shape, residual_root_force=False), env.layout)


def test_policies_of_the_older_task_are_refused(tmp_path, trained):
    env, path = trained
    state = torch.load(path, weights_only=False)
    del state["meta"]["env"]["residual_force_unit_mg"]
    torch.save(state, tmp_path / "old.pt")
    with pytest.raises(UserError, match="older"):
        LowLevelTracker.load(tmp_path / "old.pt", HumanoidConfig(shape=env.bank.shape), env.layout)


def test_a_high_level_controller_is_not_taken_for_a_tracker(tmp_path, trained):
    """The two kinds share the PPO checkpoint format; `--tracker models/control/rh1/policy.pt` must say so."""
    env, path = trained
    state = torch.load(path, weights_only=False)
    state["meta"]["task"] = "tennis"
    torch.save(state, tmp_path / "controller.pt")
    with pytest.raises(UserError, match="high-level tennis controller, not a low-level"):
        LowLevelTracker.load(tmp_path / "controller.pt", HumanoidConfig(shape=env.bank.shape), env.layout)


@pytest.mark.parametrize("folder", ["models/imitation", "models/imitation/two_stage", "models/imitation/racket"])
def test_shipped_trackers_load_and_drive_a_standing_player(folder):
    """Each shipped tracker loads for the default body, acts, and its manifest names it."""
    root = Path(__file__).resolve().parents[2] / folder
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["samples"]["total"] > 0 and manifest["metrics_heldout"]
    humanoid = HumanoidConfig(residual_root_force=True)
    sim, (layout,) = make_sim([humanoid], SimConfig(num_worlds=2, nthread=1))
    tracker = LowLevelTracker.load(root / manifest["policy"], humanoid, layout)
    state = sim.get_state()
    pos, quat, angles = (torch.as_tensor(x) for x in layout.get_pose(state.qpos))
    rotations = joint_angles_to_rotations(quat, angles.reshape(2, -1, 3))
    ctrl = tracker.act(state, pos, rotations, np.zeros((2, sim.model.nu)))
    assert np.isfinite(ctrl).all() and np.abs(ctrl[:, layout.pd_actuator_ids]).max() > 0
