"""imitate train and imitate correct end to end on tiny data and a tiny network."""

import dataclasses
import json

import numpy as np
import pytest

from tennislab.cli import main
from tennislab.errors import UserError
from tennislab.imitation.correct import SUMMARY_NAME, CorrectArgs
from tennislab.imitation.correct import run as correct
from tennislab.motion.dataset import load_dataset, write_dataset
from tennislab.rl.ppo import LATEST, read_checkpoint

TINY = ["--env.num-envs", "4", "--env.nthread", "1", "--ppo.horizon", "4", "--ppo.hidden-dims", "16",
        "--ppo.num-mini-batches", "1", "--ppo.num-epochs", "1", "--no-progress-bar"]


@pytest.fixture(scope="module")
def sway_data(tmp_path_factory, sway_clips):
    root = tmp_path_factory.mktemp("imitate")
    valid = np.ones(40, dtype=bool)
    valid[20:22] = False  # a gap: two segments in one clip
    clips = [dataclasses.replace(sway_clips[0], valid=valid), sway_clips[1]]
    write_dataset(root / "data", clips)
    return root


@pytest.fixture(scope="module")
def policy(sway_data):
    run_dir = sway_data / "pretrain"
    assert main(["imitate", "train", str(sway_data / "data"), "--out", str(run_dir), "--iterations", "2", *TINY]) == 0
    return run_dir


def test_train_writes_a_resumable_run(sway_data, policy):
    state = read_checkpoint(policy / LATEST)
    assert state["progress"]["iteration"] == 2 and state["meta"]["stage"] == "pretrain"
    assert (policy / "config_000000.json").is_file() and (policy / "summary.json").is_file()
    # A second start into the same folder must say --resume; with it, the counters carry on.
    assert main(["imitate", "train", str(sway_data / "data"), "--out", str(policy), "--iterations", "1", *TINY]) == 2
    assert main(["imitate", "train", str(sway_data / "data"), "--out", str(policy), "--iterations", "1", "--resume", *TINY]) == 0
    assert read_checkpoint(policy / LATEST)["progress"]["iteration"] == 3


def test_finetune_starts_from_a_checkpoint(sway_data, policy):
    out = sway_data / "finetune"
    assert main(["imitate", "train", str(sway_data / "data"), "--out", str(out), "--stage", "finetune", "--iterations", "1", *TINY]) == 2
    assert main(["imitate", "train", str(sway_data / "data"), "--out", str(out), "--stage", "finetune",
                 "--init-from", str(policy / LATEST), "--iterations", "1", *TINY]) == 0
    state = read_checkpoint(out / LATEST)
    assert state["progress"]["iteration"] == 1 and state["meta"]["stage"] == "finetune"
    assert state["meta"]["env"]["reward"]["power_weight"] > 0
    written = json.loads((out / "config_000000.json").read_text())["config"]
    assert written["power_weight"] == written["env"]["reward"]["power_weight"] == state["meta"]["env"]["reward"]["power_weight"]


def test_annealed_residual_scale_is_saved_and_used(sway_data, policy):
    out = sway_data / "annealed"
    assert main(["imitate", "train", str(sway_data / "data"), "--out", str(out), "--iterations", "2",
                 "--residual-anneal", "0", "1", *TINY]) == 0
    assert read_checkpoint(out / LATEST)["meta"]["env"]["residual_scale"] == 0.0


def test_correct_writes_valid_corrected_clips(sway_data, policy, sway_clips):
    out = sway_data / "corrected"
    summary = correct(CorrectArgs(dataset=sway_data / "data", policy=policy / LATEST, out=out, num_envs=2, nthread=1,
                                  fall_distance_m=10.0))  # no falls here: see the next test
    data = load_dataset(out)
    assert len(data) == 2 and all(e.source == "corrected" for e in data.entries)
    first = data.clip(0)
    source = load_dataset(sway_data / "data").clip(0)
    assert first.num_frames == 40 and first.valid[20:22].sum() == 0 and first.valid.sum() == 38
    # Frame 0 of each segment is the reference itself; later frames are simulated.
    assert np.allclose(first.root_pos[0], source.root_pos[0], atol=1e-5)
    assert not np.allclose(first.root_pos[1:20], source.root_pos[1:20])
    assert first.meta["falls"] == 0 and 0 <= first.meta["tracking_mpjpe_m"] < 0.5
    written = json.loads((out / SUMMARY_NAME).read_text())
    assert written["clips"] == 2 and written["frames"] == 38 + 25 and len(written["per_clip"]) == 2
    assert {"jitter_1e3_m_s3", "foot_sliding_cm"} <= set(written["before"]) and summary["mpjpe_m"] == written["mpjpe_m"]
    assert written["racket_at_own_contacts"] is None, "the sway clips label no contacts"
    with pytest.raises(UserError):  # never into a non-empty folder
        correct(CorrectArgs(dataset=sway_data / "data", policy=policy / LATEST, out=out, num_envs=2, nthread=1))


def test_falls_and_the_stumble_before_them_are_cut_from_the_corrected_clips(sway_data, policy):
    out = sway_data / "corrected_falls"
    # 2 mm of joint error is a fall: the tiny policy falls often, and every fall cuts 2 frames + its own.
    summary = correct(CorrectArgs(dataset=sway_data / "data", policy=policy / LATEST, out=out, num_envs=2, nthread=1,
                                  fall_distance_m=0.002, cut_before_fall_s=2 / 30))
    data = load_dataset(out)
    assert summary["falls"] > 0
    kept = sum(int(data.clip(i).valid.sum()) for i in range(len(data)))
    assert kept < 38 + 25 and summary["kept_fraction"] == pytest.approx(kept / (38 + 25))
    assert 38 + 25 - kept <= 3 * summary["falls"]  # at most the fall's frame and the 2 before it, per fall
    first = data.clip(0)
    assert not first.valid[20:22].any()  # the source's own gap stays a gap
    with pytest.raises(UserError):
        correct(CorrectArgs(dataset=sway_data / "data", policy=policy / LATEST, out=sway_data / "c2", cut_before_fall_s=-1.0))


def test_kept_runs_split_at_cut_frames():
    from tennislab.imitation.correct import kept_runs

    runs = kept_runs(np.arange(8), np.array([1, 1, 0, 1, 1, 1, 0, 0], bool))
    assert [r.tolist() for r in runs] == [[0, 1], [3, 4, 5]]
    assert kept_runs(np.arange(3), np.zeros(3, bool)) == []


def test_bad_inputs_are_one_line_errors(sway_data, tmp_path, capsys):
    data = str(sway_data / "data")
    assert main(["imitate", "correct", data, "--policy", str(tmp_path / "none.pt"), "--out", str(tmp_path / "o")]) == 2
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert main(["imitate", "correct", data, "--policy", str(tmp_path / "junk.pt"), "--out", str(tmp_path / "o")]) == 2
    assert main(["imitate", "train", str(tmp_path), "--out", str(tmp_path / "run"), *TINY]) == 2  # no dataset there
    assert main(["imitate", "train", data, "--out", str(tmp_path / "run"), "--resume", *TINY]) == 2
    assert main(["imitate", "train", data, "--out", str(tmp_path / "run"), "--keep-checkpoints", "-1", *TINY]) == 2
    err = capsys.readouterr().err
    assert "no checkpoint" in err and "not a readable checkpoint" in err and "nothing to resume" in err
    assert "keep_checkpoints 0 (all) or more" in err
    assert "Traceback" not in err and not (tmp_path / "o").exists()
