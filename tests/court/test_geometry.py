import numpy as np

from tennislab.court import geometry as g


def test_net_height_is_914_mm_at_the_centre_and_1_07_m_at_the_posts_and_sags_between():
    assert np.isclose(g.net_height(0.0), 0.914)
    assert np.isclose(g.net_height(g.NET_POST_X), 1.07) and np.isclose(g.net_height(-g.NET_POST_X), 1.07)
    xs = np.linspace(0, g.NET_POST_X, 50)
    assert np.all(np.diff(g.net_height(xs)) > 0)  # rises monotonically toward the posts
    assert g.net_height(g.NET_POST_X + 0.01) == 0.0  # no net beyond the posts


def test_in_singles_uses_outer_line_edges_and_the_right_half():
    side_far = +1
    assert g.in_singles(np.array([4.115, 11.885]), side_far)  # on the corner lines: in
    assert not g.in_singles(np.array([4.12, 5.0]), side_far)
    assert not g.in_singles(np.array([0.0, 11.9]), side_far)
    assert not g.in_singles(np.array([0.0, -5.0]), side_far)  # the other half
    assert g.in_singles(np.array([0.0, -5.0]), -1)
    pts = np.array([[0.0, 3.0], [5.0, 3.0], [0.0, -3.0]])
    np.testing.assert_array_equal(g.in_singles(pts, np.array([1, 1, 1])), [True, False, False])


def test_service_boxes_split_at_the_centre_line_and_end_at_the_service_line():
    assert g.in_service_box(np.array([1.0, 6.4]), 1, 1)
    assert not g.in_service_box(np.array([1.0, 6.5]), 1, 1)
    assert not g.in_service_box(np.array([-1.0, 3.0]), 1, 1)
    assert g.in_service_box(np.array([-1.0, -3.0]), -1, -1)


def test_court_lines_and_keypoints_sit_on_itf_dimensions():
    lines = {line.name: line for line in g.court_lines()}
    base = lines["far_baseline"]
    assert np.isclose(base.start[1] + base.width / 2, g.BASELINE_Y)  # outer edge on the dimension
    side = lines["right_singles_sideline"]
    assert np.isclose(side.start[0] + side.width / 2, g.SINGLES_HALF_WIDTH)
    kp = g.court_keypoints()
    assert kp.shape == (14, 3) and np.allclose(kp[:, 2], 0.0)
    assert np.allclose(np.abs(kp[:4, :2]), [g.DOUBLES_HALF_WIDTH, g.BASELINE_Y])
