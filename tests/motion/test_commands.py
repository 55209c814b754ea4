import json

import numpy as np
import pytest

from tennislab.cli import main
from tennislab.motion.clip import load_clip, save_clip
from tennislab.motion.dataset import load_dataset, write_dataset


def test_import_deepmimic_then_stats(tmp_path, capsys):
    pytest.importorskip("pybullet_data")
    out = tmp_path / "mocap"
    assert main(["motion", "import", "walk", "run", "--out", str(out), "--cycles", "2"]) == 0
    ds = load_dataset(out)
    assert [e.player for e in ds.entries] == ["deepmimic-walk", "deepmimic-run"]
    assert (out / "config.json").is_file()
    assert ds.clip(0).root_pos[0, 1] == pytest.approx(-12.885)  # starts behind the near baseline
    capsys.readouterr()
    assert main(["motion", "stats", str(out), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["clips"] == 2 and stats["minutes_by_source"] == {"mocap": pytest.approx(ds.duration_s / 60)}
    assert 0.05 < stats["jitter_1e3_m_s3"] < 2.0 and 0.0 < stats["foot_sliding_cm"] < 2.0


def test_import_refuses_unknown_clips_and_writes_nothing(tmp_path, capsys):
    pytest.importorskip("pybullet_data")
    assert main(["motion", "import", "walk", "moonwalk", "--out", str(tmp_path / "x")]) == 2
    assert "moonwalk" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_export_and_reimport_bvh_through_the_cli(tmp_path, make_clip):
    clip = make_clip(frames=12)
    save_clip(tmp_path / "c.npz", clip)
    assert main(["motion", "export", str(tmp_path / "c.npz"), "--out", str(tmp_path / "c.bvh")]) == 0
    assert main(["motion", "import", str(tmp_path / "c.bvh"), "--out", str(tmp_path / "ds")]) == 0
    back = load_dataset(tmp_path / "ds").clip(0)
    np.testing.assert_allclose(back.joint_positions(), clip.joint_positions(), atol=1e-6)


def test_stats_of_a_still_clip_and_bad_paths(tmp_path, make_clip, capsys):
    clip = make_clip(frames=10)
    clip.rotations[:] = [1.0, 0.0, 0.0, 0.0]
    clip.root_pos[:] = [0.0, -12.0, 1.0]
    write_dataset(tmp_path / "ds", [clip])
    capsys.readouterr()
    assert main(["motion", "stats", str(tmp_path / "ds"), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["jitter_1e3_m_s3"] == pytest.approx(0.0, abs=1e-9) and stats["shots"] == {"forehand": 1}
    assert stats["pelvis_speed_max_m_s"] == 0.0 and stats["pelvis_acceleration_max_m_s2"] == 0.0
    assert main(["motion", "stats", str(tmp_path / "nowhere")]) == 2
    assert main(["motion", "stats", str(tmp_path / "ds"), "--style", "lh2"]) == 2


def test_render_writes_a_video(tmp_path, make_clip):
    clip = make_clip(frames=6)
    clip.rotations[:] = [1.0, 0.0, 0.0, 0.0]
    clip.valid[[0, 3]] = False
    clip.rotations[[0, 3]] = np.nan  # lost frames hold the nearest earlier valid pose
    save_clip(tmp_path / "c.npz", clip)
    out = tmp_path / "c.mp4"
    assert main(["motion", "render", str(tmp_path / "c.npz"), "--out", str(out), "--width", "160", "--height", "90", "--no-shadows"]) == 0
    assert out.stat().st_size > 1000
    assert main(["motion", "render", str(tmp_path / "c.npz"), "--out", str(tmp_path / "c.avi")]) == 2
    assert load_clip(tmp_path / "c.npz").num_frames == 6


def test_stats_measure_how_fast_the_pelvis_runs_and_stops(tmp_path, make_clip, capsys):
    clip = make_clip(frames=20)
    steps = np.minimum(np.arange(20), 10) * 0.1  # 0.1 m a frame (3 m/s at 30 fps), then a dead stop
    clip.root_pos[:] = np.stack([steps, np.full(20, -12.0), np.full(20, 1.0)], axis=1)
    write_dataset(tmp_path / "ds", [clip])
    capsys.readouterr()
    assert main(["motion", "stats", str(tmp_path / "ds"), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["pelvis_speed_max_m_s"] == pytest.approx(0.1 * clip.fps)
    assert stats["pelvis_acceleration_max_m_s2"] == pytest.approx(0.1 * clip.fps**2)  # stopped within one frame
