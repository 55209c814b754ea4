"""The browser viewer: scene geometry and poses, texts, views, the CLI, and a real headless render."""

from __future__ import annotations

import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from PIL import Image

from tennislab.cli import main
from tennislab.court.scene import surface_style
from tennislab.errors import UserError
from tennislab.eval.record import SHOT_COLUMNS, MatchRecord, PlayerInfo, ShotTable
from tennislab.motion.generator.poses import local_rotations, template_angles
from tennislab.viz.cameras import camera_preset
from tennislab.viz.viewer_browser import find_chromium
from tennislab.viz.viewer_scene import (
    VIEW_NAMES,
    geom_mesh,
    geom_poses,
    record_world,
    shot_details,
    shot_frame,
    shot_label,
    split_geoms,
    trail,
    view,
)

FPS = 30.0
FRAMES = 60


def _ready_rotations(yaw: float, frames: int) -> np.ndarray:
    pelvis, angles = template_angles("ready")
    pelvis = pelvis + np.array([yaw, 0.0, 0.0])
    rot = local_rotations(torch.as_tensor(pelvis), torch.as_tensor(angles)).numpy()
    return np.tile(rot, (frames, 1, 1))


def make_record(frames: int = FRAMES) -> MatchRecord:
    """A rally: both players in the ready stance (the near one side-stepping), a ball flying
    from the far to the near half, and two shots (one in, one missed)."""
    t = np.arange(frames) / FPS
    near = np.stack([0.5 + 0.6 * t, np.full(frames, -12.4), np.full(frames, 0.94)], 1)
    far = np.tile([-0.5, 12.4, 0.94], (frames, 1))
    s = t - 5 / FPS  # the ball is launched at frame 5 and bounces at s = 1 s
    arc = np.where(s < 1.0, 1.0 + 3.93 * s - 4.9 * s**2, 0.0335 + 3.5 * (s - 1.0) - 4.9 * (s - 1.0) ** 2)
    ball = np.stack([0.3 + 0.3 * s, 10.0 - 13.4 * s, arc], 1)
    ball[:5] = np.nan  # no ball in play yet
    shots = ShotTable.empty(2)
    c = shots.columns
    c["session"][:] = 0
    c["hitter"][:] = [0, 1]
    c["launch_frame"][:] = [5, 40]
    c["hit_frame"][:] = [30, -1]
    c["incoming_speed"][:] = [14.2, 20.0]
    c["incoming_spin_rps"][:] = [-8.5, 30.0]
    c["target"][:] = [[1.0, 8.0], [0.0, -9.0]]
    c["target_topspin"][:] = [True, False]
    c["hit"][:] = [True, False]
    c["out_speed"][:] = [25.3, np.nan]
    c["out_spin_rps"][:] = [31.0, np.nan]
    c["bounce"][0] = [1.3, 8.4]
    c["bounce_in"][0] = True
    c["bounce_error"][0] = 0.5
    c["stroke"][0] = "forehand"
    return MatchRecord(
        fps=FPS, players=[PlayerInfo("rh1", -1), PlayerInfo("rh2", 1)], root_pos=np.stack([near, far]),
        rotations=np.stack([_ready_rotations(0.0, frames), _ready_rotations(np.pi, frames)]),
        phase=np.full((2, frames), np.nan), ball_pos=ball, shots=shots, kind="rally",
    )


@pytest.fixture(scope="module")
def record() -> MatchRecord:
    return make_record()


@pytest.fixture(scope="module")
def world(record):
    return record_world(record)


def test_geom_meshes_match_mujoco_sizes(world):
    model, _ = world
    for g in range(model.ngeom):
        verts, faces = geom_mesh(model, g)
        assert faces.max() < len(verts)
        size = model.geom_size[g]
        kind = model.geom_type[g]
        half = np.abs(verts).max(axis=0)
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            np.testing.assert_allclose(half, size, rtol=1e-6)
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            np.testing.assert_allclose(half, [size[0], size[0], size[0] + size[1]], rtol=0.02)
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            np.testing.assert_allclose(half[2], size[1], rtol=1e-6)
            assert half[0] == pytest.approx(size[0], rel=0.01)


def test_split_leaves_the_ball_to_the_viewer(world):
    model, _ = world
    static, moving = split_geoms(model)
    names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in static + moving}
    assert "ground" in names and "court_net" in names and "near_racket_head" in names and "far_racket_head" in names
    assert "ball_geom" not in names
    assert all(model.geom_bodyid[g] == 0 for g in static) and all(model.geom_bodyid[g] > 0 for g in moving)


