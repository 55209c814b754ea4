import dataclasses

import numpy as np
import pytest
import torch

from tennislab.control.balls import CONTACT_KEYS
from tennislab.control.demos import LabelledStates, Played
from tennislab.control.env import observation_size
from tennislab.control.policy import Controller
from tennislab.control.search import (AimWeights, Branches, RefineArgs, centred_ranks, face_labels, gradient_labels, own_launches, play_branches,
                                      run, select, with_anchor)
from tennislab.errors import UserError
from tennislab.eval.protocol import protocol_task
from tennislab.physics.launcher import LAUNCHERS
from tennislab.rl.vecenv import policy_observation


def synthetic_branches(hit, hit_step, ball_reward, closest, steps=10, offsets=None, hitting_step=None, landed_in=None,
                       bounce_error=None, right_spin=None, offset_on=None) -> Branches:
    n = len(hit)
    return Branches(obs=torch.zeros(n, steps, 4), actions=torch.zeros(n, steps, 2), reward=torch.zeros(n, steps),
                    offsets=torch.zeros(n, 2) if offsets is None else torch.as_tensor(offsets, dtype=torch.float32),
                    offset_on=torch.ones(n, steps, 2, dtype=torch.bool) if offset_on is None else torch.as_tensor(offset_on),
                    hitting_step=np.full(n, 5) if hitting_step is None else np.asarray(hitting_step),
                    hit=np.asarray(hit), hit_step=np.asarray(hit_step), ball_reward=np.asarray(ball_reward, float),
                    landed_in=np.zeros(n, bool) if landed_in is None else np.asarray(landed_in),
                    closest_m=np.asarray(closest, float),
                    bounce_error_m=np.full(n, np.inf) if bounce_error is None else np.asarray(bounce_error, float),
                    right_spin=np.zeros(n, bool) if right_spin is None else np.asarray(right_spin),
                    contact={key: np.full((n, 4 if key == "head_quat" else 3), np.nan) for key in CONTACT_KEYS}, target=np.zeros((n, 2)))


def test_the_best_branch_is_labelled_up_to_its_contact_and_the_rest_anchors_the_policy():
    result = synthetic_branches(
        # group 0: only branch 1 hits; group 1: the policy hits best; group 2: nobody hits; group 3: branch 2 returns nearer the target
        hit=[False, True, False, True, True, False, False, False, False, True, False, True],
        hit_step=[-1, 4, -1, 5, 5, -1, -1, -1, -1, 3, -1, 8],
        ball_reward=[0, 0.2, 0, 0.5, 0.3, 0, 0, 0, 0, 0.1, 0, 0.9],
        closest=[0.5, 0.0, 0.1, 0.0, 0.0, 0.4, 0.6, 0.3, 0.05, 0.0, 0.2, 0.0],
    )
    chosen = select(result, branches=3, tail_frames=2)
    assert chosen.improved.tolist() == [True, False, False, True]
    assert chosen.best_hit.tolist() == [True, True, False, True]
    assert np.flatnonzero(chosen.searched.any(1)).tolist() == [1, 11]
    assert chosen.searched[1].tolist() == [True] * 7 + [False] * 3, "contact at step 4 plus two tail frames"
    assert chosen.searched[11].all(), "the tail is cut at the last step"
    assert np.flatnonzero(chosen.anchor.any(1)).tolist() == [3, 6], "branch 0 of the groups nobody beat"
    assert chosen.anchor[3].all()


