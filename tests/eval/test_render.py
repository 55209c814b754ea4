"""Rendering match records: players posed where the record puts them, the ball hidden where there
is none, MP4s of the right length, and bad requests as one-line errors."""

import json

import imageio_ffmpeg
import mujoco
import numpy as np
import pytest

from tennislab.cli import main
from tennislab.eval.record import MatchRecord, PlayerInfo
from tennislab.eval.render import HIDDEN_BALL, record_states
from tennislab.humanoid.skeleton import NUM_JOINTS, rest_positions
from tennislab.sim.world import BALL_MARKER, build_world
from tennislab.viz.cameras import Camera
from tennislab.viz.render import RenderConfig, render_frames

from .conftest import shot_table

HALF_TURN = np.array([0.0, 0.0, 0.0, 1.0])  # about z: the far player faces -y


def _record(frames: int = 4, players: int = 2) -> MatchRecord:
    """Standing players (T-pose) drifting sideways; the far one turned to face the net; a ball in
    flight in the first half of the frames, none after."""
    t = np.arange(frames)
    height = rest_positions()[0, 2]
    root = np.zeros((players, frames, 3))
    root[0] = np.stack([0.05 * t, np.full(frames, -12.0), np.full(frames, height)], axis=1)
    rotations = np.zeros((players, frames, NUM_JOINTS, 4))
    rotations[..., 0] = 1.0
    if players == 2:
        root[1] = np.stack([-0.05 * t, np.full(frames, 12.5), np.full(frames, height)], axis=1)
        rotations[1, :, 0] = HALF_TURN
    ball = np.full((frames, 3), np.nan)
    ball[: frames // 2] = np.stack([np.zeros(frames // 2), -3.0 + t[: frames // 2], np.full(frames // 2, 1.0)], axis=1)
    infos = [PlayerInfo("near", side=-1), PlayerInfo("far", side=1, handedness="left", backhand="one")][:players]
    return MatchRecord(fps=30.0, players=infos, root_pos=root, rotations=rotations, phase=np.zeros((players, frames)),
                       ball_pos=ball, shots=shot_table(hit=[True]), kind="rally" if players == 2 else "session")


def test_players_stand_where_the_record_puts_them_far_one_included():
    record = _record()
    model, layouts = build_world([p.humanoid_config() for p in record.players])
    states = record_states(record, model, layouts)
    data = mujoco.MjData(model)
    for t in (0, 3):
        data.qpos[:] = states.qpos[t]
        mujoco.mj_kinematics(model, data)
        for i, layout in enumerate(layouts):
            pelvis = model.jnt_bodyid[layout.root_joint_id]
            # Free-joint qpos is in world (court) coordinates despite the far player's half-turn frame.
            np.testing.assert_allclose(data.xpos[pelvis], record.root_pos[i, t], atol=1e-9)
            np.testing.assert_allclose(np.abs(data.xquat[pelvis] @ record.rotations[i, t, 0]), 1.0, atol=1e-9)


def test_ball_is_shown_in_flight_and_hidden_without_one():
    record = _record(frames=6, players=1)
    model, layouts = build_world([p.humanoid_config() for p in record.players])
    states = record_states(record, model, layouts)
    ball = model.body(BALL_MARKER).mocapid[0]
    np.testing.assert_allclose(states.mocap_pos[:3, ball], record.ball_pos[:3])
    np.testing.assert_allclose(states.mocap_pos[3:, ball], np.tile(HIDDEN_BALL, (3, 1)))
    np.testing.assert_allclose(states.trail, states.mocap_pos[:, ball])
    # Seen from close up, the ball's pixel is yellow in flight and court-coloured once hidden.
    camera = Camera(position=(0.0, -4.0, 1.3), target=(0.0, -2.0, 1.0), fovy_deg=10.0)
    config = RenderConfig(width=64, height=48, shadows=False, trail_length=0, progress=False)
    images = list(render_frames(model, states, camera, config))
    centre = [img[24, 32].astype(int) for img in images]
    yellow = [c[0] > 100 and c[1] > 100 and c[2] < 60 for c in centre]
    assert yellow == [False, True, False, False, False, False]  # frame 0's ball is 1 m nearer, off the centre


def _decode_count(path) -> tuple[tuple[int, int], int]:
    reader = imageio_ffmpeg.read_frames(str(path))
    size = next(reader)["size"]
    return size, sum(1 for _ in reader)


@pytest.mark.parametrize("camera", ["follow", "broadcast"])
def test_render_command_writes_the_video_and_its_config(tmp_path, camera):
    record_path = _record(frames=5).save(tmp_path / "rally.npz")
    out = tmp_path / "videos" / "rally.mp4"
    argv = ["render", str(record_path), "--out", str(out), "--camera", camera, "--width", "160", "--height", "90", "--no-shadows"]
    assert main(argv) == 0
    assert _decode_count(out) == ((160, 90), 5)
    config = json.loads((tmp_path / "videos" / "rally.mp4.config.json").read_text())
    assert config["config"]["camera"] == camera and config["config"]["width"] == 160
    assert main(argv + ["--start-s", "0.05", "--duration-s", "0.07"]) == 0  # frames 2..3
    assert _decode_count(out)[1] == 2


def test_bad_requests_exit_2_and_write_nothing(tmp_path, capsys):
    record_path = _record().save(tmp_path / "r.npz")
    out = tmp_path / "out"
    assert main(["render", str(tmp_path / "missing.npz"), "--out", str(out / "a.mp4")]) == 2
    assert main(["render", str(record_path), "--out", str(out / "a.gif")]) == 2
    assert main(["render", str(record_path), "--out", str(out / "a.mp4"), "--camera", "blimp"]) == 2
    assert main(["render", str(record_path), "--out", str(out / "a.mp4"), "--width", "161"]) == 2
    assert main(["render", str(record_path), "--out", str(out / "a.mp4"), "--start-s", "10"]) == 2
    err = capsys.readouterr().err
    assert "not found" in err and "must end in .mp4" in err and "unknown camera 'blimp'" in err
    assert "even width" in err and "no frames to render" in err
    assert not out.exists()
