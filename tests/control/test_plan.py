import dataclasses
import json

import numpy as np
import pytest
import torch

import tennislab.control.plan as plan_module
from tennislab.cli import main
from tennislab.control.plan import PlanConfig, PlanTally, SwingPlanner
from tennislab.control.env import TennisEnv
from tennislab.control.search import Launches, before_step, new_launches, own_launches, play_branches, play_state
from tennislab.errors import UserError
from tennislab.eval.protocol import protocol_task, run_sessions
from tennislab.rl.vecenv import policy_observation

from .test_search import synthetic_branches


def test_offsets_can_start_a_step_into_the_replay(tiny):
    task = protocol_task(tiny, num_envs=2, balls=1, seed=5)
    launches, _ = own_launches(tiny.actor, tiny.embedding, task)
    actions = tiny.embedding.latent_dim + 3
    late = play_branches(tiny.actor, tiny.embedding, task, launches.take(np.array([0])), 2, torch.full((actions,), 0.5),
                         torch.Generator().manual_seed(0), offset_from=1)
    with torch.no_grad():
        applied = late.actions[1] - tiny.actor(policy_observation(late.obs[1]))
    assert applied[0].abs().max() < 1e-5, "the launch step plays the policy's own action"
    assert torch.allclose(applied[1:], late.offsets[1].expand_as(applied[1:]), atol=1e-5) and late.offsets[1].abs().max() > 0.1
    assert not late.offset_on[1, 0].any() and late.offset_on[1, 1:].all()


@pytest.mark.parametrize(("world", "launched"), [("kinematic", False), ("kinematic", True), ("physics", True)])
def test_a_replay_starts_where_play_was_and_branch_0_plays_on_as_it_did(tiny, world, launched):
    """From play's state before the launch step, or (`launched`, as `eval` plans) just after it.
    In the physics world the replay's simulated body starts from play's (`BodySnapshot`)."""
    tiny = tiny.with_constraints(True, True)  # the aims' searches carry state from step to step too
    task = protocol_task(tiny, num_envs=1, balls=2, seed=5, world=world)
    env = TennisEnv(tiny.embedding, task)
    obs, seen, found = env.observe(), [], []
    for _ in range(env.max_episode_length):
        before, launched_before = before_step(env, obs)
        seen.append(obs.clone())
        obs, *_ = env.step(tiny.act(obs))
        envs, launches = new_launches(env, play_state(env, obs) if launched else before, launched_before)
        if len(envs):
            found.append((len(seen) - (0 if launched else 1), launches))
    (first, _), (second, launches) = found
    assert second > first, "the second ball, whose observation before launch holds the first one's target"
    replay = play_branches(tiny.actor, tiny.embedding, task, launches, 2, torch.zeros(env.num_actions), torch.Generator().manual_seed(0),
                           launched=launched)
    assert torch.equal(replay.obs[0, 0], seen[second][0])
    # The pose rebuilt from its features plays on as the play did, to float error.
    steps = min(replay.obs.shape[1], len(seen) - second)
    assert torch.allclose(replay.obs[0, 1:steps], torch.cat(seen[second + 1 : second + steps]), atol=1e-3)
    assert replay.hitting_step[0] == env.hit_frame[env.pick[0]] - int(launched)