def test_gradient_labels_move_the_policys_own_actions_toward_the_better_offsets():
    offsets = [[0, 0], [1, 0], [0, 1], [0, 0], [-1, 0], [1, 0]]
    result = synthetic_branches(
        # group 0: the +x branch hits, the +y one comes nearer than the policy; group 1: all miss, -x comes nearest
        hit=[False, True, False, False, False, False], hit_step=[-1, 4, -1, -1, -1, -1], ball_reward=[0] * 6,
        closest=[0.6, 0.0, 0.3, 0.5, 0.1, 0.9], offsets=offsets, hitting_step=[5, 5, 5, 7, 7, 7],
    )
    result.actions[:] = torch.tensor([0.25, -0.5])
    labels, mask, move = gradient_labels(result, branches=3, step=2.0, tail_frames=1)
    # ranks: group 0 (-0.5, 0.5, 0), group 1 (0, 0.5, -0.5); weights divide by the sum of |ranks| (1)
    assert np.allclose(move, [[1.0, 0.0], [-1.0 - 1.0, 0.0]])
    assert torch.allclose(labels[0, 0], torch.tensor([1.25, -0.5])) and torch.allclose(labels[3, 2], torch.tensor([-1.75, -0.5]))
    assert torch.equal(labels[[1, 2, 4, 5]], result.actions[[1, 2, 4, 5]]), "only branch 0 is relabelled"
    # An offset applied only on some steps (a window) moves the labels only there.
    on = torch.ones(6, 10, 2, dtype=torch.bool)
    on[:, :3, 0] = False
    windowed = dataclasses.replace(result, offset_on=on)
    labels, _, _ = gradient_labels(windowed, branches=3, step=2.0, tail_frames=1)
    assert torch.allclose(labels[0, :3], result.actions[0, :3]) and torch.allclose(labels[0, 3], torch.tensor([1.25, -0.5]))
    assert np.flatnonzero(mask.any(1)).tolist() == [0, 3]
    assert mask[0].sum() == 7 and mask[3].sum() == 9, "up to the hitting point (step 5, 7) plus one tail frame"
    assert np.allclose(centred_ranks(np.array([[3.0, 1.0, 1.0, 0.0]])), [[0.5, 0.0, 0.0, -0.5]]), "tied scores share their mean rank"


def test_the_aim_score_ranks_returns_by_where_they_go_and_eq9_cannot_tell_them_apart():
    # a miss; hits: no bounce; out 12 m from the target; out 3 m away; in, wrong spin, 6 m away; in, asked spin, 6 m; in, asked spin, 1 m
    result = synthetic_branches(
        hit=[False, True, True, True, True, True, True], hit_step=[-1, 4, 4, 4, 4, 4, 4], ball_reward=[0, 0, 0, 0, 0, 0, 0.78],
        closest=[0.3, 0, 0, 0, 0, 0, 0], landed_in=[False, False, False, False, True, True, True],
        bounce_error=[np.inf, np.inf, 12.0, 3.0, 6.0, 6.0, 1.0], right_spin=[False, False, True, True, False, True, True])
    aim = result.score("aim")
    assert (np.diff(aim) > 0).all(), aim
    assert aim[0] == -0.3 and aim[1] == 1.0, "a return that never bounces scores as a bare hit"
    hit = result.score("hit")
    assert hit[1] == hit[2] == hit[3] == hit[4] == hit[5] == 1.0, "eq. 9 is ~0 for every return that is not near its target"
    result.offsets[1], result.offsets[5] = torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 0.0])
    move_hit = gradient_labels(result, branches=7, step=1.0, tail_frames=0, score_kind="hit")[2]
    move_aim = gradient_labels(result, branches=7, step=1.0, tail_frames=0, score_kind="aim")[2]
    assert abs(move_hit[0, 0]) < 1e-6, "under eq. 9 the never-bouncing and the landing-in returns tie"
    assert move_aim[0, 0] > 0.1, "the aim score moves toward the return that lands in"


def test_aim_weights_can_put_nearness_before_the_asked_spin():
    # in with the asked spin 6 m from the target; in with the other spin 1 m from it; out 0.5 m from it
    result = synthetic_branches(hit=[True] * 3, hit_step=[4] * 3, ball_reward=[0.0] * 3, closest=[0] * 3, landed_in=[True, True, False],
                                bounce_error=[6.0, 1.0, 0.5], right_spin=[True, False, True])
    spin_first = result.score("aim")
    assert spin_first[0] > spin_first[1] > spin_first[2]
    near_first = result.score("aim", AimWeights(spin=0.25, closeness=1.0, error_scale_m=2.0))
    assert near_first[1] > near_first[0] > near_first[2], "landing in still comes first"
    assert np.isclose(near_first[1], 2.0 + 1.0 / 1.5)
    with pytest.raises(UserError, match="aim weights"):
        AimWeights(error_scale_m=0.0)


