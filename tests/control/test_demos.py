import dataclasses

import numpy as np
import torch

from tennislab.control.demos import NEVER, Expert, MeetingRules, PretrainArgs, meeting_balls, run
from tennislab.control.env import stage_task
from tennislab.physics.launcher import sample_launches
from tennislab.physics.world import NET
from tennislab.sim.world import ball_flight


def test_a_moved_launcher_ball_meets_the_racket_halfway_through_the_contact_step():
    task = stage_task(3)
    flight = ball_flight(task.surface, task.physics_hz)
    pool = sample_launches(256, np.random.default_rng(3), dataclasses.replace(task.launch, physics_dt=1 / 360, toward=-1), flight)
    contact, point = 60, np.array([0.6, -11.8, 0.95])
    racket = torch.as_tensor(np.tile(point, (90, 1)))[None]
    racket[0, contact] += torch.tensor([0.0, 0.2, 0.0], dtype=torch.float64)  # the head swings forward through the step
    expert = Expert(start=torch.zeros(1, 288), target=torch.zeros(1, 90, 288), actions=torch.zeros(1, 89, 35), valid=torch.ones(1, 89, dtype=torch.bool),
                    racket=racket.float(), contacts=[[contact]], root_error_m=0.0)
    moved, schedule, missing = meeting_balls(pool, flight, 30.0, 12, expert, MeetingRules(), 3.5, flight.params.radius_m)
    assert missing == 0 and len(moved.pos) == 1
    launch = int(schedule.frame[0, 0])
    assert 1 <= launch < contact and schedule.frame[0, 1] == NEVER
    meet = point + np.array([0.0, 0.1, 0.0])
    pos, vel, spin = moved.pos[:1].copy(), moved.vel[:1].copy(), moved.spin[:1].copy()
    hit_net = False
    for _ in range(12 * (contact - launch) - 6):  # to the middle of the contact step
        pos, vel, spin, events = flight.step(pos, vel, spin, 1.0 / 360)
        hit_net |= not np.isnan(events.first(NET, 1)[0]).all()
    assert np.linalg.norm(pos[0] - meet) < 0.035, "within the height tolerance, exactly in x and y"
    assert not hit_net and pos[0, 1] < 0 and moved.pos[0, 1] > 0


def test_pretrain_clones_demonstrations_into_a_playable_checkpoint(tmp_path):
    from tests.conftest import RH2_VAE

    from tennislab.control.policy import Controller

    out = tmp_path / "bc"
    summary = run(PretrainArgs(out=out, style="rh2", embedding=RH2_VAE, minutes=0.6, episode_frames=90, fit_iterations=3,
                               epochs=2, dagger_rounds=1, dagger_epochs=1, launch_pool=512, progress_bar=False))
    demos = summary["demonstrations"]
    assert demos["balls_met"] >= 1 and demos["expert_hit_rate"] >= 0.8, demos
    assert np.isfinite(summary["clone"][-1]["train_action_mse"]) and summary["clone"][-1]["round"] == 1
    assert 0.0 <= demos["cloned_policy_hit_rate"] <= 1.0
    controller = Controller.load(out / "latest.pt")
    obs_size = controller.actor.obs_normalizer.mean.shape[0] if hasattr(controller.actor, "obs_normalizer") else 336
    action = controller.act(torch.zeros(3, obs_size))
    assert action.shape == (3, 35) and torch.isfinite(action).all()
    assert (out / "config.json").is_file() and (out / "summary.json").is_file()