def test_the_planner_holds_the_best_replays_offset_and_ties_go_to_the_policy(tiny, monkeypatch):
    task = protocol_task(tiny, num_envs=3, balls=1, seed=5)
    planner = SwingPlanner(tiny, task, PlanConfig(branches=3))
    offsets = torch.arange(6, dtype=torch.float32)[:, None].expand(6, 2)  # play i has offset i
    # Launch 0: its branch 2 lands in (best); launch 1: branches 0 and 1 miss equally near (a tie).
    fake = synthetic_branches(hit=[True, True, True, False, False, False], hit_step=[3, 3, 3, -1, -1, -1], ball_reward=[0.0] * 6,
                              closest=[0, 0, 0, 0.2, 0.2, 0.5], offsets=offsets, landed_in=[False, False, True, False, False, False])
    monkeypatch.setattr(plan_module, "play_branches", lambda *args, **kwargs: fake)
    planner.held = torch.zeros(3, 2)
    planner.plan(np.array([2, 0]), Launches(None, None, np.zeros((2, 2)), np.ones(2, bool)))
    assert planner.held[2].tolist() == [2.0, 2.0], "env 2 got launch 0's landing branch"
    assert planner.held[0].tolist() == [3.0, 3.0], "env 0 got launch 1's branch 0 (the policy) of the tie"
    assert planner.held[1].tolist() == [0.0, 0.0], "env 1 had no launch"
    assert (planner.tally.planned, planner.tally.forecast_hits, planner.tally.forecast_in) == (2, 1, 1)
    planner.release(np.array([True, False, False]))
    assert planner.held[0].abs().sum() == 0 and planner.held[2].abs().sum() > 0


def test_later_rounds_search_around_the_best_offset_of_the_balls_not_yet_in_and_keep_only_what_beats_it(tiny, monkeypatch):
    task = protocol_task(tiny, num_envs=3, balls=1, seed=5)
    launches, _ = own_launches(tiny.actor, tiny.embedding, task)
    planner = SwingPlanner(tiny, task, PlanConfig(branches=2, rounds=2, narrowing=0.25))
    planner.std, planner.held = torch.ones(2), torch.zeros(3, 2)
    rounds = [  # launch 0 lands in at once; launch 1 hits, then lands in; launch 2 hits, then only ties
        synthetic_branches(hit=[True, True, True, False, True, False], hit_step=[3, 3, 3, -1, 3, -1], ball_reward=[0.0] * 6,
                           closest=[0, 0, 0, 0.2, 0, 0.1], offsets=[[0, 0], [1, 1], [0, 0], [2, 2], [0, 0], [3, 3]],
                           landed_in=[False, True, False, False, False, False]),
        synthetic_branches(hit=[True] * 4, hit_step=[3] * 4, ball_reward=[0.0] * 4, closest=[0] * 4,
                           offsets=[[0, 0], [4, 4], [0, 0], [5, 5]], landed_in=[False, True, False, False]),
    ]
    seen = []

    def fake(actor, embedding, task, launches, branches, std, generator, **kwargs):
        seen.append((len(launches), std.clone(), kwargs["centre"]))
        return rounds[len(seen) - 1]

    monkeypatch.setattr(plan_module, "play_branches", fake)
    planner.plan(np.array([2, 0, 1]), launches.take(np.array([0, 1, 2])))
    (first_balls, first_std, first_centre), (second_balls, second_std, second_centre) = seen
    assert first_balls == 3 and first_centre is None
    assert second_balls == 2, "a ball whose best replay lands in is not replayed again"
    assert torch.equal(second_std, first_std * 0.25), "the second round narrows the noise"
    assert second_centre.tolist() == [[0.0, 0.0], [0.0, 0.0]], "round 2 searches around round 1's best of each launch"
    assert planner.held[2].tolist() == [1.0, 1.0], "launch 0 kept round 1's landing offset"
    assert planner.held[0].tolist() == [4.0, 4.0], "launch 1 took round 2's landing offset"
    assert planner.held[1].tolist() == [0.0, 0.0], "launch 2's tie kept round 1's best (the policy)"
    assert (planner.tally.planned, planner.tally.forecast_hits, planner.tally.forecast_in) == (3, 3, 2)