def test_an_anchor_is_drawn_in_proportion_to_the_kept_rows_and_leaves_them_as_they_were():
    n, steps = 4, 5
    played = Played(obs=torch.arange(n * steps, dtype=torch.float32).reshape(n, steps, 1).expand(n, steps, 3).contiguous(),
                    reward=torch.ones(n, steps), outcome={})
    actions = torch.zeros(n, steps, 2)
    held = torch.zeros(n, dtype=torch.bool)
    kept = LabelledStates()
    searched = torch.zeros(n, steps, dtype=torch.bool)
    searched[0, :3] = True
    new_rows = kept.add(played, actions, searched, held, 0.9)
    anchor = np.zeros((n, steps), bool)
    anchor[2:] = True
    data, fresh = with_anchor(kept, new_rows, played, actions, anchor, held, 2.0, 0.9, np.random.default_rng(0))
    assert len(kept.obs) == 3, "the kept states are not extended by the anchor"
    assert len(data.obs) == 3 + 6 and fresh.all()
    assert torch.equal(data.obs[:3], kept.obs)
    drawn = data.obs[3:, 0].long()
    assert ((drawn >= 2 * steps) & (drawn < 4 * steps)).all(), "anchor rows come from the anchor steps only"
    assert len(set(drawn.tolist())) == 6


def test_every_launch_of_the_policys_play_is_kept(tiny):
    task = protocol_task(tiny, num_envs=2, balls=3, seed=5)
    launches, hit_rate = own_launches(tiny.actor, tiny.embedding, task)
    assert len(launches) == 6 and 0.0 <= hit_rate <= 1.0
    assert launches.state.features.shape == (6, 288) and (launches.state.features[:, 1] < 0).all(), "the player stands in its own half"
    assert (launches.ball.pos[:, 1] > 0).all() and (launches.ball.vel[:, 1] < 0).all(), "the balls come from the far side"
    assert launches.target.shape == (6, 2) and launches.topspin.shape == (6,)


def test_branches_replay_each_launch_exactly_and_only_offsets_tell_them_apart(tiny):
    task = protocol_task(tiny, num_envs=2, balls=2, seed=5)
    launches, _ = own_launches(tiny.actor, tiny.embedding, task)
    launches = launches.take(np.array([0, 3]))
    actions = tiny.embedding.latent_dim + 3
    same = play_branches(tiny.actor, tiny.embedding, task, launches, 3, torch.zeros(actions), torch.Generator().manual_seed(0))
    steps = same.obs.shape[1]
    assert steps > 20 and same.actions.shape == (6, steps, actions)
    for g in range(2):
        for b in (1, 2):
            assert torch.equal(same.obs[3 * g], same.obs[3 * g + b]) and same.closest_m[3 * g] == same.closest_m[3 * g + b]
    assert not torch.equal(same.obs[0, 0], same.obs[3, 0]), "two launches start from two states"
    varied = play_branches(tiny.actor, tiny.embedding, task, launches, 3, torch.full((actions,), 0.5), torch.Generator().manual_seed(0))
    assert torch.equal(varied.obs[::3], same.obs[::3]), "branch 0 is the policy itself"
    assert torch.equal(varied.obs[1:3, 0], same.obs[1:3, 0]), "every branch of a launch starts where it did"
    assert not torch.allclose(varied.obs[1, 5], same.obs[1, 5]), "an offset branch plays otherwise"
    with torch.no_grad():
        offset = varied.actions[1] - tiny.actor(policy_observation(varied.obs[1]))
    assert torch.allclose(offset, offset[:1].expand_as(offset), atol=1e-5), "one offset held over the whole approach"
    assert offset.abs().max() > 0.1
    assert ((varied.hit_step >= 0) == varied.hit).all()
    assert varied.offset_on.all(), "no windowed actions: every offset is on at every step"
    # Windowed actions (the last three) get their offset only around the ball's hitting point.
    windowed = torch.arange(actions) >= actions - 3
    part = play_branches(tiny.actor, tiny.embedding, task, launches, 3, torch.full((actions,), 0.5), torch.Generator().manual_seed(0),
                         windowed=windowed, window=(2, 1))
    with torch.no_grad():
        applied = part.actions[1] - tiny.actor(policy_observation(part.obs[1]))
    steps_on = (part.hitting_step[1] - 2 <= torch.arange(steps)) & (torch.arange(steps) <= part.hitting_step[1] + 1)
    assert steps_on.sum() == 4 and torch.equal(part.offset_on[1, :, -1], steps_on)
    assert torch.allclose(applied[steps_on, -3:], part.offsets[1, -3:].expand(4, 3), atol=1e-5)
    assert applied[~steps_on, -3:].abs().max() < 1e-5, "outside the window the turn's offset is off"
    assert torch.allclose(applied[:, :-3], part.offsets[1, :-3].expand(steps, actions - 3), atol=1e-5), "the rest is held"


