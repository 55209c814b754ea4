import json

import imageio_ffmpeg
import pytest

from tennislab import cli
from tennislab.court.geometry import BASELINE_Y, SERVICE_LINE_Y


def test_demo_writes_playable_mp4_and_landings(tmp_path, capsys):
    out = tmp_path / "demo"
    code = cli.main(["demo", "--out", str(out), "--balls", "1", "--render.width", "96", "--render.height", "54",
                     "--render.no-shadows", "--physics-hz", "120"])
    assert code == 0
    reader = imageio_ffmpeg.read_frames(str(out / "demo.mp4"))
    meta = next(reader)
    n_frames = sum(1 for _ in reader)
    assert meta["size"] == (96, 54) and n_frames >= 60  # one launch interval is 2-2.5 s at 30 fps
    summary = json.loads((out / "summary.json").read_text())
    (landing,) = summary["landings"]
    # The launcher aims between the near service line and baseline: the printed landing must be there.
    x, y = landing["bounce"]
    assert -BASELINE_Y - 0.2 < y < -SERVICE_LINE_Y + 0.2 and abs(x) < 3.2
    assert (out / "config.json").exists()
    assert "bounced at" in capsys.readouterr().out


def test_demo_rejects_zero_balls(tmp_path, capsys):
    assert cli.main(["demo", "--out", str(tmp_path / "d"), "--balls", "0"]) == 2
    assert "--balls" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