def test_poses_follow_the_record(record, world):
    model, qpos = world
    _, moving = split_geoms(model)
    poses = geom_poses(model, qpos, moving)
    assert poses.pos.shape == (FRAMES, len(moving), 3) and poses.quat.shape == (FRAMES, len(moving), 4)
    # every pose is MuJoCo's own: check one frame against mj_kinematics
    data = mujoco.MjData(model)
    data.qpos[:] = qpos[40]
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(poses.pos[40], data.geom_xpos[moving], atol=1e-5)
    for k, g in enumerate(moving[::7]):
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, poses.quat[40, k * 7].astype(np.float64))
        np.testing.assert_allclose(mat, data.geom_xmat[g], atol=1e-5)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in moving]
    head = {p: names.index(f"{p}_Head_geom5") for p in ("near", "far")}
    # the near player side-steps 0.6 m/s along x; the far one stands still, both upright
    dx = poses.pos[-1, head["near"], 0] - poses.pos[0, head["near"], 0]
    assert dx == pytest.approx(0.6 * (FRAMES - 1) / FPS, abs=1e-4)
    np.testing.assert_allclose(poses.pos[-1, head["far"]], poses.pos[0, head["far"]], atol=1e-6)
    assert 1.4 < poses.pos[0, head["near"], 2] < 1.9 and 1.4 < poses.pos[0, head["far"], 2] < 1.9
    assert poses.pos[0, head["near"], 1] < -11 and poses.pos[0, head["far"], 1] > 11


def test_trail_fades_in_and_hides_missing_ball():
    ball = np.arange(30.0)[:, None] * np.array([1.0, 0.0, 0.0])
    ball[10:12] = np.nan
    points, opacity = trail(ball, 14, 6)
    np.testing.assert_array_equal(points[:, 0], [8, 9, 0, 0, 12, 13])
    assert opacity[2] == opacity[3] == 0.0 and np.all(np.diff(opacity[[0, 1, 4, 5]]) > 0)
    _, early = trail(ball, 2, 6)  # before the record starts there is nothing to draw
    assert np.count_nonzero(early) == 2


def test_shot_texts(record):
    shots = record.shots
    assert shot_frame(shots, 0) == 30 and shot_frame(shots, 1) == 40
    assert shot_label(shots, 0, FPS) == "#1 0:01.0 P0 forehand: in, 0.50 m off"
    assert shot_label(shots, 1, FPS) == "#2 0:01.3 P1 missed: missed"
    hit = shot_details(shots, 0, ["rh1", "rh2"])
    for part in ("player 0 'rh1'", "14.2 m/s, backspin 8.5 rev/s", "topspin to (1.00, 8.00)", "stroke: forehand",
                 "25.3 m/s, topspin 31.0 rev/s", "(1.30, 8.40) **in**, 0.50 m from the target"):
        assert part in hit
    missed = shot_details(shots, 1, ["rh1", "rh2"])
    assert "missed: no racket contact" in missed and "backspin to (0.00, -9.00)" in missed
    out = ShotTable.select(shots, np.array([True, False]))
    out.columns["bounce"][0] = [5.0, 8.0]
    out.columns["bounce_in"][0] = False
    assert "(5.00, 8.00) **out**, 4.00 m from the target" in shot_details(out, 0, ["rh1"])


def test_views_are_the_camera_presets():
    for name in VIEW_NAMES:
        cam, v = camera_preset(name), view(name)
        np.testing.assert_allclose(v.position, cam.position)
        np.testing.assert_allclose(v.look_at, cam.target)
        assert v.fov_rad == pytest.approx(np.radians(cam.fovy_deg))
    assert view("broadcast").position[1] < -40 and view("far").position[1] > 40