def test_refine_writes_every_round_and_a_loadable_checkpoint(tiny_checkpoint, tmp_path):
    out = tmp_path / "refined"
    args = RefineArgs(policy=tiny_checkpoint, out=out, world="kinematic", rounds=2, sessions=2, session_balls=2, groups=3,
                      branches=3, epochs=1, progress_bar=False)
    summary = run(args)
    assert [r["round"] for r in summary["rounds"]] == [1, 2]
    for r in summary["rounds"]:
        assert r["groups"] == 3 and r["launches"] == 4
        assert 0.0 <= r["policy_hit_rate"] <= r["best_of_branches_hit_rate"] <= 1.0
        assert "fit" in r and r["labelled_rows"] > 0, "gradient labels: every round fits"
    for name in ("round_1.pt", "round_2.pt", "latest.pt", "summary.json", "config.json"):
        assert (out / name).is_file(), name
    refined = Controller.load(out / "latest.pt")
    assert refined.meta["refined"]["world"] == "kinematic" and refined.meta["init_from"]["path"] == str(tiny_checkpoint)
    assert refined.act(torch.zeros(1, observation_size(refined.task.forecast_frames))).shape == (1, 35)
    with pytest.raises(UserError, match="already holds"):
        run(args)
    best = run(dataclasses.replace(args, out=tmp_path / "best", labels="best", rounds=1))["rounds"][0]
    assert ("fit" in best) == (best["searched_rows"] > 0), "best labels fit only where a branch beat the policy"
    with pytest.raises(UserError, match="branches"):
        RefineArgs(policy=tiny_checkpoint, out=tmp_path / "x", branches=1)


def test_refine_can_give_a_policy_racket_turn_actions_that_start_at_zero(tiny_checkpoint, tmp_path):
    args = RefineArgs(policy=tiny_checkpoint, out=tmp_path / "turned", world="kinematic", rounds=1, sessions=2, session_balls=2,
                      groups=3, branches=3, epochs=1, progress_bar=False, racket_turn=True, latent_noise=0.0, correction_noise=0.0,
                      lr=0.0)
    run(args)
    after = Controller.load(args.out / "latest.pt")
    assert after.task.character.racket_turn and not Controller.load(tiny_checkpoint).task.character.racket_turn
    obs = torch.randn(4, observation_size(after.task.forecast_frames))
    acted = after.act(obs)
    assert acted.shape == (4, 38)
    assert torch.equal(acted[:, 35:], torch.zeros(4, 3)), "the turn starts at zero (and lr 0 leaves its zero weights)"
    again = run(dataclasses.replace(args, policy=args.out / "latest.pt", out=tmp_path / "again"))
    assert again["rounds"][0]["groups"] == 3, "a policy that has the turn keeps it"
    assert Controller.load(tmp_path / "again" / "latest.pt").act(obs).shape == (4, 38)
    with pytest.raises(UserError, match="racket-turn"):
        run(dataclasses.replace(args, out=tmp_path / "face", racket_turn=False, labels="face"))
    with pytest.raises(UserError, match="face_window"):
        dataclasses.replace(args, face_window=(-1, 0))


