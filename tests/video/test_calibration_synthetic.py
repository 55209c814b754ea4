"""Calibration on frames rendered from a known camera: recover it, reject what is not a court."""

import dataclasses

import cv2
import numpy as np
import pytest

from tennislab.court.geometry import court_keypoints
from tennislab.video.calibration import (
    PinholeCamera,
    camera_from_homography,
    distort,
    focal_from_homography,
    ground_homography,
    look_at_camera,
    refine_camera,
    undistort,
)
from tennislab.video.court_detection import CourtDetectionConfig, detect_court, fit_is_good, frame_lines
from tennislab.video.court_render import render_court

SIZE = (960, 540)


def broadcast_camera(**kw) -> PinholeCamera:
    args = dict(centre=[0.8, -45.0, 12.0], target=[0.0, -1.0, 0.0], focal=2000.0, image_size=SIZE, roll_deg=0.5)
    args.update(kw)
    return look_at_camera(**args)


def keypoint_errors(a: PinholeCamera, b: PinholeCamera) -> np.ndarray:
    return np.linalg.norm(a.project(court_keypoints()) - b.project(court_keypoints()), axis=1)


def test_projection_matrix_matches_project_and_depth_is_positive():
    cam = broadcast_camera()
    X = np.array([[0.0, 0.0, 0.0], [3.0, 5.0, 1.0], [-5.0, -11.0, 0.0]])
    x = np.hstack([X, np.ones((3, 1))]) @ cam.P.T
    np.testing.assert_allclose(x[:, :2] / x[:, 2:], cam.project(X), atol=1e-9)
    np.testing.assert_allclose(x[:, 2], (X - cam.centre) @ cam.rotation[2], atol=1e-9)  # w is the depth in metres
    assert (x[:, 2] > 0).all()
    # image up is court up: a point above the centre lies higher in the picture
    assert cam.project(np.array([[0.0, 0.0, 2.0]]))[0, 1] < cam.project(np.array([[0.0, 0.0, 0.0]]))[0, 1]


def test_params_round_trip():
    cam = broadcast_camera(roll_deg=-2.0)
    back = PinholeCamera.from_params(cam.params(), cam.principal_point)
    np.testing.assert_allclose(back.P, cam.P, atol=1e-9)


@pytest.mark.parametrize("focal", [1200.0, 2000.0, 4000.0])
def test_focal_and_camera_from_an_exact_homography(focal):
    cam = broadcast_camera(focal=focal, centre=[-3.0, -40.0, 10.0])
    H = ground_homography(cam)
    assert focal_from_homography(H, cam.principal_point) == pytest.approx(focal, rel=1e-6)
    back = camera_from_homography(H * -3.7, SIZE)  # any scale, either sign
    np.testing.assert_allclose(back.centre, cam.centre, atol=1e-6)
    np.testing.assert_allclose(back.rotation, cam.rotation, atol=1e-9)


def test_mirrored_homography_is_rejected():
    H = ground_homography(broadcast_camera())
    assert camera_from_homography(H @ np.diag([1.0, -1.0, 1.0]), SIZE) is None  # court seen from below the ground


def test_detect_court_recovers_the_camera():
    truth = broadcast_camera()
    fit = detect_court(render_court(truth, SIZE, seed=1))
    assert fit is not None and fit_is_good(fit, CourtDetectionConfig())
    err = keypoint_errors(fit.camera, truth)
    assert err.max() < 1.5 and err.mean() < 1.0, err
    assert fit.camera.focal == pytest.approx(truth.focal, rel=0.02)
    assert np.linalg.norm(fit.camera.centre - truth.centre) < 1.0


def test_refine_pulls_a_perturbed_camera_back_onto_the_lines():
    truth = broadcast_camera(focal=2400.0, centre=[2.0, -38.0, 9.0])
    lines = frame_lines(render_court(truth, SIZE, seed=2), CourtDetectionConfig())
    p = truth.params() + np.array([0.02, 0.003, -0.003, 0.002, 0.3, -0.5, 0.2])
    start = PinholeCamera.from_params(p, truth.principal_point)
    assert keypoint_errors(start, truth).mean() > 20.0
    refined, fit = refine_camera(start, lines.pixels, bands_px=(20.0, 8.0, 3.0))
    assert keypoint_errors(refined, truth).max() < 1.5
    assert fit.rms_px < 1.0


def test_frames_without_a_court_give_no_good_fit():
    rng = np.random.default_rng(0)
    crowd = rng.integers(0, 255, (SIZE[1] // 8, SIZE[0] // 8, 3)).astype(np.uint8).repeat(8, 0).repeat(8, 1)
    blank = np.full((SIZE[1], SIZE[0], 3), 90, np.uint8)
    cfg = CourtDetectionConfig()
    for image in (crowd, blank):
        assert not fit_is_good(detect_court(image, cfg), cfg)


def test_distortion_round_trip():
    pts = np.random.default_rng(0).uniform(0, SIZE, (200, 2))
    pp = (SIZE[0] / 2, SIZE[1] / 2)
    for k in (-0.15, 0.05):
        np.testing.assert_allclose(undistort(distort(pts, pp, k), pp, k), pts, atol=1e-9)
    assert np.linalg.norm(distort(pts, pp, -0.15) - pp, axis=1).max() < np.linalg.norm(pts - pp, axis=1).max()  # barrel


def test_wide_lens_distortion_is_fitted():
    """A wide fixed camera (like the labelled court frames) seen through a barrel-distorting lens."""
    truth = look_at_camera([0.0, -17.0, 4.5], [0.0, 0.0, 0.0], 420.0, SIZE, roll_deg=0.3)
    k = -0.12
    ideal = render_court(truth, SIZE, seed=3)
    v, u = np.mgrid[0:SIZE[1], 0:SIZE[0]].astype(np.float32)
    src = undistort(np.stack([u.ravel(), v.ravel()], axis=1), truth.principal_point, k).astype(np.float32)
    image = cv2.remap(ideal, src[:, 0].reshape(u.shape), src[:, 1].reshape(u.shape), cv2.INTER_LINEAR)
    distorted_truth = dataclasses.replace(truth, distortion=k)
    config = CourtDetectionConfig(fit_distortion=True)
    fit = detect_court(image, config)
    assert fit is not None and fit_is_good(fit, config)
    assert fit.camera.distortion == pytest.approx(k, abs=0.03)
    assert keypoint_errors(fit.camera, distorted_truth).max() < 2.0
