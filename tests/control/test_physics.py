import dataclasses

from pathlib import Path

import numpy as np
import pytest
import torch

from tennislab.control.env import TennisEnv, stage_task
from tennislab.control.physics import require_tracker
from tennislab.errors import UserError
from tennislab.embedding.features import ROOT_VEL

TRACKER = "models/imitation/policy.pt"


def test_the_physics_world_plays_the_simulated_body_and_restarts_a_broken_one(embedding, monkeypatch):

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

    def unreadable(state, root, rot, ctrl, *lead):
        real_act(state, root, rot, ctrl, *lead)
        ctrl[0] = np.nan

    monkeypatch.setattr(body.tracker, "act", unreadable)
    before = body.unstable
    obs, *_ = env.step(torch.zeros(2, env.num_actions))
    assert torch.isfinite(obs).all() and body.unstable > before
    # the broken body starts again on its kinematic target; the other plays on
    assert torch.allclose(env.player_frame.root_pos[0], env.character.frame.root_pos[0], atol=1e-5)
    assert not torch.allclose(env.player_frame.root_pos[1], env.character.frame.root_pos[1], atol=1e-5)


def test_a_body_left_past_the_fall_distance_gets_up_on_its_target(embedding):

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
    # the tennis task's body gets up only when asked (a rally's replays), never in the evaluation protocol
    task = stage_task(1, num_envs=1, launch_pool=1, world="physics", tracker=str(tracker))
    assert TennisEnv(embedding, task).body.fall_distance_m is None
    assert TennisEnv(embedding, dataclasses.replace(task, fall_distance_m=0.5)).body.fall_distance_m == 0.5


def test_a_trial_step_is_the_step_that_follows_and_changes_nothing(embedding):
    """The physics world's face aim looks ahead by trial steps: the tried bodies' rackets are where
    the real step toward the same target puts them, the bodies not tried keep theirs, and the
    simulation is left as it was (a trial that moved a body would shift every later frame)."""

    from tennislab.control.character import KinematicCharacter
    from tennislab.control.physics import SimulatedBody

    tracker = Path(__file__).resolve().parents[2] / TRACKER
    character = KinematicCharacter(embedding, 3)
    character.reset(torch.arange(3), embedding.start_poses[:3].clone())
    body = SimulatedBody(character, tracker)
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        character.step(torch.randn(3, embedding.latent_dim, generator=gen), torch.zeros(3, 3), torch.full((3, 3), float("nan")))
        body.step(character.frame)
    target = character.step(torch.randn(3, embedding.latent_dim, generator=gen), torch.zeros(3, 3), torch.full((3, 3), float("nan")))
    state = body.sim.full_state()
    held_centre = body.frame.racket_centre.clone()
    centre, quat = body.trial_rackets(target, np.array([True, False, True]))
    assert np.array_equal(body.sim.full_state(), state), "a trial changes no simulated state"
    assert torch.equal(centre[1], held_centre[1]), "a body not tried keeps its racket"
    played = body.step(target)
    for w in (0, 2):
        assert torch.allclose(centre[w], played.racket_centre[w], atol=1e-5)
        assert abs(float(quat[w] @ played.racket_quat[w])) > 1 - 1e-5
    assert not torch.allclose(played.racket_centre[1], held_centre[1], atol=1e-4), "the real step moves every body"


