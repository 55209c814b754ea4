import json

import numpy as np

from tennislab.cli import main
from tennislab.control.policy import Controller
from tennislab.eval.protocol import load_shots, run_sessions, session_frames
from tennislab.eval.record import MatchRecord


def test_sessions_give_every_ball_one_row(tiny_checkpoint):
    controller = Controller.load(tiny_checkpoint)
    shots, records = run_sessions(controller, sessions=3, balls=2, batch=2, seed=5, keep=1, progress=False)
    assert len(shots) == 6, "two balls in each of three sessions"
    assert sorted(np.unique(shots["session"]).tolist()) == [0, 1, 2]
    assert (np.bincount(shots["session"]) == 2).all()
    assert np.isfinite(shots["incoming_speed"]).all() and (shots["incoming_speed"] > 20).all()
    assert np.isfinite(shots["target"]).all() and (shots["target"][:, 1] >= 9).all(), "stage 3 targets over the far court"
    # Unhit balls have no bounce after a return; bounce_in implies hit.
    assert not (shots["bounce_in"] & ~shots["hit"]).any()
    (record,) = records
    assert record.num_frames == session_frames(controller, 2) and len(record.shots) == 2
    assert record.players[0].side == -1 and np.isfinite(record.root_pos).all()


def test_eval_command_writes_metrics_report_and_records(tiny_checkpoint, tmp_path):
    out = tmp_path / "eval"
    assert main(["eval", str(tiny_checkpoint), "--sessions", "2", "--balls", "2", "--batch", "2", "--out", str(out), "--no-analyses"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["sessions"]["sessions"] == 2 and metrics["sessions"]["balls"] == 4
    assert "jitter" in json.dumps(metrics["motion"])
    assert (out / "report.md").read_text().startswith("#")
    assert len(load_shots(out / "shots.npz")) == 4
    assert MatchRecord.load(out / "session_000.npz").kind == "session"


def test_eval_refuses_what_is_not_a_controller(tmp_path, capsys):
    bad = tmp_path / "x.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["eval", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_eval_writes_the_kept_sessions_as_a_motion_dataset(tiny_checkpoint, tmp_path):
    from tennislab.motion.dataset import load_dataset

    out, motion = tmp_path / "eval", tmp_path / "motion"
    assert main(["eval", str(tiny_checkpoint), "--sessions", "3", "--balls", "1", "--batch", "3", "--records", "2", "--out", str(out),
                 "--no-analyses", "--motion-out", str(motion)]) == 0
    data = load_dataset(motion)
    assert len(data) == 2
    record = MatchRecord.load(out / "session_001.npz")
    clip = data.clip(1)
    np.testing.assert_allclose(clip.root_pos, record.root_pos[0], atol=1e-6)
    assert clip.meta["name"] == "session_001" and clip.handedness == record.players[0].handedness
    # Never into a used folder, and only with sessions to write; refused before anything runs.
    assert main(["eval", str(tiny_checkpoint), "--sessions", "1", "--out", str(tmp_path / "e2"), "--motion-out", str(motion)]) == 2
    assert main(["eval", str(tiny_checkpoint), "--sessions", "1", "--records", "0", "--out", str(tmp_path / "e3"),
                 "--motion-out", str(tmp_path / "m3")]) == 2
    assert not (tmp_path / "e2").exists() and not (tmp_path / "e3").exists()
