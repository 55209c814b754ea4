"""Tracking a synthetic clip from a known, panning and zooming camera, with a cut-away in it;
camera.json round trip; the calibrate command on a real file; unreadable videos."""

import dataclasses
import json

import imageio_ffmpeg
import numpy as np
import pytest

from tennislab.cli import main
from tennislab.court.geometry import court_keypoints
from tennislab.errors import UserError
from tennislab.video.calibration import look_at_camera
from tennislab.video.camera_track import (
    CalibrateArgs,
    CameraTrackConfig,
    draw_court,
    load_camera_track,
    run,
    save_camera_track,
    track_camera,
)
from tennislab.video.court_render import render_court
from tennislab.video.io import iter_frames, probe_video

SIZE = (960, 540)
HEAD = np.array([0.5, -44.0, 11.0])


def panning_cameras(n: int):
    """A broadcast head: fixed centre, the aim point sweeping 0.25 m a frame, a slow zoom."""
    return [look_at_camera(HEAD, [0.25 * i - 1.0, -2.0, 0.0], 1900.0 * (1.0 + 0.004 * i), SIZE, roll_deg=0.3) for i in range(n)]


def cut_away(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)  # a crowd-like mosaic: no long white lines
    return rng.integers(0, 255, (SIZE[1] // 6, SIZE[0] // 6, 3)).astype(np.uint8).repeat(6, 0).repeat(6, 1)


@pytest.fixture(scope="module")
def synthetic_track():
    cams = panning_cameras(9)
    frames = [render_court(c, SIZE, seed=i) for i, c in enumerate(cams)]
    frames[4], frames[5] = cut_away(4), cut_away(5)
    return cams, track_camera(frames, CameraTrackConfig(min_shot_frames_for_fixed_centre=3), fps=25.0)


def test_track_follows_the_camera_and_flags_the_cut_away(synthetic_track):
    cams, track = synthetic_track
    assert [f.status for f in track.frames] == ["detected", "tracked", "tracked", "tracked", "no_court", "no_court",
                                                "detected", "tracked", "tracked"]
    assert [f.shot for f in track.frames] == [0, 0, 0, 0, None, None, 1, 1, 1]
    P = track.projection_matrices()
    assert np.isnan(P[4:6]).all() and not np.isnan(P[[0, 1, 2, 3, 6, 7, 8]]).any()
    for i in (0, 1, 2, 3, 6, 7, 8):
        cam = track.frames[i].camera
        err = np.linalg.norm(cam.project(court_keypoints()) - cams[i].project(court_keypoints()), axis=1)
        assert err.max() < 1.5, (i, err)
        assert cam.focal == pytest.approx(cams[i].focal, rel=0.02)
        assert np.linalg.norm(cam.centre - HEAD) < 1.0
    # one camera centre per shot (the fixed-head re-solve)
    np.testing.assert_allclose(track.frames[1].camera.centre, track.frames[3].camera.centre, atol=1e-9)


def test_camera_json_round_trip(synthetic_track, tmp_path):
    _, track = synthetic_track
    track = dataclasses.replace(track, frames=list(track.frames))
    track.frames[1] = dataclasses.replace(track.frames[1], camera=dataclasses.replace(track.frames[1].camera, distortion=-0.07))
    path = tmp_path / "camera.json"
    save_camera_track(path, track)
    data = json.loads(path.read_text())
    assert data["n_frames"] == 9 and data["P"][4] is None and len(data["P"][0]) == 3 and len(data["P"][0][0]) == 4
    back = load_camera_track(path)
    np.testing.assert_allclose(back.projection_matrices(), track.projection_matrices(), atol=1e-9, equal_nan=True)
    assert [f.status for f in back.frames] == [f.status for f in track.frames]
    X = court_keypoints()
    np.testing.assert_allclose(back.frames[1].camera.project(X), track.frames[1].camera.project(X), atol=1e-9)  # distortion kept
    path.write_text('{"format": "something-else"}')
    with pytest.raises(UserError):
        load_camera_track(path)


def test_draw_court_marks_the_lines(synthetic_track):
    cams, track = synthetic_track
    blank = np.zeros((SIZE[1], SIZE[0], 3), np.uint8)
    drawn = draw_court(blank, track.frames[0].camera.P)
    u, v = np.round(cams[0].project(np.array([[0.0, -6.0, 0.0]]))[0]).astype(int)  # on the centre service line
    assert drawn[v - 1:v + 2, u - 1:u + 2].any() and drawn.any(axis=-1).mean() < 0.05
    assert (draw_court(blank, track.projection_matrices()[4]) == 0).all()  # no court: nothing drawn


def write_clip(path, frames, fps=25):
    writer = imageio_ffmpeg.write_frames(str(path), (frames[0].shape[1], frames[0].shape[0]), fps=fps, quality=9,
                                         macro_block_size=1)
    writer.send(None)
    for f in frames:
        writer.send(np.ascontiguousarray(f))
    writer.close()


def test_calibrate_command_on_an_encoded_clip(tmp_path):
    cams = panning_cameras(3)
    clip = tmp_path / "clip.mp4"
    write_clip(clip, [render_court(c, SIZE, seed=i) for i, c in enumerate(cams)])
    info = probe_video(clip)
    assert (info.width, info.height, info.fps) == (960, 540, 25.0)
    assert len(list(iter_frames(clip))) == 3
    out = tmp_path / "out"
    assert main(["calibrate", str(clip), "--out", str(out), "--overlay"]) == 0
    track = load_camera_track(out / "camera.json")
    assert (out / "config.json").is_file() and track.valid.all()
    overlay = list(iter_frames(out / "camera_overlay.mp4"))
    assert len(overlay) == 3 and overlay[0].shape == (540, 960, 3)
    err = np.linalg.norm(track.frames[2].camera.project(court_keypoints()) - cams[2].project(court_keypoints()), axis=1)
    assert err.max() < 2.0  # through a lossy encoder


def test_unreadable_videos_are_user_errors(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"this is not a video" * 100)
    for path in (bad, tmp_path / "missing.mp4"):
        with pytest.raises(UserError):
            probe_video(path)
        with pytest.raises(UserError):
            run(CalibrateArgs(video=path, out=tmp_path / "never"))
    assert not (tmp_path / "never").exists()


def test_a_clip_without_a_court_is_a_user_error_and_writes_nothing(tmp_path):
    clip = tmp_path / "crowd.mp4"
    rng = np.random.default_rng(0)
    write_clip(clip, [rng.integers(0, 255, (540, 960, 3), dtype=np.uint8) for _ in range(3)])
    with pytest.raises(UserError, match="no court found in any of its 3 frames"):
        run(CalibrateArgs(video=clip, out=tmp_path / "never"))
    assert not (tmp_path / "never").exists()
