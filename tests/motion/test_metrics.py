import numpy as np
import pytest
import torch

from tennislab.humanoid.skeleton import FOOT_JOINTS, rest_positions
from tennislab.motion.metrics import foot_sliding, jitter


def _standing(frames: int) -> np.ndarray:
    return np.repeat(rest_positions()[None], frames, axis=0)


def test_jitter_of_a_cubic_trajectory_is_its_third_derivative():
    fps = 30.0
    t = np.arange(20) / fps
    pos = _standing(20)
    pos[:, :, 0] += 50.0 * t[:, None] ** 3  # d3/dt3 = 300 m/s^3 on every joint
    assert jitter(pos, fps) == pytest.approx(0.3)
    assert jitter(_standing(20), fps) == pytest.approx(0.0)
    batch = np.stack([pos, _standing(20)])
    np.testing.assert_allclose(jitter(batch, fps), [0.3, 0.0], atol=1e-9)
    assert float(jitter(torch.as_tensor(batch), fps)[0]) == pytest.approx(0.3)


def test_foot_sliding_counts_only_grounded_feet():
    pos = _standing(11)
    assert foot_sliding(pos) == pytest.approx(0.0)
    glide = pos.copy()
    glide[:, :, 1] += 0.01 * np.arange(11)[:, None]  # whole body glides 1 cm per frame
    assert foot_sliding(glide) == pytest.approx(1.0)
    airborne = glide.copy()
    airborne[:, :, 2] += 0.2  # same glide while in the air: no contact, nothing slides
    assert np.isnan(foot_sliding(airborne))
    one_foot = glide.copy()
    left = [j for j in FOOT_JOINTS if j in (7, 10)]
    one_foot[:, left, 2] += 0.2  # left foot lifted, right still sliding
    np.testing.assert_allclose(foot_sliding(np.stack([one_foot, pos])), [1.0, 0.0])
    assert float(foot_sliding(torch.as_tensor(glide))) == pytest.approx(1.0)


def test_stats_skip_lost_frames_and_pool_clips():
    from tennislab.motion.clip import MotionClip
    from tennislab.motion.stats import motion_stats

    still = np.tile([1.0, 0.0, 0.0, 0.0], (20, 24, 1))
    standing = rest_positions()[0, 2]  # pelvis height with the soles on the ground
    glide = MotionClip(fps=30, root_pos=np.c_[np.zeros(20), 0.01 * np.arange(20), np.full(20, standing)], rotations=still)
    lost = MotionClip(fps=30, root_pos=np.tile([0.0, 0.0, standing], (20, 1)), rotations=still.copy())
    lost.valid[5:8] = False
    lost.rotations[5:8] = np.nan
    stats = motion_stats([glide, lost])
    assert stats.clips == 2 and stats.frames == 40
    assert np.isfinite(stats.jitter_1e3_m_s3) and stats.jitter_1e3_m_s3 == pytest.approx(0.0, abs=1e-9)
    # glide slides 1 cm on 19 frame pairs, the still clip 0 cm on its 15 valid pairs
    assert stats.foot_sliding_cm == pytest.approx(19 / (19 + 15))


def test_joint_turn_rates_measure_the_turn_whatever_the_quaternion_sign():
    from tennislab.humanoid.skeleton import JOINT_INDEX
    from tennislab.motion.clip import MotionClip
    from tennislab.motion.metrics import joint_turn_rates
    from tennislab.motion.stats import motion_stats

    fps, rate = 30.0, 6.0  # rad/s about z
    angle = rate * np.arange(10) / fps
    rotations = np.tile([1.0, 0.0, 0.0, 0.0], (10, 24, 1))
    elbow = JOINT_INDEX["R_Elbow"]
    rotations[:, elbow] = np.c_[np.cos(angle / 2), np.zeros(10), np.zeros(10), np.sin(angle / 2)]
    rotations[4, elbow] *= -1.0  # the same rotation
    turns = joint_turn_rates(rotations, fps)
    assert turns.shape == (9, 23)
    assert np.allclose(turns[:, elbow - 1], rate) and np.allclose(np.delete(turns, elbow - 1, axis=1), 0.0, atol=1e-6)
    stats = motion_stats([MotionClip(fps=fps, root_pos=np.zeros((10, 3)), rotations=rotations)])
    assert stats.joint_turn_max_rad_s == pytest.approx(rate) and stats.joint_turn_max_joint == "R_Elbow"
