import dataclasses

import numpy as np
import torch

from tennislab.control.demos import NEVER, MeetingRules, PretrainArgs, meeting_balls, meeting_pool, run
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
    moved, schedule, missing = meeting_balls(meeting_pool(pool, flight, 30.0, 12, MeetingRules(), 3.5), racket.numpy(), [[contact]])
    assert missing == 0 and len(moved.pos) == 1
    launch = int(schedule.frame[0, 0])
    assert 1 <= launch < contact and schedule.frame[0, 1] == NEVER and schedule.contact[0, 0] == 0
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

    from tennislab.control.aiming import AimRules
    from tennislab.control.policy import Controller

    out = tmp_path / "bc"
    aim = AimRules(timing_frames=(0,), wrist_rad=(-0.3, 0.0, 0.3), elbow_rad=(0.0,))
    summary = run(PretrainArgs(out=out, style="rh2", embedding=RH2_VAE, minutes=0.6, episode_frames=90, fit_iterations=3,
                               epochs=2, dagger_rounds=1, dagger_epochs=1, launch_pool=512, aim=True, aim_rules=aim, progress_bar=False))
    demos = summary["demonstrations"]
    assert demos["balls_met"] >= 1 and demos["expert_hit_rate"] >= 0.8, demos
    assert demos["aim"]["contacts"] >= demos["balls_met"] and demos["aim"]["aimed_in"] >= demos["aim"]["own_swing_in"]
    assert demos["aim"]["retimed"] == 0.0, "no timing candidates were given"
    assert np.isfinite(summary["clone"][-1]["train_action_mse"]) and summary["clone"][-1]["round"] == 1
    assert 0.0 <= demos["cloned_policy_hit_rate"] <= 1.0
    controller = Controller.load(out / "latest.pt")
    obs_size = controller.actor.obs_normalizer.mean.shape[0] if hasattr(controller.actor, "obs_normalizer") else 336
    action = controller.act(torch.zeros(3, obs_size))
    assert action.shape == (3, 35) and torch.isfinite(action).all()
    assert (out / "config.json").is_file() and (out / "summary.json").is_file()


def test_the_aim_search_plays_a_contact_exactly_as_the_environment_does():
    """contact_outcomes flies only the contact steps; the demonstration environment plays the whole
    clip. Where each return lands must agree, with and without correction offsets."""
    from tests.conftest import RH2_VAE

    from tennislab.control.aiming import AimRules, offset_actions
    from tennislab.control.demos import DemonstrationEnv, contact_outcomes, demonstration_task, expert_actions, play, replay
    from tennislab.embedding.rollout import MotionEmbedding
    from tennislab.motion.generator import generate_clips

    embedding = MotionEmbedding.load(RH2_VAE)
    clips = [c for c in generate_clips("rh2", 0.6, 0) if "_return_" in c.meta["name"]][:3]
    args = PretrainArgs(out=None, style="rh2", episode_frames=150)
    task = demonstration_task(args, len(clips))
    expert = expert_actions(embedding, task, clips, 3, 8, progress=False)
    assert sum(len(k) for k in expert.contacts) >= 2
    flight = ball_flight(task.surface, task.physics_hz)
    pool = sample_launches(1024, np.random.default_rng(0), dataclasses.replace(task.launch, physics_dt=1 / 360, toward=-1), flight)
    window = AimRules().window
    balls = meeting_pool(pool, flight, 30.0, 12, MeetingRules(), 3.5)
    for delta in (0.0, 0.3):
        offsets = [np.tile([delta, -delta, delta], (len(k), 1)) for k in expert.contacts]
        landed, landing = contact_outcomes(embedding, task, expert, np.arange(len(clips)), expert.contacts, offsets, balls, window)
        actions = offset_actions(expert.actions, expert.contacts, offsets, window, embedding.latent_dim)
        racket, root, rotations = replay(embedding, task, expert.start, actions)
        shifted = dataclasses.replace(expert, actions=actions, racket=racket, root=root, rotations=rotations)
        moved, schedule, _ = meeting_balls(balls, racket.numpy(), expert.contacts)
        played = play(DemonstrationEnv(embedding, task, expert.start, moved, schedule), shifted)
        clip_i, slot = np.nonzero(schedule.contact >= 0)
        assert len(clip_i) >= 2
        for b, s in zip(clip_i, slot):
            j = schedule.contact[b, s]
            assert landed[b][j] == played.outcome["in"][b, s]
            np.testing.assert_allclose(landing[b][j], played.outcome["landing"][b, s], atol=2e-3)


