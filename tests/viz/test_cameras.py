"""Cameras: conventions, presets, and a projection matrix that matches MuJoCo's render to a
fraction of a pixel."""

import numpy as np
import pytest

from tennislab.court.geometry import BASELINE_Y, DOUBLES_HALF_WIDTH
from tennislab.errors import UserError
from tennislab.video.projection import project
from tennislab.viz.cameras import (
    CAMERA_PRESETS,
    Camera,
    broadcast_camera,
    camera_preset,
    far_end_camera,
    intrinsics,
    orbit_camera,
    orbit_path,
    projection_matrix,
    track,
)
from tennislab.viz.render import SceneRenderer


@pytest.mark.parametrize("name", sorted(CAMERA_PRESETS))
def test_presets_are_upright_rotations_centred_on_their_target(name):
    cam = camera_preset(name)
    rot = cam.rotation()
    assert np.allclose(rot @ rot.T, np.eye(3), atol=1e-12) and np.linalg.det(rot) == pytest.approx(1.0)
    assert rot[1, 2] < 0  # image "down" points down in the world: no upside-down views
    assert rot[0, 2] == pytest.approx(0.0, abs=1e-12)  # no roll
    u, v = project(projection_matrix(cam, 640, 360), np.asarray(cam.target))
    assert (u, v) == pytest.approx((319.5, 179.5))


def test_broadcast_view_sees_the_whole_court_from_behind_the_near_baseline():
    cam = broadcast_camera()
    assert cam.position[1] < -BASELINE_Y - 20 and cam.position[2] > 8
    d, b = DOUBLES_HALF_WIDTH, BASELINE_Y
    corners = np.array([[-d, -b, 0], [d, -b, 0], [-d, b, 0], [d, b, 0]])
    uv = project(projection_matrix(cam, 1280, 720), corners)
    assert np.all((uv > 0) & (uv < [1280, 720]))
    assert uv[0, 1] > uv[2, 1]  # near baseline lower in the image than the far one
    assert uv[0, 0] < uv[1, 0]  # x to the right
    far = project(projection_matrix(far_end_camera(), 1280, 720), corners)
    assert far[0, 1] < far[2, 1] and far[0, 0] > far[1, 0]  # the mirror view


def test_orbit_angles_round_trip():
    cam = orbit_camera(target=(1.0, 2.0, 0.5), distance=20.0, azimuth_deg=37.0, elevation_deg=-22.0)
    assert cam.azimuth_deg == pytest.approx(37.0)
    assert cam.elevation_deg == pytest.approx(-22.0)
    assert cam.distance == pytest.approx(20.0)


def test_orbit_path_circles_the_target_from_the_given_view():
    start = broadcast_camera()
    path = orbit_path(start, 4, sweep_deg=180.0)
    assert np.allclose(path[0].position, start.position) and path[0].fovy_deg == start.fovy_deg
    for cam, az in zip(path, [0.0, 45.0, 90.0, 135.0]):
        assert cam.target == pytest.approx(start.target)
        assert cam.distance == pytest.approx(start.distance)
        assert cam.elevation_deg == pytest.approx(start.elevation_deg)
        assert (cam.azimuth_deg - start.azimuth_deg) % 360.0 == pytest.approx(az)


def test_tracking_keeps_the_view_and_moves_with_the_point():
    cam = broadcast_camera()
    points = np.array([[1.0, -10.0, 0.0], [-2.0, 3.0, 1.0]])
    moved = track(cam, points)
    for c, p in zip(moved, points):
        assert c.target == pytest.approx(tuple(p))
        assert np.allclose(np.subtract(c.target, c.position), np.subtract(cam.target, cam.position))
        assert np.allclose(c.rotation(), cam.rotation())


def test_points_behind_the_camera_project_to_nan():
    cam = broadcast_camera()
    behind = np.asarray(cam.position) - 5 * cam.forward
    assert np.isnan(project(projection_matrix(cam, 64, 36), behind)).all()


@pytest.mark.parametrize("position, target, fovy", [
    ((0, 0, 5), (0, 0, 5), 40), ((0, 0, 10), (0, 0, 0), 40), ((0, -10, 5), (0, 0, 0), 0), ((np.nan, 0, 0), (0, 0, 0), 40),
])
def test_degenerate_cameras_are_user_errors(position, target, fovy):
    with pytest.raises(UserError):
        Camera(position, target, fovy)


@pytest.mark.parametrize("camera", [broadcast_camera(), orbit_camera(azimuth_deg=33.0, elevation_deg=-40.0, distance=25.0)],
                         ids=["broadcast", "orbit"])
@pytest.mark.parametrize("size", [(320, 180), (161, 91)], ids=["even", "odd"])
def test_projection_matches_the_rendered_pixel(marker_model, camera, size):
    """A red sphere ~5 px in radius: its rendered centroid is where projection_matrix puts its centre.

    A half-pixel slip in the convention (pixel centres vs corners) or a wrong field of view would
    show as an error of 0.5 px or more."""
    width, height = size
    P = projection_matrix(camera, width, height)
    focal = intrinsics(camera, width, height)[0, 0]
    rng = np.random.default_rng(1)
    rows, cols = np.mgrid[:height, :width]
    errors = []
    with SceneRenderer(marker_model, width, height, shadows=False) as renderer:
        for point in np.c_[rng.uniform(-4, 4, 6), rng.uniform(-10, 10, 6), rng.uniform(0, 2.5, 6)]:
            depth = (P @ np.r_[point, 1.0])[2]
            marker_model.geom_size[0, 0] = 5.0 * depth / focal
            image = renderer.render(camera, mocap_pos=point[None]).astype(float)
            weight = np.clip(image[..., 0] - image[..., 1], 0, None)
            assert weight.sum() > 0, "marker not rendered"
            centroid = np.array([(weight * cols).sum(), (weight * rows).sum()]) / weight.sum()
            errors.append(centroid - project(P, point))
    assert np.abs(errors).max() < 0.15
