"""The racket reach: the head moved onto a ball it would just miss."""

import numpy as np
import torch

from tennislab.control.balls import INCOMING
from tennislab.control.face import sweep_ahead
from tennislab.control.reach import BallReach, closest_approach, reach_balls
from tests.control.test_face import DT, SUBSTEPS, _swing, _turned

ROOT_XY = np.tile([0.5, -12.5], (3, 1))


def _shifted_sweep(c0, q, c1, applied):
    def sweep(shift):
        applied.append(shift.copy())
        return sweep_ahead(c0, q, c1 + shift, _turned(q, np.zeros((3, 3))), SUBSTEPS)
    return sweep


def test_closest_approach_finds_the_nearest_substep_and_the_offset_there():
    path = np.zeros((4, 2, 3))
    path[:, 0, 0] = [3.0, 2.0, 1.0, 0.0]
    path[:, 1] = np.nan  # no ball
    centres = np.zeros((4, 2, 3))
    centres[:, 0, 1] = 0.5
    gap, at, offset = closest_approach(path, centres)
    assert at[0] == 3 and np.isclose(gap[0], 0.5) and np.allclose(offset[0], [0.0, -0.5, 0.0])
    assert np.isinf(gap[1]) and np.allclose(offset[1], 0.0)


def test_the_reach_moves_a_head_that_passes_just_above_its_ball_onto_it():
    """A head passing 0.4 m above the ball misses it; the reach shifts it down (within its limit)
    so that the same frame meets the ball, a head 2 m away is left alone, and the last sweep
    applied the shifts returned."""
    balls, (c0, q, c1), _ = _swing(20.0)
    lift = np.array([[0.0, 0.0, 0.4], [0.0, 0.0, 0.4], [0.0, 0.0, 2.0]])
    applied = []
    sweep = _shifted_sweep(c0 + lift, q, c1 + lift, applied)
    missed, _, _ = balls.probe(*sweep(np.zeros((3, 3))), DT)
    assert not missed.any()
    shift = reach_balls(balls, sweep, DT, np.zeros((3, 3)), SUBSTEPS)
    assert np.array_equal(applied[-1], shift)
    assert np.linalg.norm(shift, axis=1)[:2].max() <= BallReach().max_shift_m + 1e-9 and (shift[:2, 2] < -0.2).all()
    assert not shift[2].any(), "a ball 2 m away is out of reach"
    centres, quats = sweep(shift)
    hit = balls.fly_frame(centres[: SUBSTEPS + 1], quats[: SUBSTEPS + 1], DT, ROOT_XY, np.full(3, "forehand"))
    assert hit[:2].all() and not hit[2]


def test_a_held_reach_is_let_go_when_no_ball_comes():
    balls, (c0, q, c1), _ = _swing(20.0)
    balls.state[:] = INCOMING + 1  # no ball coming
    held = np.array([[0.0, 0.0, -0.3], [0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    shift = reach_balls(balls, _shifted_sweep(c0, q, c1, []), DT, held, SUBSTEPS)
    assert np.allclose(shift, held * BallReach().release)


def test_a_shifted_racket_moves_its_head_centre_and_keeps_its_face(embedding):
    from tennislab.control.character import KinematicCharacter

    character = KinematicCharacter(embedding, 2)
    character.reset(torch.arange(2), embedding.start_poses[:2].clone())
    frame = character.step(torch.zeros(2, embedding.latent_dim), torch.zeros(2, 3), torch.full((2, 3), float("nan")))
    centre, quat = frame.racket_centre.clone(), frame.racket_quat.clone()
    shift = torch.tensor([[0.0, 0.0, -0.15], [0.0, 0.0, 0.0]])
    moved = character.turn_stepped_racket(torch.zeros(2, 3), shift)
    assert torch.allclose(moved.racket_centre, centre + shift, atol=1e-4)
    assert (torch.abs((moved.racket_quat * quat).sum(-1)) > 1 - 1e-5).all(), "the face keeps its orientation"
    assert torch.equal(moved.rotations[1], frame.rotations[1]), "a row with no shift is left exactly"


def test_the_env_plays_the_reachs_shift_and_holds_it(embedding, monkeypatch):
    """With `reach_ball` on, the environment gives the reach a sweep of its character's racket
    moved by each shift, plays the shifted frame and holds the shift for the next frame."""
    import dataclasses

    import tennislab.control.env as env_module
    from tennislab.control.env import TennisEnv, stage_task

    task = stage_task(1, num_envs=2, launch_pool=8, stagger_episodes=False)
    constraints = dataclasses.replace(task.character.constraints, reach_ball=True)
    env = TennisEnv(embedding, dataclasses.replace(task, character=dataclasses.replace(task.character, constraints=constraints)))
    env.step(torch.zeros(2, env.num_actions))
    wanted = np.array([[0.0, 0.0, -0.1], [0.0, 0.0, 0.0]])
    seen = {}

    def reach(balls, sweep, dt, held, substeps, cfg):
        seen["held"], seen["substeps"] = held.copy(), substeps
        seen["plain"] = sweep(np.zeros((2, 3)))[0][substeps].copy()
        sweep(wanted)
        return wanted

    monkeypatch.setattr(env_module, "reach_balls", reach)
    env.step(torch.zeros(2, env.num_actions))
    played = env.player_frame.racket_centre.double().numpy()
    assert seen["substeps"] == env.substeps and not seen["held"].any()
    assert np.allclose(played, seen["plain"] + wanted, atol=1e-4), "the shifted frame is played"
    assert np.array_equal(env.ball_shift, wanted)
    env.step(torch.zeros(2, env.num_actions))
    assert np.array_equal(seen["held"], wanted), "the next frame starts from the shift taken"