def test_restoring_the_contact_aim_brings_the_replayed_racket_to_the_clips():
    """The solved corrections must bring the replay's racket chord and orientation through each
    contact step nearer the clip's, change only those steps' corrections, and be what replays."""
    from tests.conftest import RH2_VAE

    from tennislab.control.demos import RestoreRules, demonstration_task, expert_actions, replay, restore_contact_aim
    from tennislab.embedding.rollout import MotionEmbedding
    from tennislab.motion.generator import generate_clips

    embedding = MotionEmbedding.load(RH2_VAE)
    clips = [c for c in generate_clips("rh2", 0.6, 0) if "_return_" in c.meta["name"]][:3]
    task = demonstration_task(PretrainArgs(out=None, style="rh2", episode_frames=150), len(clips))
    expert = expert_actions(embedding, task, clips, 3, 8, progress=False)
    restored, stats = restore_contact_aim(embedding, task, expert, clips, RestoreRules())
    assert stats["contacts"] == sum(len(k) for k in expert.contacts) >= 2
    assert stats["chord_relative_error"]["after"] < 0.5 * stats["chord_relative_error"]["before"]
    _, faced = restore_contact_aim(embedding, task, expert, clips, RestoreRules(face_weight=10.0))
    assert faced["face_error_deg"]["after"] < faced["face_error_deg"]["before"]
    assert faced["face_error_deg"]["after"] < 0.9 * stats["face_error_deg"]["after"], "the weights trade face against chord"
    latent = embedding.latent_dim
    changed = (restored.actions != expert.actions).any(-1)
    steps = {(b, k - d) for b, ks in enumerate(expert.contacts) for k in ks for d in (1, 2)}
    assert {tuple(i) for i in changed.nonzero().tolist()} <= steps and changed.any()
    assert torch.equal(restored.actions[..., :latent], expert.actions[..., :latent])
    racket, _, _ = replay(embedding, task, expert.start, restored.actions)
    assert torch.allclose(racket, restored.racket)


def test_physics_dagger_rounds_need_a_tracker(tmp_path):
    import pytest

    from tennislab.errors import UserError

    with pytest.raises(UserError, match="tracker"):
        run(PretrainArgs(out=tmp_path / "bc", physics_dagger_rounds=1, tracker=tmp_path / "missing.pt"))


def test_balls_met_in_physics_are_hit_by_the_simulated_expert(tmp_path):
    """The simulated racket is far from the kinematic one at contact; balls moved to meet the
    simulated one are hit when the expert plays in the physics world."""
    from tests.conftest import RH2_VAE

    summary = run(PretrainArgs(out=tmp_path / "bc", style="rh2", embedding=RH2_VAE, minutes=0.6, episode_frames=60, fit_iterations=2,
                               epochs=1, dagger_rounds=0, physics_dagger_rounds=0, launch_pool=512, meet_in="physics",
                               held_out_fraction=0.0, progress_bar=False))
    demos = summary["demonstrations"]
    assert demos["meet_in"] == "physics" and demos["physics_balls_met"] >= 1 and "expert_hit_rate" not in demos, demos
    assert demos["racket_gap_at_contact_m"] > 0.05, "the tracker does not reproduce the kinematic swing exactly"
    assert demos["expert_physics_hit_rate"] >= 0.8, demos
    assert summary["clone"][0]["rows"] == demos["frames"], "the first cloning learns from the physics play alone"