def test_cli_bad_record_is_one_line_error(tmp_path, capsys):
    assert main(["view", str(tmp_path / "missing.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tennislab view: error: match record not found") and "\n" not in err
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    assert main(["view", str(bad)]) == 2
    assert "not a readable match record" in capsys.readouterr().err
    shots = tmp_path / "shots.npz"  # what `eval` and `rally` write beside the records
    np.savez(shots, **{name: np.zeros(1) for name in SHOT_COLUMNS})
    assert main(["view", str(shots)]) == 2
    assert "is a shot table (shots.npz), not a match record" in capsys.readouterr().err


def test_bad_host_port_and_camera_are_user_errors(record, tmp_path):
    from tennislab.viz.viewer import MatchViewer, ViewArgs, run

    with pytest.raises(UserError, match="cannot listen on host"):
        MatchViewer(record, host="no-such-host.invalid", port=0)
    with pytest.raises(UserError, match="--port"):
        MatchViewer(record, port=70000)
    with pytest.raises(UserError, match="unknown camera"):
        MatchViewer(record, camera="blimp", port=0)
    path = record.save(tmp_path / "rally.npz")
    for kwargs, message in (({"shot": 3}, "--shot 3 is not in the record's shots 1..2"),
                            ({"frame": 60}, "--frame 60 is outside the record's frames 0..59"),
                            ({"screenshot": Path("x.jpg")}, "--screenshot writes a PNG")):
        with pytest.raises(UserError, match=message):
            run(ViewArgs(path, **kwargs))


def _near_colour(image: np.ndarray, rgb) -> np.ndarray:
    """Pixels within a loose distance of a colour (tone mapping shifts it a little)."""
    return np.linalg.norm(image.astype(float) - np.asarray(rgb) * 255.0, axis=-1) < 40.0


@pytest.mark.skipif(find_chromium() is None, reason="needs Debian's chromium (scripts/setup.sh installs it)")
def test_browser_renders_court_and_players(record, tmp_path, capsys):
    """`tennislab view --screenshot`: serve the record, load it in headless chromium (software
    WebGL), and check the court, its lines and the near player are drawn where the broadcast
    camera sees them."""
    path, shot = record.save(tmp_path / "rally.npz"), tmp_path / "viewer.png"
    start = time.perf_counter()
    assert main(["view", str(path), "--port", "0", "--frame", "45", "--screenshot", str(shot)]) == 0
    print(f"served and screenshot in {time.perf_counter() - start:.1f} s")
    assert f"wrote {shot}" in capsys.readouterr().out
    image = np.asarray(Image.open(shot).convert("RGB"))
    assert image.shape == (720, 1280, 3)
    # the court fills the middle of the broadcast view (the control panel sits top right)
    middle = image[300:550, 350:900]
    court = _near_colour(middle, surface_style("hard").court)
    assert court.mean() > 0.5, f"only {court.mean():.0%} court-coloured pixels in the middle"
    assert (middle.min(axis=-1) > 130).mean() > 0.003, "no court lines"
    # the near player stands in the lower middle: grey body pixels, which the court has none of
    player, empty_court = _grey(image[430:600, 600:900]), _grey(image[430:600, 330:600])
    assert player > 300 and empty_court < 20, f"near player not visible ({player} grey pixels, {empty_court} beside it)"


def _grey(image: np.ndarray) -> int:
    """Mid-grey pixels: the players' bodies (the court, its surround and lines are all bluish)."""
    rgb = image.astype(int)
    return int(((np.ptp(rgb, axis=-1) < 25) & (rgb.mean(axis=-1) > 50) & (rgb.mean(axis=-1) < 160)).sum())


def test_server_state_follows_seek_shots_and_playback(record):
    """Without a browser: what the server holds for its clients after seeking, picking shots and playing."""
    from tennislab.viz.viewer import BOUNCE_IN_RGB, MatchViewer

    viewer = MatchViewer(record, port=0, trail_length=6)
    try:
        viewer.seek(45)
        assert viewer.frame == 45 and viewer._slider.value == 45
        np.testing.assert_allclose(viewer._ball.position, record.ball_pos[45])
        np.testing.assert_allclose(viewer._geoms[3].position, viewer.poses.pos[45, 3], atol=1e-6)
        points, _ = trail(record.ball_pos, 45, 6)
        np.testing.assert_allclose(viewer._trail.batched_positions, points, atol=1e-6)
        viewer.seek(2)  # before the launch: no ball, no trail
        assert not viewer._ball.visible and not np.any(viewer._trail.batched_opacities)

        viewer._set_playing(True)
        viewer.select_shot(1)  # a missed ball: its launch frame, the target shown, no bounce
        assert not viewer.playing and viewer.frame == 40
        assert viewer._target.visible and not viewer._bounce.visible
        np.testing.assert_allclose(viewer._target.position[:2], record.shots["target"][1])
        viewer.select_shot(0)
        assert viewer.frame == 30 and viewer._bounce.visible and tuple(viewer._bounce.color) == BOUNCE_IN_RGB
        assert "**in**" in viewer._details.content

        viewer._speed.value = "0.5"
        viewer._set_playing(True)
        time.sleep(1.0)
        viewer._set_playing(False)
        advanced = viewer.frame - 30
        assert 8 <= advanced <= 25, f"half-speed playback advanced {advanced} frames in 1 s (15 expected)"
    finally:
        viewer.close()
