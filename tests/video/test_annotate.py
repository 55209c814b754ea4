"""The annotate pipeline on real broadcast footage (../shared/data/broadcast), and its bad-input paths."""

import json

import cv2
import numpy as np
import pytest

from tennislab.court.geometry import BASELINE_Y, court_keypoints
from tennislab.errors import UserError
from tennislab.motion.clip import load_clip
from tennislab.motion.dataset import load_dataset
from tennislab.video.annotate import CAMERA_SET_FORMAT, AnnotateArgs, load_cameras, run
from tennislab.video.io import iter_frames
from tennislab.video.player_track import track_near_player

# Doubles corners (far-left, far-right, near-left, near-right) clicked by hand on frame 0 of
# paris_indoor_hard.mp4; the camera holds still over the first second of the clip.
PARIS_CORNERS_PX = [(532, 314), (1380, 314), (294, 822), (1616, 822)]
PARIS_PLAYER_FEET_PX = (770, 815)  # the serving player's feet in frame 0, by eye


def camera_from_corners(corners, size=(1920, 1080)) -> np.ndarray:
    """P from four court corners: the focal length that best explains them, then PnP."""
    obj, px = court_keypoints()[:4], np.array(corners, float)
    best = None
    for f in np.geomspace(1000, 10000, 120):
        K = np.array([[f, 0, size[0] / 2], [0, f, size[1] / 2], [0, 0, 1.0]])
        _, rvec, tvec = cv2.solvePnP(obj, px, K, None, flags=cv2.SOLVEPNP_IPPE)
        err = np.abs(cv2.projectPoints(obj, rvec, tvec, K, None)[0][:, 0] - px).max()
        if best is None or err < best[0]:
            best = (err, K @ np.hstack([cv2.Rodrigues(rvec)[0], tvec]))
    assert best[0] < 3.0
    return best[1]


@pytest.fixture
def paris(shared_data, tmp_path):
    video = shared_data / "broadcast" / "paris_indoor_hard.mp4"
    P = camera_from_corners(PARIS_CORNERS_PX)
    camera = tmp_path / "camera_in.json"
    camera.write_text(json.dumps({"format": "tennislab-camera", "version": 1, "P": [P.tolist()] * 40}))
    return video, P, camera


def test_track_finds_the_serving_player_not_the_line_judges(paris):
    video, P, _ = paris
    T = 8
    track = track_near_player(iter_frames(video, stop=T), np.broadcast_to(P, (T, 3, 4)), 30.0)
    assert track.found.sum() >= T - 1
    feet = 0.5 * (track.keypoints2d[0, 27, :2] + track.keypoints2d[0, 28, :2])
    assert np.linalg.norm(feet - PARIS_PLAYER_FEET_PX) < 40
    g = track.ground_xy[track.found]
    assert (g[:, 1] < 0).all() and (g[:, 1] > -BASELINE_Y - 3).all() and (np.abs(g[:, 0]) < 5.5).all()
    assert np.abs(np.diff(g, axis=0)).max() < 0.5  # ~frame-to-frame continuity at 30 fps


def test_annotate_writes_the_dataset_and_resumes(paris, tmp_path, capsys):
    video, P, camera = paris
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"not a video at all")
    out = tmp_path / "out"
    args = AnnotateArgs(videos=(video, broken), out=out, camera=camera, max_frames=10)
    run(args)
    assert "broken.mp4: skipped" in capsys.readouterr().out
    ds = load_dataset(out)
    assert len(ds) == 1 and ds.entries[0].source == "video"
    clip = ds.clip(0)
    assert clip.num_frames == 10 and clip.keypoints2d.shape == (10, 33, 3) and clip.camera.shape == (10, 3, 4)
    assert clip.valid.sum() >= 9
    assert clip.root_pos[clip.valid, 1].max() < 0  # on the near half
    np.testing.assert_allclose(clip.camera[0], P)
    cams = json.loads((out / "camera.json").read_text())
    assert cams["format"] == CAMERA_SET_FORMAT and len(cams["videos"]["paris_indoor_hard"]["P"]) == 10
    np.testing.assert_allclose(load_cameras(out / "camera.json", "paris_indoor_hard"), clip.camera)
    report = json.loads((out / "report.json").read_text())
    assert "broken.mp4" in next(iter(report["failed"])) and report["videos"]["paris_indoor_hard"]["reprojection_px_median"] < 10
    assert (out / "overlays" / "paris_indoor_hard.mp4").stat().st_size > 10_000
    assert not list(out.glob(".staging-*"))
    cache = out / ".cache" / "paris_indoor_hard" / "track.npz"
    stamp = cache.stat().st_mtime_ns
    run(AnnotateArgs(videos=(video,), out=out, camera=camera, max_frames=10, overlay=False))
    assert cache.stat().st_mtime_ns == stamp  # the track stage was resumed, not recomputed
    assert load_clip(out / ds.entries[0].file).num_frames == 10


def test_no_court_and_no_readable_video_leave_no_output(paris, tmp_path):
    video, _, _ = paris
    nulls = tmp_path / "null_camera.json"
    nulls.write_text(json.dumps({"format": "tennislab-camera", "version": 1, "P": [None] * 10}))
    out = tmp_path / "out"
    with pytest.raises(UserError, match="no video could be annotated"):
        run(AnnotateArgs(videos=(video, tmp_path / "missing.mp4"), out=out, camera=nulls, max_frames=5, overlay=False))
    assert not (out / "dataset.json").exists() and not (out / "camera.json").exists()
    with pytest.raises(UserError, match="distinct"):
        run(AnnotateArgs(videos=(video, video), out=out))
    for bad, message in [({"player_height_m": -1.0}, "body height"), ({"max_frames": 0}, "max-frames"),
                         ({"min_detection_rate": 2.0}, "min-detection-rate")]:
        with pytest.raises(UserError, match=message):
            run(AnnotateArgs(videos=(video,), out=tmp_path / "refused", **bad))
    assert not (tmp_path / "refused").exists()


@pytest.mark.slow
def test_full_clips_end_to_end(shared_data, tmp_path):
    """All real clips through calibration and every stage: the player is tracked and moves plausibly."""
    videos = tuple(sorted((shared_data / "broadcast").glob("*.mp4")))
    out = tmp_path / "out"
    run(AnnotateArgs(videos=videos, out=out, overlay=False))
    report = json.loads((out / "report.json").read_text())
    assert not report["failed"]
    for stem, r in report["videos"].items():
        assert r["detection_rate"] > 0.6, stem
        assert r["reprojection_px_median"] < 8.0 * r["size"][1] / 1080, stem
        assert r["root_speed_mps_max"] < 8.0, stem
        assert r["root_y_range"][1] < 0.5 and r["root_y_range"][0] > -BASELINE_Y - 7, stem