def test_the_physics_worlds_face_aim_probes_the_simulated_racket(embedding, monkeypatch):
    """In the physics world the face aim looks at the racket that plays: the sweep it is given
    ends, for a body near its ball, where the simulated racket then is after the real step (not
    where the kinematic target's racket is), and it gets the physics world's wider turns."""
    import dataclasses

    import tennislab.control.env as env_module
    from tennislab.control.face import PHYSICS_FACE_AIM

    tracker = Path(__file__).resolve().parents[2] / TRACKER
    task = stage_task(1, num_envs=2, launch_pool=8, world="physics", tracker=str(tracker), stagger_episodes=False)
    constraints = dataclasses.replace(task.character.constraints, aim_face=True)
    task = dataclasses.replace(task, character=dataclasses.replace(task.character, constraints=constraints))
    env = TennisEnv(embedding, task)
    for _ in range(3):
        env.step(torch.zeros(2, env.num_actions))
    seen = {}

    def aim(balls, sweep, dt, held, cfg):
        seen["heads"], seen["cfg"] = sweep(np.zeros((2, 3))), cfg
        return np.zeros((2, 3))

    monkeypatch.setattr(env_module, "aim_faces", aim)
    monkeypatch.setattr(env_module, "within_reach", lambda balls, centres, frames: np.array([True, False]))
    before = env.player_frame.racket_centre.clone()
    env.step(torch.zeros(2, env.num_actions))
    centres, _ = seen["heads"]
    k = env.substeps
    assert seen["cfg"] is PHYSICS_FACE_AIM
    assert np.allclose(centres[0], before.numpy(), atol=1e-5), "swept from the simulated racket"
    assert np.allclose(centres[k, 0], env.player_frame.racket_centre[0].numpy(), atol=1e-5), "to where the step put it"
    assert not np.allclose(centres[k, 0], env.character.frame.racket_centre[0].numpy(), atol=1e-3), "not the target's racket"
    assert np.allclose(centres[k, 1], before[1].numpy(), atol=1e-6), "a body far from its ball is not tried"


def test_a_lead_brings_the_simulated_racket_onto_a_turned_target(embedding):
    """The physics world's face aim turns the target's racket for one step; the tracker alone
    makes about a quarter of such a turn within the step. With the arm's PD targets leading the
    turn (`Lead`), the simulated racket turns further along it, the trial step still equals the
    real one, and a lead toward an unturned target changes nothing."""

    from tennislab.control.character import KinematicCharacter
    from tennislab.control.physics import Lead, SimulatedBody
    from tennislab.kinematics.rotations import quat_conjugate, quat_multiply, quat_to_axis_angle

    tracker = Path(__file__).resolve().parents[2] / TRACKER
    n = 4
    character = KinematicCharacter(embedding, n)
    character.reset(torch.arange(n), embedding.start_poses[torch.arange(n) % len(embedding.start_poses)].clone())
    body = SimulatedBody(character, tracker)
    gen = torch.Generator().manual_seed(0)
    nan = torch.full((n, 3), float("nan"))
    for _ in range(4):
        character.step(torch.randn(n, embedding.latent_dim, generator=gen), torch.zeros(n, 3), nan)
        body.step(character.frame)
    character.step(torch.randn(n, embedding.latent_dim, generator=gen), torch.zeros(n, 3), nan)
    plain = character.stepped
    turn = torch.randn(n, 3, generator=gen)
    turned = character.turn_stepped_racket(0.5 * turn / turn.norm(dim=1, keepdim=True))
    wanted = quat_to_axis_angle(quat_multiply(turned.racket_quat, quat_conjugate(plain.racket_quat)))
    every = np.ones(n, bool)
    _, unturned = body.trial_rackets(plain, every)

    def share_of_the_turn(lead: Lead | None) -> torch.Tensor:
        _, quat = body.trial_rackets(turned, every, lead)
        made = quat_to_axis_angle(quat_multiply(quat, quat_conjugate(unturned)))
        return (made * wanted).sum(1) / (wanted * wanted).sum(1)

    alone, led = share_of_the_turn(None), share_of_the_turn(Lead(plain, 3.0))
    assert float(led.mean()) > float(alone.mean()) + 0.15, (led, alone)
    _, no_turn = body.trial_rackets(plain, every, Lead(plain, 3.0))
    assert torch.allclose(no_turn, unturned, atol=1e-5), "no turn, no lead"
    _, tried = body.trial_rackets(turned, every, Lead(plain, 3.0))
    played = body.step(turned, Lead(plain, 3.0))
    assert (torch.abs((played.racket_quat * tried).sum(-1)) > 1 - 1e-5).all(), "the trial is the step"


def test_the_tracker_is_checked_before_any_work(tmp_path):
    """eval, rally, refine and pretrain call this before costly set-up: each wrong file is named."""
    root = Path(__file__).resolve().parents[2]
    require_tracker(root / TRACKER)
    (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint")
    for path, message in [(tmp_path / "none.pt", "does not exist"), (tmp_path / "garbage.pt", "not a readable checkpoint"),
                          (root / "models/control/rh1/policy.pt", "high-level tennis controller, not a low-level")]:
        with pytest.raises(UserError, match=message):
            require_tracker(path)
