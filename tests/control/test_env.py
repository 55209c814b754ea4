import dataclasses
import math

import numpy as np
import pytest
import torch

from tennislab.control.balls import INCOMING
from tennislab.control.env import FIXED_TARGETS, TennisEnv, hitting_points, observation_size, stage_task
from tennislab.errors import UserError


@pytest.fixture(scope="module")
def env(embedding):
    return TennisEnv(embedding, stage_task(2, num_envs=6, launch_pool=12, seed=3))


def test_stage_defaults_follow_the_paper():
    assert stage_task(1).physics_hz == 120 and stage_task(2).physics_hz == 360 and stage_task(3).physics_hz == 360
    with pytest.raises(UserError):
        stage_task(4)


def test_observation_layout_and_episode(env):
    obs = env.observe()
    assert obs.shape == (6, observation_size(env.cfg.forecast_frames)) and torch.isfinite(obs).all()
    launched_at = []
    for t in range(150):
        before = env.balls_launched.copy()
        obs, reward, terminated, truncated, info = env.step(torch.zeros(6, env.num_actions))
        launched_at.append(env.balls_launched > before)
        assert torch.isfinite(obs).all() and torch.isfinite(reward).all() and (reward >= 0).all()
        assert set(info["terms"]) >= {"racket_reward", "ball_reward", "ball_returned"}
    launched = np.array(launched_at)
    assert launched.any(0).all(), "every environment gets a ball within 5 s"
    # Stage 2 asks for one of the three fixed targets.
    assert any(np.allclose(env.target[0], t) for t in FIXED_TARGETS)


def test_forecast_in_the_observation_is_the_balls_future(env):
    """The observed forecast (relative to the racket) is where the ball really is k frames later."""
    for _ in range(400):
        env.step(torch.zeros(6, env.num_actions))
        rows = np.nonzero((env.balls.state == INCOMING) & (env.balls.age_s < 0.3))[0]
        if len(rows):
            break
    row = rows[0]
    stride = env.cfg.forecast_stride
    obs = env.observe()[row]
    start = 288 + 2 + 9
    predicted = obs[start + 3 : start + 6].double() + env.character.frame.racket_centre[row].double()
    for _ in range(stride):
        env.step(torch.zeros(6, env.num_actions))
    assert np.allclose(predicted.numpy(), env.balls.pos[row], atol=2e-3)


def test_contact_reward_is_one_at_the_ball_at_the_contact_phase(env):
    """Eq. 8 pays exp(-a_r d^2) exp(-a_theta (theta - pi)^2): 1 with the racket on the ball at pi."""
    frame = dataclasses.replace(env.character.frame)
    env.balls.state[:] = INCOMING
    env.balls.pos[:] = frame.racket_centre.double().numpy()
    frame.phase = torch.full((6,), math.pi)
    _, terms = env._reward(frame)
    assert torch.allclose(terms["contact_reward"], torch.ones(6))
    frame.phase = torch.zeros(6)
    _, terms = env._reward(frame)
    assert (terms["contact_reward"] < 1e-3).all()


def test_hitting_points_are_the_first_frames_at_height_after_the_bounce():
    z = np.array([[1.5, 0.8, 0.1, 0.5, 1.0, 1.2], [1.0, 0.5, 0.05, 0.4, 0.6, 0.5]])
    tracks = np.stack([np.zeros_like(z), -np.arange(6.0)[None].repeat(2, 0), z], -1)
    frame, xy = hitting_points(tracks, np.array([2.0, 2.0]), 0.9)
    assert frame.tolist() == [4, 4]  # the second ball never reaches 0.9 m: its highest point after the bounce
    assert np.allclose(xy[:, 1], [-4.0, -4.0])


def test_bad_actions_are_refused(env):
    with pytest.raises(ValueError):
        env.step(torch.full((6, env.num_actions), float("nan")))