def test_later_rounds_can_replay_the_balls_already_in(tiny, monkeypatch):
    task = protocol_task(tiny, num_envs=3, balls=1, seed=5)
    launches, _ = own_launches(tiny.actor, tiny.embedding, task)
    planner = SwingPlanner(tiny, task, PlanConfig(branches=2, rounds=3, settle_m=0.0))
    planner.held = torch.zeros(3, 2)
    balls = []

    def all_in(actor, embedding, task, launches, branches, std, generator, **kwargs):
        balls.append(len(launches))
        n = 2 * len(launches)
        return synthetic_branches(hit=[True] * n, hit_step=[3] * n, ball_reward=[0.0] * n, closest=[0] * n, landed_in=[True] * n)

    monkeypatch.setattr(plan_module, "play_branches", all_in)
    planner.plan(np.arange(3), launches.take(np.arange(3)))
    assert balls == [3, 3, 3]


def test_later_rounds_replay_a_ball_until_it_lands_within_the_settling_distance(tiny, monkeypatch):
    task = protocol_task(tiny, num_envs=2, balls=1, seed=5)
    launches, _ = own_launches(tiny.actor, tiny.embedding, task)
    balls = []

    def in_at_1_and_3_m(actor, embedding, task, launches, branches, std, generator, **kwargs):
        balls.append(len(launches))
        n = 2 * len(launches)
        return synthetic_branches(hit=[True] * n, hit_step=[3] * n, ball_reward=[0.0] * n, closest=[0] * n, landed_in=[True] * n,
                                  bounce_error=([1.0, 1.0, 3.0, 3.0] if n == 4 else [3.0] * n))

    monkeypatch.setattr(plan_module, "play_branches", in_at_1_and_3_m)
    for settle_m, replayed in ((None, [2]), (2.0, [2, 1, 1]), (0.5, [2, 2, 2])):
        balls.clear()
        planner = SwingPlanner(tiny, task, PlanConfig(branches=2, rounds=3, settle_m=settle_m))
        planner.held = torch.zeros(2, 2)
        planner.plan(np.arange(2), launches.take(np.arange(2)))
        assert balls == replayed, (settle_m, balls)


def test_the_plan_config_refuses_a_negative_settling_distance():
    with pytest.raises(UserError, match="settle_m"):
        PlanConfig(branches=2, settle_m=-1.0)


def test_a_replay_search_can_centre_on_an_offset(tiny):
    task = protocol_task(tiny, num_envs=2, balls=1, seed=5)
    launches, _ = own_launches(tiny.actor, tiny.embedding, task)
    actions = tiny.embedding.latent_dim + 3
    centre = torch.full((1, actions), 0.7)
    result = play_branches(tiny.actor, tiny.embedding, task, launches.take(np.array([0])), 3, torch.full((actions,), 0.1),
                           torch.Generator().manual_seed(0), centre=centre)
    assert torch.equal(result.offsets[0], centre[0]), "branch 0 plays the centre"
    assert (result.offsets[1:] - centre).abs().max() < 0.6 and not torch.equal(result.offsets[1], centre[0])


def test_a_planner_without_noise_plays_exactly_as_the_policy(tiny):
    alone, _ = run_sessions(tiny, sessions=2, balls=2, batch=2, seed=7, keep=0, progress=False)
    tally = PlanTally()
    still = PlanConfig(branches=2, latent_noise=0.0, correction_noise=0.0)
    planned, _ = run_sessions(tiny, sessions=2, balls=2, batch=2, seed=7, keep=0, progress=False, plan=still, tally=tally)
    for column in ("hit", "hit_frame", "launch_frame", "bounce_in"):
        assert np.array_equal(alone[column], planned[column]), column
    assert np.allclose(alone["reaction_distance"], planned["reaction_distance"], equal_nan=True)
    assert tally.planned == 4, "every launched ball was planned"
    summary = tally.summary(still)
    assert summary["planned_balls"] == 4 and 0.0 <= summary["forecast_hit_rate"] <= 1.0


def test_plan_settings_are_checked(tiny, tmp_path):
    with pytest.raises(UserError, match="at least 2"):
        PlanConfig(branches=1)
    with pytest.raises(UserError, match="rounds"):
        PlanConfig(branches=4, rounds=0)


