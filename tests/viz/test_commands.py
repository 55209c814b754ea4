"""`tennislab court`: writes the image or video and its resolved config; bad flags exit 2."""

import json

import imageio_ffmpeg

from tennislab.cli import main


def test_court_png_and_its_config(tmp_path):
    out = tmp_path / "court.png"
    assert main(["court", "--out", str(out), "--surface", "grass", "--width", "160", "--height", "90", "--no-shadows"]) == 0
    assert out.stat().st_size > 0
    config = json.loads((tmp_path / "court.png.config.json").read_text())
    assert config["config"]["surface"] == "grass" and config["config"]["width"] == 160


def test_court_orbit_video(tmp_path):
    out = tmp_path / "orbit.mp4"
    assert main(["court", "--out", str(out), "--camera", "high", "--width", "160", "--height", "90", "--frames", "3"]) == 0
    reader = imageio_ffmpeg.read_frames(str(out))
    assert next(reader)["size"] == (160, 90)
    assert sum(1 for _ in reader) == 3


def test_bad_requests_exit_2_and_write_nothing(tmp_path, capsys):
    assert main(["court", "--out", str(tmp_path / "court.gif")]) == 2
    assert main(["court", "--out", str(tmp_path / "court.png"), "--surface", "carpet"]) == 2
    assert main(["court", "--out", str(tmp_path / "court.png"), "--camera", "blimp"]) == 2
    err = capsys.readouterr().err
    assert "must end in .png or .mp4" in err and "unknown court surface 'carpet'" in err and "unknown camera 'blimp'" in err
    assert list(tmp_path.iterdir()) == []
