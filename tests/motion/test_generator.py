"""The generated tennis motion library: contact accuracy, feet, labels, styles, reproducibility."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tennislab.errors import UserError
from tennislab.humanoid.racket import RacketConfig, dominant_wrist, racket_head_in_wrist
from tennislab.humanoid.skeleton import JOINT_INDEX, joint_offsets
from tennislab.kinematics.fk import forward_kinematics
from tennislab.kinematics.rotations import quat_apply
from tennislab.motion.clip import STROKES
from tennislab.motion.dataset import load_dataset
from tennislab.motion.generator import GRIPS, GenerateArgs, generate_clips, run
from tennislab.motion.generator.footwork import leg_ik, min_jerk, two_bone_ik
from tennislab.motion.generator.plan import MAX_RUN_ACCELERATION, MAX_RUN_SPEED, max_move, rest_position
from tennislab.motion.metrics import foot_sliding, pelvis_run_terms
from tennislab.motion.phase import phase_labels

MINUTES = 0.25


@pytest.fixture(scope="module", params=["rh1", "rh2", "lh2"])
def generated(request):
    clips = list(generate_clips(request.param, MINUTES, seed=3))
    return request.param, clips


def _racket_head(clip, style):
    pos, rot = forward_kinematics(torch.as_tensor(clip.root_pos), torch.as_tensor(clip.rotations), joint_offsets(clip.shape))
    centre, normal, _ = racket_head_in_wrist(RacketConfig(), clip.handedness, GRIPS[style], clip.shape)
    wrist = dominant_wrist(clip.handedness)
    head = pos[:, wrist] + quat_apply(rot[:, wrist], torch.as_tensor(centre).expand(len(pos), 3))
    return pos.numpy(), head.numpy()


def test_racket_head_meets_the_ball_at_the_contact_frame(generated):
    style, clips = generated
    misses = []
    for clip in clips:
        _, head = _racket_head(clip, style)
        for c in clip.contacts:
            if c.own:
                misses.append(np.linalg.norm(head[c.frame] - np.array(c.position)))
    assert len(misses) >= 3
    assert max(misses) < 0.05, f"racket head misses the asked contact by up to {max(misses):.3f} m"


def test_swings_are_fast_at_contact_and_slow_before(generated):
    style, clips = generated
    fast, idle = [], []
    for clip in clips:
        _, head = _racket_head(clip, style)
        speed = np.linalg.norm(head[2:] - head[:-2], axis=-1) * clip.fps / 2
        for c in clip.contacts:
            if c.own and c.stroke == "forehand":
                fast.append(speed[c.frame - 1])
        idle.append(np.median(speed))
    assert fast, "no forehand generated"
    assert 20.0 < np.mean(fast) < 45.0, f"forehand racket speed at contact {np.mean(fast):.1f} m/s"
    assert np.mean(idle) < 3.0


def test_planted_feet_do_not_slide_and_stay_on_the_ground(generated):
    _, clips = generated
    for clip in clips:
        pos, _ = _racket_head(clip, "rh1" if clip.handedness == "right" else "lh2")
        assert foot_sliding(pos, clip.shape) < 0.3
        ankles = pos[:, [JOINT_INDEX["L_Ankle"], JOINT_INDEX["R_Ankle"]], 2]
        assert ankles.min() > 0.05  # never through the floor
        assert pos[:, JOINT_INDEX["Head"], 2].min() > 1.1  # crouches, never collapses


def test_the_pelvis_runs_and_stops_within_human_limits(generated):
    """The library once asked for 14 m/s dashes and 6 g stops, which no simulated body follows."""
    _, clips = generated
    terms = [pelvis_run_terms(clip.root_pos, clip.fps) for clip in clips]
    speed, acceleration = (np.concatenate(parts) for parts in zip(*terms))
    assert speed.max() <= MAX_RUN_SPEED
    # Moves at the limit read a little over it in 30 fps differences, and solved hitting positions
    # can leave no wait that meets both runs exactly (a little over again).
    assert np.percentile(acceleration, 99) <= 1.1 * MAX_RUN_ACCELERATION
    assert acceleration.max() <= 1.4 * MAX_RUN_ACCELERATION


@pytest.mark.parametrize("seconds", [0.3, 0.6, 1.0, 2.5])
def test_the_longest_move_in_a_time_meets_one_limit_and_breaks_neither(seconds):
    t = np.linspace(0.0, seconds, 20001)
    path = min_jerk(np.array([0.0, seconds]), np.array([0.0, max_move(seconds)]), t)
    speed = np.gradient(path, t)
    acceleration = np.gradient(speed, t)
    ratios = np.abs(speed).max() / MAX_RUN_SPEED, np.abs(acceleration).max() / MAX_RUN_ACCELERATION
    assert max(ratios) == pytest.approx(1.0, abs=2e-3)
    assert min(ratios) <= 1.0 + 2e-3


def test_the_wait_between_shots_is_the_nearest_point_both_runs_reach():
    goal = np.array([0.0, -14.0])
    reaches = [(np.array([2.0, -12.0]), 1.0), (np.array([-1.2, -12.2]), 0.8)]
    wait = rest_position(goal, reaches)
    radii = [max_move(seconds) for _, seconds in reaches]
    grid = np.stack(np.meshgrid(np.linspace(-3, 3, 601), np.linspace(-15, -9, 601)), axis=-1).reshape(-1, 2)
    inside = np.all([np.linalg.norm(grid - c, axis=1) <= r for (c, _), r in zip(reaches, radii)], axis=0)
    assert inside.any()
    best = grid[inside][np.argmin(np.linalg.norm(grid[inside] - goal, axis=1))]
    for (centre, _), radius in zip(reaches, radii):
        assert np.linalg.norm(wait - centre) <= radius + 1e-6
    assert np.linalg.norm(wait - goal) <= np.linalg.norm(best - goal) + 1e-6
    np.testing.assert_allclose(wait, best, atol=0.02)
    np.testing.assert_allclose(rest_position(goal, [(goal + 0.1, 1.0)]), goal)  # reachable: wait at the goal
    # Runs too short to meet: both overshoot their limit by the same factor.
    far = [(np.array([2.0, -12.0]), 0.5), (np.array([-1.2, -12.2]), 0.4)]
    wait = rest_position(goal, far)
    overshoot = [np.linalg.norm(wait - c) / max_move(t) for c, t in far]
    assert overshoot[0] == pytest.approx(overshoot[1]) and overshoot[0] > 1.0


def test_labels_cover_strokes_and_give_a_phase(generated):
    style, clips = generated
    strokes = {c.stroke for clip in clips for c in clip.contacts if c.own}
    assert strokes <= set(STROKES) and {"forehand", "backhand"} <= strokes
    for clip in clips:
        assert clip.source == "generated" and clip.player == f"gen-{style}"
        assert clip.handedness == ("left" if style == "lh2" else "right")
        assert clip.backhand == ("one" if style == "rh1" else "two")
        theta, known = phase_labels(clip.num_frames, clip.contacts, clip.fps)
        for c in clip.contacts:
            if c.own and known[c.frame]:
                assert theta[c.frame] == pytest.approx(np.pi)
        assert any(not c.own for c in clip.contacts)


def test_forehands_are_on_the_racket_side(generated):
    style, clips = generated
    side = -1.0 if style == "lh2" else 1.0
    for clip in clips:
        for c in clip.contacts:
            if c.own and c.stroke in ("forehand", "backhand"):
                lateral = (c.position[0] - clip.root_pos[c.frame, 0]) * side
                assert (lateral > 0.2) == (c.stroke == "forehand")


def test_same_seed_same_motion_other_seed_other_motion():
    a = next(generate_clips("rh2", 0.05, seed=11))
    b = next(generate_clips("rh2", 0.05, seed=11))
    c = next(generate_clips("rh2", 0.05, seed=12))
    np.testing.assert_array_equal(a.rotations, b.rotations)
    assert a.contacts == b.contacts
    assert a.num_frames != c.num_frames or not np.allclose(a.root_pos, c.root_pos)


def test_two_bone_ik_reaches_targets_exactly():
    rng = np.random.default_rng(0)
    n = 64
    upper, lower = np.array([0.26, 0.0, 0.0]), np.array([0.3, 0.02, 0.0])
    base = rng.normal(size=(n, 3))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    target = base + direction * rng.uniform(0.1, 0.5, size=(n, 1))
    parent = np.broadcast_to(np.eye(3), (n, 3, 3))
    up_local, hinge = two_bone_ik(base, parent, upper, lower, np.array([0.0, 0.0, 1.0]), 1.0, target, rng.normal(size=(n, 3)))
    end = base + np.einsum("nij,nj->ni", up_local, upper + np.einsum("nij,j->ni", hinge, lower))
    np.testing.assert_allclose(end, target, atol=1e-9)


def test_leg_ik_bends_the_knee_forward_over_the_toes():
    offsets = joint_offsets()
    hip = np.array([[0.1, 0.0, 0.8]])
    ankle = np.array([[0.1, 0.05, 0.08]])
    hip_m, knee_m, _ = leg_ik(hip, np.eye(3)[None], ankle, np.zeros(1), offsets, "R")
    knee = hip[0] + hip_m[0] @ offsets[JOINT_INDEX["R_Knee"]]
    assert knee[1] > 0.1  # the knee juts toward the toes (+y), not backward


def test_cli_writes_a_dataset_and_refuses_bad_input(tmp_path):
    out = tmp_path / "lib"
    run(GenerateArgs(out=out, style="lh2", minutes=0.05, seed=1))
    data = load_dataset(out)
    assert len(data) >= 1 and data.entries[0].style == "lh2" and (out / "config.json").is_file()
    with pytest.raises(UserError, match="not empty"):
        run(GenerateArgs(out=out, style="lh2", minutes=0.05))
    with pytest.raises(UserError, match="positive"):
        run(GenerateArgs(out=tmp_path / "other", minutes=0.0))
    with pytest.raises(UserError, match="unknown style"):
        generate_clips("rh3", 1.0)
    assert not (tmp_path / "other").exists()
