import numpy as np

from tennislab.motion.filters import moving_average


def test_moving_average_is_centred_keeps_length_and_holds_edges():
    x = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 6.0])
    out = moving_average(x, 3)
    assert out.shape == x.shape
    np.testing.assert_allclose(out, [0.0, 1.0, 1.0, 1.0, 2.0, 4.0])


def test_moving_average_filters_each_column_alike():
    rng = np.random.default_rng(0)
    xy = rng.normal(size=(20, 2))
    out = moving_average(xy, 4)
    for k in range(2):
        np.testing.assert_allclose(out[:, k], moving_average(xy[:, k], 4))
    np.testing.assert_array_equal(moving_average(xy, 1), xy)
