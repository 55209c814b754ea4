import numpy as np
import torch

from tennislab.control.env import TennisEnv, stage_task
from tennislab.embedding.features import ROOT_VEL

TRACKER = "models/imitation/policy.pt"


def test_the_physics_world_plays_the_simulated_body_and_restarts_a_broken_one(embedding, monkeypatch):
    from pathlib import Path

    tracker = Path(__file__).resolve().parents[2] / TRACKER
    env = TennisEnv(embedding, stage_task(1, num_envs=2, launch_pool=8, world="physics", tracker=str(tracker), stagger_episodes=False))
    body = env.body
    # a fresh body observes exactly as its kinematic character, moving with the root's velocity
    assert torch.equal(body.frame.features, env.character.frame.features)
    a = body.layout.root_dof_adr
    assert np.allclose(body.sim.get_state().qvel[:, a : a + 3], env.character.frame.features[:, ROOT_VEL].numpy(), atol=1e-5)
    for _ in range(3):
        obs, *_ = env.step(torch.zeros(2, env.num_actions))
    assert torch.isfinite(obs).all()
    # the observed player is the simulated body, not the kinematic target
    assert not torch.equal(env.player_frame.root_pos, env.character.frame.root_pos)
    real_act = body.tracker.act

    def unreadable(state, root, rot, ctrl):
        real_act(state, root, rot, ctrl)
        ctrl[0] = np.nan

    monkeypatch.setattr(body.tracker, "act", unreadable)
    before = body.unstable
    obs, *_ = env.step(torch.zeros(2, env.num_actions))
    assert torch.isfinite(obs).all() and body.unstable > before
    # the broken body starts again on its kinematic target; the other plays on
    assert torch.allclose(env.player_frame.root_pos[0], env.character.frame.root_pos[0], atol=1e-5)
    assert not torch.allclose(env.player_frame.root_pos[1], env.character.frame.root_pos[1], atol=1e-5)


def test_a_body_left_past_the_fall_distance_gets_up_on_its_target(embedding):
    from pathlib import Path

    import pytest

    from tennislab.control.character import KinematicCharacter
    from tennislab.control.physics import SimulatedBody
    from tennislab.errors import UserError

    tracker = Path(__file__).resolve().parents[2] / TRACKER
    character = KinematicCharacter(embedding, 2)
    character.reset(torch.arange(2), embedding.start_poses[:2].clone())
    body = SimulatedBody(character, tracker, fall_distance_m=0.5)
    target = character.frame
    body.step(target)
    assert body.falls == 0 and body.unstable == 0, "a body on its target has not fallen"
    # the target of world 0 jumps 3 m away: its body is left behind, and gets up there
    target.root_pos[0, 0] += 3.0
    target.positions[0, :, 0] += 3.0
    played = body.step(target)
    assert body.falls == 1 and body.unstable == 0
    assert torch.allclose(played.root_pos[0], target.root_pos[0], atol=1e-5)
    assert (played.positions[1] - target.positions[1]).norm(dim=-1).mean() < 0.5, "world 1 plays on"
    assert not torch.allclose(played.root_pos[1], target.root_pos[1], atol=1e-5)
    with pytest.raises(UserError, match="fall distance"):
        SimulatedBody(character, tracker, fall_distance_m=0.0)
