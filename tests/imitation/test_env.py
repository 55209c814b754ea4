import dataclasses
import math

import numpy as np
import pytest
import torch

from tennislab.errors import UserError
from tennislab.humanoid.skeleton import JOINT_INDEX
from tennislab.imitation.env import ImitationEnv, ImitationEnvConfig, RewardConfig
from tennislab.imitation.tracking import GRAVITY, heading_inverse
from tennislab.imitation.reference import build_bank
from tennislab.imitation.train import residual_scale_at


def make_env(clips, **cfg) -> ImitationEnv:
    bank = build_bank(clips, clips[0].shape, 30.0)
    return ImitationEnv(bank, ImitationEnvConfig(nthread=1, **{"num_envs": 6, **cfg}))


def perturb(env: ImitationEnv, angle_rad: float, hinges: slice = slice(None)) -> None:
    """Add angle_rad to the `hinges` (all by default) of every world, keeping the reference frame."""
    state = env.sim.get_state()
    qpos = state.qpos.copy()
    qpos[:, env.layout.hinge_qpos_adr[hinges]] += angle_rad
    env.sim.reset(np.ones(env.num_envs, dtype=bool), qpos, state.qvel)
    env._read_state()


def test_bank_splits_valid_runs_and_starts_inside_them(sway_clips):
    valid = np.ones(40, dtype=bool)
    valid[15:18] = False
    clip = dataclasses.replace(sway_clips[0], valid=valid)
    bank = build_bank([clip, sway_clips[1]], clip.shape, 30.0)
    assert bank.length.tolist() == [15, 22, 25]
    assert bank.segment_offset == [0, 18, 0] and bank.segment_clip == [0, 0, 1]
    starts = bank.sample_starts(2000, 0.3, torch.Generator().manual_seed(0))
    last = bank.segment_end(starts)
    assert (starts < last).all() and (starts >= bank.segment_first(starts)).all()
    assert set(bank.segment_first(starts).tolist()) == {0, 15, 37}
    with pytest.raises(UserError):
        build_bank([dataclasses.replace(clip, fps=60.0)], clip.shape, 30.0)


def test_reset_and_step_shapes(sway_clips):
    env = make_env(sway_clips)
    obs = env.observe()
    assert obs.shape == (6, env.num_obs) and env.num_actions == 75
    obs, reward, terminated, truncated, info = env.step(torch.zeros(6, 75))
    assert obs.shape == (6, env.num_obs) and torch.isfinite(obs).all()
    assert reward.shape == terminated.shape == truncated.shape == (6,)
    assert terminated.dtype == torch.bool and info["mpjpe_m"].shape == (6,)
    assert env.episode_length_buf.tolist() == [1] * 6 or (terminated | truncated).any()
    env.close()


def test_reward_is_one_on_the_reference_and_falls_with_error(sway_clips):
    env = make_env(sway_clips)
    assert env.position_error().max() < 1e-5  # a reset puts the body exactly on its reference
    reward, terms = env._reward(env.angles)
    assert torch.allclose(reward, torch.ones(6), atol=1e-4)
    rewards = []
    for angle in (0.05, 0.15, 0.4):
        perturb(env, angle)
        rewards.append(env._reward(env.angles)[0])
        perturb(env, -angle)
    assert (rewards[0] < 0.999).all() and (rewards[1] < rewards[0]).all() and (rewards[2] < rewards[1]).all()
    env.close()


