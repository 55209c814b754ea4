"""Automatic calibration of real, hand-labelled court frames (../shared/data/court_frames)."""

import json

import cv2
import numpy as np
import pytest

from tennislab.court import geometry as g
from tennislab.court.geometry import court_keypoints
from tennislab.video.court_detection import CourtDetectionConfig, detect_court, fit_is_good

FRAMES = ["court2", "court4", "court6"]


def line_centre_keypoints() -> np.ndarray:
    """The 14 keypoints at the crossings of the lines' centres (the labels mark those, not the
    outer corners court_keypoints() uses): inset by half a line width, baselines by half theirs."""
    kp = court_keypoints().copy()
    x, y = kp[:, 0], kp[:, 1]
    kp[:, 0] = np.sign(x) * (np.abs(x) - g.LINE_WIDTH / 2)
    half_y = np.where(np.isclose(np.abs(y), g.BASELINE_Y), g.BASELINE_WIDTH / 2, g.LINE_WIDTH / 2)
    kp[:, 1] = np.sign(y) * (np.abs(y) - half_y)
    return kp


def load_frame(shared_data, name):
    labels = json.loads((shared_data / "court_frames" / "court_calibration.json").read_text())
    image = cv2.cvtColor(cv2.imread(str(shared_data / "court_frames" / f"{name}.png")), cv2.COLOR_BGR2RGB)
    return image, np.array(labels[f"uc_davis_{name}"]["keypoints"], dtype=float)


@pytest.mark.parametrize("name", FRAMES)
def test_keypoint_reprojection_on_labelled_frames(shared_data, name):
    """These come from a fixed wide-angle camera (f ~ 850 px at 1920), so lens distortion is fitted."""
    image, truth = load_frame(shared_data, name)
    config = CourtDetectionConfig(fit_distortion=True)
    fit = detect_court(image, config)
    assert fit is not None and fit_is_good(fit, config)
    assert fit.lines_supported >= 8
    err = np.linalg.norm(fit.camera.project(line_centre_keypoints()) - truth, axis=1)
    assert np.median(err) < 4.0 and err.mean() < 4.5 and err.max() < 8.0, np.round(err, 1)
    outer = np.linalg.norm(fit.camera.project(court_keypoints()) - truth, axis=1)
    assert outer.mean() < 6.0, np.round(outer, 1)
    # the camera is where such a camera stands: high behind the near baseline, near the centre line
    x, y, z = fit.camera.centre
    assert abs(x) < 2.0 and -25.0 < y < -12.0 and 2.0 < z < 8.0
