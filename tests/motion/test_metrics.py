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