def test_keypoint_term_scores_the_reprojection(sway_clips):
    clip = sway_clips[0]
    # A camera 20 m behind the player looking along +y; keypoints = projected reference joints.
    P = np.array([[1000.0, 960.0, 0.0, 0.0], [0.0, 540.0, -1000.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    P[:, 3] = P[:, :3] @ np.array([0.0, 20.0, 0.0])
    joints = clip.joint_positions()
    homog = np.concatenate([joints, np.ones(joints.shape[:2] + (1,))], -1) @ P.T
    from tennislab.video.ik import JOINT_LANDMARKS
    from tennislab.humanoid.skeleton import JOINT_INDEX

    keypoints = np.full((clip.num_frames, 33, 3), np.nan)
    for joint, ids in JOINT_LANDMARKS.items():
        for i in ids:
            keypoints[:, i, :2] = homog[:, JOINT_INDEX[joint], :2] / homog[:, JOINT_INDEX[joint], 2:]
            keypoints[:, i, 2] = 1.0
    with_kp = dataclasses.replace(clip, keypoints2d=keypoints, camera=np.tile(P, (clip.num_frames, 1, 1)))
    env = make_env([with_kp])
    reward, terms = env._reward(env.angles)
    assert torch.allclose(terms["keypoint"], torch.ones(6), atol=1e-4) and torch.allclose(reward, torch.ones(6), atol=1e-4)
    perturb(env, 0.2)
    _, worse = env._reward(env.angles)
    assert (worse["keypoint"] < 0.9).all()
    env.close()


def test_the_racket_term_is_off_by_default_and_weighs_a_turned_wrist_as_the_joint_positions_do_not(sway_clips):
    paper = make_env(sway_clips)
    assert "racket" not in paper._reward(torch.zeros(6, 69))[1]
    paper.close()
    env = make_env(sway_clips, reward=RewardConfig(racket_weight=1.0))
    reward, terms = env._reward(env.angles)
    assert torch.allclose(terms["racket"], torch.ones(6), atol=1e-4) and torch.allclose(reward, torch.ones(6), atol=1e-4)
    wrist = 3 * (JOINT_INDEX["R_Wrist"] - 1)
    perturb(env, 0.4, slice(wrist, wrist + 3))  # the dominant wrist alone turned by about 40 degrees
    _, turned = env._reward(env.angles)
    assert (env.racket_error() > 0.2**2).all(), "the head sits half a metre out along the racket: a 40-degree turn moves it over 20 cm"
    assert (turned["racket"] < 0.7).all()
    assert (turned["position"] > 0.95).all(), "the joint positions barely see it: the hand is a few centimetres from the wrist"
    env.close()


def test_power_penalty_only_when_weighted(sway_clips):
    env = make_env(sway_clips, reward=RewardConfig(power_weight=1e-6))
    _, _, _, _, info = env.step(torch.full((6, 75), 0.5))
    assert (info["terms"]["power"] > 0).all()
    env.close()


def test_early_termination_when_far_from_the_reference(sway_clips):
    env = make_env(sway_clips, termination_distance_m=0.3)
    state = env.sim.get_state()
    qpos = state.qpos.copy()
    qpos[:3, env.layout.root_qpos_adr] += 1.0  # three players teleported 1 m away
    env.sim.reset(np.ones(6, dtype=bool), qpos, state.qvel)
    env._read_state()
    before = env.frame.clone()
    _, _, terminated, truncated, _ = env.step(torch.zeros(6, 75))
    assert terminated.tolist() == [True] * 3 + [False] * 3
    assert (env.episode_length_buf[:3] == 0).all() and env.position_error()[:3].max() < 1e-5  # reset onto a reference
    assert (env.frame[3:] == before[3:] + 1).all() | truncated[3:].any()
    env.close()


def test_episode_ends_at_the_segment_end_as_a_time_out(make_clip):
    env = make_env([make_clip(12, 0.1)], first_frame_prob=1.0)
    for step in range(11):
        _, _, terminated, truncated, _ = env.step(torch.zeros(6, 75))
    assert not terminated.any() and truncated.all()
    env.close()


def test_residual_actions_turn_into_actuator_frames_and_anneal(sway_clips):
    env = make_env(sway_clips, residual_force_unit_mg=1.0, residual_torque_unit_mgm=0.5)
    turn = torch.tensor([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]).expand(6, 4)  # facing -x: its right is +y
    residual = torch.tensor([[1.0, 0.0, 0.0, 0.0, 0.0, 1.0]]).expand(6, 6)
    controls = env.control.residual_controls(turn, residual, 1.0)
    # a unit action is one body weight of force and half a body weight-metre of torque, over the gear
    weight = env.bank.shape.mass_kg * GRAVITY / 31.85
    assert torch.allclose(controls[0], torch.tensor([0.0, weight, 0.0, 0.0, 0.0, 0.5 * weight]), atol=1e-4)
    assert torch.allclose(heading_inverse(turn[:1]), torch.tensor([[math.cos(-math.pi / 4), 0, 0, math.sin(-math.pi / 4)]]), atol=1e-6)
    assert (env.control.residual_controls(turn, residual, 0.0) == 0).all()
    env.close()
    assert residual_scale_at(5, 1.0, None) == 1.0
    assert [residual_scale_at(i, 1.0, (10, 20)) for i in (0, 10, 15, 20, 30)] == [1.0, 1.0, 0.5, 0.0, 0.0]


def test_without_residuals_the_action_has_69_entries(sway_clips):
    env = make_env(sway_clips, residual=False)
    assert env.num_actions == 69 and len(env.layout.residual_actuator_ids) == 0
    env.step(torch.zeros(6, 69))
    env.close()


def test_pd_targets_are_clamped_to_half_a_turn_of_the_current_angle(sway_clips):
    env = make_env(sway_clips, action_clip=10.0)
    target = env.control.pd_targets(env.state, env.target().hinge, torch.full((6, 69), 5.0))
    assert torch.allclose(target, env.angles + math.pi / 2)
    env.close()


def test_pd_targets_take_the_turn_nearest_a_wound_up_hinge(sway_clips):
    env = make_env(sway_clips)
    perturb(env, 2 * math.pi)  # every hinge one full turn further: the same pose
    target = env.control.pd_targets(env.state, env.target().hinge, torch.zeros(6, 69))
    assert ((target - env.angles).abs() < 0.5).all()  # not a full turn back
    env.close()
