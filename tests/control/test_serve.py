import numpy as np
import torch

from tennislab.control.env import TennisEnv, stage_task
from tennislab.control.serve import SERVE_BOX_Y, aim_toss
from tennislab.sim.world import ball_flight


def test_the_aimed_toss_reaches_its_goal_through_the_drag_of_the_real_flight():
    flight = ball_flight("hard", 360)
    start = np.array([[-0.3, -12.3, 1.3], [0.9, -12.0, 1.5]])
    goal = np.array([[0.2, -11.9, 2.7], [1.0, -11.8, 2.9]])
    seconds = np.array([0.8, 0.7])
    vel = aim_toss(start, goal, seconds, flight, 360.0)
    pos, v, spin = start.copy(), vel.copy(), np.zeros((2, 3))
    ends = []
    for k in range(int(round(seconds.max() * 360))):
        pos, v, spin, _ = flight.step(pos, v, spin, 1 / 360)
        ends.append(pos.copy())
    reached = np.stack([ends[int(round(s * 360)) - 1][i] for i, s in enumerate(seconds)])
    assert np.abs(reached - goal).max() < 0.005
    assert (vel[:, 2] > 3.0).all(), "a toss goes up"


def test_serve_episodes_start_in_a_pre_serve_pose_and_toss_the_ball_to_the_contact(embedding):
    env = TennisEnv(embedding, stage_task(3, num_envs=6, serve_fraction=1.0, serve_poses=6, launch_pool=16, stagger_episodes=False))
    serves = env.serves
    assert serves is not None and len(serves.features) == 6
    # every episode starts from one of the serve poses, standing behind the baseline beside the centre mark
    start = env.character.frame.root_pos
    assert torch.allclose(start, serves.features[env.serve_row, :3], atol=1e-4)
    assert (start[:, 1] < -11.8).all() and (start[:, 0].abs() > 0.2).all()
    # the toss of each pose passes its contact point halfway through the contact frame's step
    rows = env.launcher_balls + np.arange(6)
    track = env.pool_track[rows]
    f = serves.contact_frame
    mid = 0.5 * (track[np.arange(6), f - 2] + track[np.arange(6), f - 1])
    assert np.linalg.norm(mid - serves.contact, axis=1).max() < 0.01
    env.step(torch.zeros(6, env.num_actions))
    assert (env.balls_launched == 1).all() and (env.pick == env.launcher_balls + env.serve_row).all()
    # asked into the service box diagonal to the server
    assert (np.sign(env.target[:, 0]) == -np.sign(start[:, 0].numpy())).all()
    assert ((env.target[:, 1] > SERVE_BOX_Y[0] - 1e-9) & (env.target[:, 1] < SERVE_BOX_Y[1] + 1e-9)).all()
    assert (env._stroke(env.player_frame) == "serve").all()
    # the balls after the toss come from the launcher
    while (env.balls_launched < 2).any():
        env.step(torch.zeros(6, env.num_actions))
    assert (env.pick[env.balls_launched == 2] < env.launcher_balls).all()


def test_without_serves_no_episode_serves(embedding):
    env = TennisEnv(embedding, stage_task(1, num_envs=4, launch_pool=8))
    assert env.serves is None and not env.serving.any() and env.launcher_balls == 8