def test_face_labels_turn_the_racket_only_around_contacts_whose_solve_lands_in():
    from tests.control.test_face import FLIGHT, HEAD, contacts

    both = contacts([20.0, 60.0])
    contact = {k: np.stack([np.full(v.shape[1], np.nan), v[0], v[1], np.full(v.shape[1], np.nan)]) for k, v in both.items()}
    offsets = torch.zeros(4, 5)
    offsets[1, 0] = 0.5
    result = synthetic_branches(hit=[False, True, True, False], hit_step=[-1, 6, 4, -1], ball_reward=[0] * 4, closest=[0.3, 0, 0, 0.4],
                                offsets=offsets, hitting_step=[6, 6, 5, 5])
    result = dataclasses.replace(result, actions=torch.full((4, 10, 5), 0.1) + offsets[:, None], offset_on=torch.ones(4, 10, 5, dtype=torch.bool),
                                 contact=contact, target=np.array([[0.0, 9.0]] * 4))
    labels, mask, turned, solved = face_labels(result, branches=2, window=(1, 0), tail_frames=1, head=HEAD, flight=FLIGHT, turn_scale=0.5)
    assert solved.lands_in.tolist() == [True, False] and np.flatnonzero(turned.any(1)).tolist() == [1]
    own = torch.full((10, 5), 0.1)
    expected = own.clone()
    expected[5:7, 2:] += torch.as_tensor(solved.turn[0] / 0.5, dtype=torch.float32)
    assert torch.allclose(labels[1], expected), "the branch's own means, the turn moved on the contact's two steps"
    assert torch.allclose(labels[2], own), "no turn where the solve does not land in"
    assert turned[1].tolist() == [False] * 5 + [True, True] + [False] * 3
    assert mask[1].tolist() == [True] * 8 + [False] * 2, "a solved play up to its contact and the tail"
    assert mask[0].tolist() == [True] * 8 + [False] * 2 and mask[2].tolist() == [True] * 6 + [False] * 4, "branch 0 of each group"
    assert not mask[3].any()


def test_refine_on_rally_balls_ships_them_with_the_aims_and_the_protocol_stays_the_papers(tiny_checkpoint, tmp_path):
    args = RefineArgs(policy=tiny_checkpoint, out=tmp_path / "rally", world="kinematic", rounds=1, sessions=2, session_balls=2, groups=3,
                      branches=2, epochs=1, progress_bar=False, launcher="rally", aim_face=True, reach_ball=True)
    assert run(args)["rounds"][0]["launches"] == 4
    refined = Controller.load(args.out / "latest.pt")
    assert refined.task.launch == LAUNCHERS["rally"] and Controller.load(tiny_checkpoint).task.launch == LAUNCHERS["paper"]
    assert refined.task.character.constraints.aim_face and refined.task.character.constraints.reach_ball
    assert protocol_task(refined, 2, 2, seed=1).launch == LAUNCHERS["paper"], "its evaluation is the paper's"
    assert protocol_task(refined, 2, 2, seed=1, launch=LAUNCHERS["rally"]).launch == LAUNCHERS["rally"]
    again = dataclasses.replace(args, policy=args.out / "latest.pt", out=tmp_path / "again", launcher=None)
    run(again)
    assert Controller.load(again.out / "latest.pt").task.launch == LAUNCHERS["rally"], "unset: the balls it was trained on"
