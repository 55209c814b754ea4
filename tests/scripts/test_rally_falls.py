import json
import sys
from pathlib import Path

from tennislab.control.physics import SimulatedBody
from tennislab.control.rally import Rally
from tests.scripts import load_script


def test_each_fall_the_rally_counts_is_noted_once_for_its_player(tiny_checkpoint, tmp_path, monkeypatch, capsys):
    script = load_script("rally_falls")
    out = tmp_path / "falls"
    # A fall distance this small has the bodies "fall" often; the planners' replays fall too but are not watched.
    argv = ["rally_falls.py", "--near", str(tiny_checkpoint), "--far", str(tiny_checkpoint), "--courts", "2", "--points", "1",
            "--max-seconds", "1", "--world", "physics", "--plan.branches", "2", "--fall-distance-m", "0.05", "--no-video",
            "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    monkeypatch.setattr(SimulatedBody, "step", SimulatedBody.step)  # the script swaps these in; put them back after
    monkeypatch.setattr(Rally, "__init__", Rally.__init__)
    assert script.main() == 0
    falls = json.loads(Path(f"{out}_falls.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    for side in ("near", "far"):
        assert sum(f["player"] == side for f in falls) == summary["falls"][side]
    assert summary["falls"]["near"] + summary["falls"]["far"] > 0
    assert all(0 <= f["court"] < 2 and f["root_gap_m"] >= 0 for f in falls)
    assert "near:" in capsys.readouterr().out


def test_it_asks_for_an_out_folder(monkeypatch, capsys):
    script = load_script("rally_falls")
    monkeypatch.setattr(sys, "argv", ["rally_falls.py", "--world", "physics"])
    assert script.main() == 2
    assert "--out" in capsys.readouterr().err