@pytest.mark.parametrize("world", ["kinematic", "physics"])
def test_eval_reports_what_the_planner_forecast(tiny_checkpoint, tmp_path, world):
    out = tmp_path / "eval"
    assert main(["eval", str(tiny_checkpoint), "--sessions", "2", "--balls", "1", "--batch", "2", "--records", "0", "--no-analyses",
                 "--plan.branches", "3", "--world", world, "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["world"] == world and metrics["plan"]["branches"] == 3 and metrics["plan"]["planned_balls"] == 2
    assert metrics["sessions"]["balls"] == 2



@pytest.mark.parametrize("world", ["kinematic", "physics"])
def test_a_rally_receivers_replays_play_on_as_the_rally_did(monkeypatch, world):
    """Both receivers of a rally plan: the shipped players (the untrained one returns nothing to
    hand on), both aims on. Planned without noise the rally plays as it does unplanned, and every
    replay starts from its receiver's state in its own frame (the far player's ball turned half a
    turn, its gaze on the ball it has just returned; in the physics world its simulated body) and
    plays on as the rally did."""
    from tennislab.control.policy import Controller, shipped_policy
    from tennislab.control.rally import Rally, RallyConfig

    near, far = (Controller.load(shipped_policy(style)).with_constraints(True, True) for style in ("rh1", "lh2"))
    cfg = RallyConfig(rallies=2, points=1, max_seconds=2.5, world=world)
    alone = Rally(near, far, cfg).play(progress=False)
    rally = Rally(near, far, dataclasses.replace(cfg, plan=PlanConfig(branches=2, latent_noise=0.0, correction_noise=0.0, turn_noise=0.0)))
    calls, seen = [], {}
    real_plan, real_act, real_branches = SwingPlanner.plan, SwingPlanner.act, plan_module.play_branches

    def spy_plan(planner, envs, launches):
        if len(envs):
            calls.append([rally.planners.index(planner), envs.copy(), rally.frame - 1])  # the step that handed the balls on
        real_plan(planner, envs, launches)

    def spy_branches(*args, **kwargs):
        calls[-1].append(real_branches(*args, **kwargs))
        return calls[-1][-1]

    def spy_act(planner, obs):
        seen[rally.planners.index(planner), rally.frame] = obs.clone()
        return real_act(planner, obs)

    monkeypatch.setattr(SwingPlanner, "plan", spy_plan)
    monkeypatch.setattr(SwingPlanner, "act", spy_act)
    monkeypatch.setattr(plan_module, "play_branches", spy_branches)
    planned = rally.play(progress=False)
    # a replay's body gets up where the rally's would (a far lh2 is left behind by its pose about once a ball)
    assert all(planner.task.fall_distance_m == cfg.fall_distance_m for planner in rally.planners)
    # In physics the rebuilt pose's float error (3e-5 a step into the replay) grows through the
    # tracker and the contacts, to 4e-3 some 45 steps on; a body not restored is off by metres.
    tolerance = 1e-3 if world == "kinematic" else 1e-2
    for column in ("hit", "hit_frame", "launch_frame", "hitter", "bounce_in"):
        assert np.array_equal(alone[column], planned[column]), column
    assert {player for player, *_ in calls} == {0, 1}, "the near player planned the feeds, the far one a return"
    for player, envs, start, result in calls:
        for j, court in enumerate(envs):
            branch = result.obs[2 * j]
            assert torch.equal(branch[0], seen[player, start][court]), "the replay starts from the receiver's observation"
            last = int(result.hit_step[2 * j]) if result.hit[2 * j] else len(branch) - 1
            # up to the contact step: the face aim's solve there turns float error into a mm or two of racket
            steps = [t for t in range(1, last) if (player, start + t) in seen]
            assert len(steps) >= 10
            played = torch.stack([seen[player, start + t][court] for t in steps])
            assert torch.allclose(branch[steps], played, atol=tolerance), f"player {player}'s replay on court {court} plays on as the rally did"