def test_each_world_meets_its_own_racket_and_physics_rounds_label_the_simulated_bodys_states(tmp_path):
    """A physics round plays the demonstrations with the low-level tracker in MuJoCo: the clone then
    sees simulated poses, whose every joint rotation varies (the kinematic data holds some still)."""
    from tests.conftest import RH2_VAE

    from tennislab.control.policy import Controller
    from tennislab.embedding.features import ROT6D

    summary = run(PretrainArgs(out=tmp_path / "bc", style="rh2", embedding=RH2_VAE, minutes=0.6, episode_frames=60, fit_iterations=2,
                               epochs=1, dagger_rounds=1, physics_dagger_rounds=1, dagger_epochs=1, launch_pool=512, meet_in="each",
                               held_out_fraction=0.0, progress_bar=False))
    demos = summary["demonstrations"]
    assert demos["expert_hit_rate"] >= 0.8 and demos["expert_physics_hit_rate"] >= 0.8, demos
    assert summary["clone"][0]["rows"] == 2 * demos["frames"], "the first cloning learns from both worlds' plays"
    assert [c["world"] for c in summary["clone"][1:]] == ["kinematic", "physics"]
    assert 0.0 <= summary["demonstrations"]["cloned_policy_physics_hit_rate"] <= 1.0
    std = Controller.load(tmp_path / "bc" / "latest.pt").actor.obs_normalizer._std[0, ROT6D]
    assert (std > 1e-4).all(), "every rotation feature of the simulated body moves"


def test_demonstrations_from_a_dataset_are_cut_before_their_first_invalid_frame(tmp_path):
    import pytest

    from tests.conftest import RH2_VAE

    from tennislab.errors import UserError
    from tennislab.motion.dataset import write_dataset
    from tennislab.motion.generator import generate_clips

    clips = [c for c in generate_clips("rh2", 0.6, 4) if "_return_" in c.meta["name"]]
    clips[0].valid[40:] = False  # as `imitate correct` marks a fall
    write_dataset(tmp_path / "demos", clips)
    args = PretrainArgs(out=tmp_path / "bc", style="rh2", embedding=RH2_VAE, demonstrations=tmp_path / "demos", episode_frames=60,
                        fit_iterations=1, epochs=1, dagger_rounds=0, launch_pool=256, progress_bar=False)
    demos = run(args)["demonstrations"]
    # a demonstration steps from its first frame through at most the task's 61 episode frames
    expected = (40 - 2) + sum(min(c.num_frames - 2, 61) for c in clips[1:])
    assert demos["clips"] == len(clips) and demos["frames"] == expected
    write_dataset(tmp_path / "lefty", generate_clips("lh2", 0.2, 4))
    with pytest.raises(UserError, match="holds lh2 motion, not only rh2"):
        run(dataclasses.replace(args, demonstrations=tmp_path / "lefty", out=tmp_path / "other"))


def test_own_play_rounds_clone_the_policy_on_its_own_swings_met_by_moved_balls(tmp_path):
    from tests.conftest import RH2_VAE

    out = tmp_path / "bc"
    # cloned well enough (40 epochs on 1 minute) that its own swings come down to where balls fly
    summary = run(PretrainArgs(out=out, style="rh2", embedding=RH2_VAE, minutes=1.0, episode_frames=120, fit_iterations=2,
                               epochs=40, dagger_rounds=0, dagger_epochs=1, launch_pool=512, self_rounds=1, self_episodes=8,
                               self_world="kinematic", held_out_fraction=0.0, progress_bar=False))
    own = summary["clone"][-1]
    assert own["own_play"] and own["cloned"] and own["world"] == "kinematic" and own["round"] == 1
    assert own["own_frames"] >= 8 * 120 and own["own_frames"] % 8 == 0, "8 episodes as long as a demonstration"
    assert own["rows"] == summary["clone"][0]["rows"] + own["own_frames"], "every frame of the own play is labelled with its own action"
    assert own["swings"] >= 8 and own["swings_without_ball"] < own["swings"], own
    assert own["relabelled_hit_rate"] >= 0.8, "a ball moved to meet the policy's own swing is hit when the swing is replayed"
    assert 0.0 <= own["launcher_hit_rate"] <= 1.0
    assert (out / "before_self.pt").is_file() and (out / "latest.pt").is_file()
