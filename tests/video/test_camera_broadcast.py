"""Camera tracking on the real broadcast rallies in ../shared/data/broadcast (no ground truth):
the fit must explain the white lines, the camera must be a plausible broadcast camera, the track
must be steady, and frames with no court (real crowd and cut-away views) must come out null."""


import cv2
import numpy as np
import pytest

from tennislab.court.geometry import court_keypoints
from tennislab.video.camera_track import CameraTrackConfig, calibrate_video, track_camera
from tennislab.video.court_detection import CourtDetectionConfig, detect_court, fit_is_good
from tennislab.video.io import iter_frames

CLIPS = ["paris_indoor_hard.mp4", "rome_clay.mp4", "vienna_indoor_hard_720p.mp4"]


def keypoint_pixels(track) -> np.ndarray:
    P = track.projection_matrices()
    X = np.hstack([court_keypoints(), np.ones((14, 1))])
    x = np.einsum("nij,mj->nmi", P, X)
    return x[..., :2] / x[..., 2:]


def assert_broadcast_camera(frame, width, height, min_lines=8):
    cam = frame.camera
    x, y, z = cam.centre
    assert abs(x) < 4.0 and -80.0 < y < -15.0 and 5.0 < z < 30.0, cam.centre  # high behind the near baseline
    assert 0.8 * max(width, height) < cam.focal < 6.0 * max(width, height)
    assert frame.line_support > 0.75 and frame.lines_supported >= min_lines and frame.rms_px < 2.0


@pytest.mark.parametrize("clip", CLIPS)
def test_first_frames_calibrate_onto_the_lines(shared_data, clip):
    track = calibrate_video(shared_data / "broadcast" / clip, max_frames=6)
    assert track.valid.all()
    assert [f.status for f in track.frames] == ["detected"] + ["tracked"] * 5
    for frame in track.frames:
        assert_broadcast_camera(frame, track.width, track.height)


def close_up(image: np.ndarray, corner: int) -> np.ndarray:
    """A cut-away: a 3x zoom into the stands above one corner of the court (no court lines)."""
    h, w = image.shape[:2]
    x0 = 0 if corner == 0 else w - w // 3
    return cv2.resize(image[: h // 3, x0:x0 + w // 3], (w, h), interpolation=cv2.INTER_CUBIC)


def test_cut_aways_are_flagged_and_the_court_is_found_again(shared_data):
    frames = list(iter_frames(shared_data / "broadcast" / "vienna_indoor_hard_720p.mp4", stop=10))
    clip = frames[:4] + [close_up(frames[4], 0), close_up(frames[5], 1), close_up(frames[6], 0)] + frames[7:]
    track = track_camera(clip, CameraTrackConfig())
    # after three lost frames the search runs every 5th frame only (frame 9 here); the court it
    # finds is then tracked back over the frames skipped meanwhile (8, 7)
    assert [f.status for f in track.frames] == ["detected"] + ["tracked"] * 3 + ["no_court"] * 3 + ["tracked", "tracked", "detected"]
    assert [f.shot for f in track.frames] == [0] * 4 + [None] * 3 + [1] * 3
    uv = keypoint_pixels(track)
    # the camera hardly moves over these ten frames: the re-found court sits where it was
    assert np.nanmax(np.linalg.norm(uv[7] - uv[3], axis=-1)) < 3.0


@pytest.mark.slow
@pytest.mark.parametrize("clip", CLIPS)
def test_whole_clip_is_tracked_steadily(shared_data, clip):
    track = calibrate_video(shared_data / "broadcast" / clip)
    assert track.valid.all() and len({f.shot for f in track.frames}) == 1
    for frame in track.frames:  # players and pans hide a line or two at times
        assert_broadcast_camera(frame, track.width, track.height, min_lines=6)
    uv = keypoint_pixels(track)
    jitter = np.linalg.norm(uv[2:] - 2 * uv[1:-1] + uv[:-2], axis=-1)  # second difference, px
    scale = track.height / 1080.0
    assert np.median(jitter) < 0.3 * scale and np.percentile(jitter, 95) < 2.0 * scale
    centres = np.array([f.camera.centre for f in track.frames])
    np.testing.assert_allclose(centres, centres[:1].repeat(len(centres), 0), atol=1e-9)  # one broadcast head


def _mirror_pixels(uv: np.ndarray, width: int) -> np.ndarray:
    return np.c_[width - 1 - uv[:, 0], uv[:, 1]]


def _lower_quality(image: np.ndarray) -> np.ndarray:
    """Another court colour (hue turned by 120 degrees), a darker exposure, sensor noise and a
    heavily compressed upload: what another broadcaster's feed may look like."""
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    hsv[..., 0] = (hsv[..., 0].astype(int) + 60) % 180
    image = (255 * (cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) / 255.0) ** 1.4).astype(np.float64)
    image = np.clip(image + np.random.default_rng(0).normal(0.0, 8.0, image.shape), 0, 255).astype(np.uint8)
    _, jpeg = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 30])
    return np.ascontiguousarray(cv2.imdecode(jpeg, cv2.IMREAD_COLOR)[..., ::-1])


@pytest.mark.parametrize("clip", CLIPS)
def test_detection_holds_under_another_feed_of_the_same_view(shared_data, clip):
    """The same view mirrored (a camera on the other side of the court's axis), at 480p, and in
    another court colour with noise and compression must give the same court, to a pixel or two:
    the detector must not lean on one broadcaster's colours, size or side."""
    frame = next(iter(iter_frames(shared_data / "broadcast" / clip, stop=1)))
    h, w = frame.shape[:2]
    ground = court_keypoints().copy()
    ground[:, 2] = 0.0
    mirrored_ground = ground * np.array([-1.0, 1.0, 1.0])  # the court is symmetric about x = 0
    reference = detect_court(frame).camera.project(ground)
    small = (int(round(w * 480 / h)), 480)
    variants = {  # image, where the reference's keypoints land in it, the keypoints that land there
        "mirrored": (np.ascontiguousarray(frame[:, ::-1]), _mirror_pixels(reference, w), mirrored_ground),
        "480p": (cv2.resize(frame, small, interpolation=cv2.INTER_AREA), reference * np.array(small) / (w, h), ground),
        "lower quality": (_lower_quality(frame), reference, ground),
    }
    for name, (image, want, points) in variants.items():
        fit = detect_court(image)
        assert fit is not None and fit_is_good(fit, CourtDetectionConfig()), name
        in_view = (want >= 0).all(1) & (want < image.shape[1::-1]).all(1)
        error_1080p = np.linalg.norm(fit.camera.project(points) - want, axis=1)[in_view] * 1080 / image.shape[0]
        assert error_1080p.max() < 3.0, (name, error_1080p.round(2))
