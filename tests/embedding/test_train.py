import dataclasses
import json

import pytest
import torch

from tennislab.embedding.model import ModelConfig
from tennislab.embedding.rollout import MotionEmbedding
from tennislab.embedding.train import TrainConfig, resume_path, sampling_probability, train
from tennislab.errors import UserError

from .conftest import TINY

def test_scheduled_sampling_ramps_between_the_fractions(tmp_path):
    cfg = TrainConfig(dataset=tmp_path, out=tmp_path / "m.pt", steps=1000)
    assert [sampling_probability(s, cfg) for s in (0, 99, 100, 150, 200, 999)] == [0.0, 0.0, 0.0, 0.5, 1.0, 1.0]


def test_training_learns_and_writes_its_outputs(trained):
    embedding, out = trained
    history = embedding.info["history"]
    assert [h["step"] for h in history] == [20, 40]
    assert out.is_file() and resume_path(out).is_file()
    assert (out.parent / "config.json").is_file()
    manifest = json.loads((out.parent / "manifest.json").read_text())
    metrics = manifest["metrics"]
    assert manifest["samples"]["predicted_frames"] == 40 * 16 * 4 and manifest["data"]["train_clips"] == 5
    assert metrics["phase_frames"] > 0 and metrics["phase_error_mean_deg"] < 180
    assert metrics["rollout"]["finite"]
    loaded = MotionEmbedding.load(out)
    assert loaded.info["metrics"]["steps"] == 40
    x = torch.randn(3, 288)
    z = torch.randn(3, 8)
    assert torch.allclose(loaded.model.decode(z, x), embedding.model.decode(z, x))
    assert 0 < loaded.info["labelled_train_frames"] < loaded.info["known_train_frames"]


def test_training_reduces_the_held_out_loss(rally_dataset, tmp_path, tiny_config):
    short = train(tiny_config(rally_dataset, tmp_path / "a" / "m.pt", steps=2, checkpoint_every=1, quality_seconds=0))
    longer = train(tiny_config(rally_dataset, tmp_path / "b" / "m.pt", steps=80, checkpoint_every=80, quality_seconds=0))
    assert longer.info["history"][-1]["held_out_loss"] < 0.7 * short.info["history"][-1]["held_out_loss"]


def test_resume_continues_where_it_stopped(rally_dataset, tmp_path, tiny_config):
    out = tmp_path / "m.pt"
    train(tiny_config(rally_dataset, out, steps=20, checkpoint_every=10, quality_seconds=0))
    resumed = train(tiny_config(rally_dataset, out, steps=30, checkpoint_every=10, quality_seconds=0, resume=True))
    assert [h["step"] for h in resumed.info["history"]] == [10, 20, 30]
    with pytest.raises(UserError, match="window differs"):
        train(tiny_config(rally_dataset, out, steps=40, window=5, resume=True))
    with pytest.raises(UserError, match="no .* to resume"):
        train(tiny_config(rally_dataset, tmp_path / "other.pt", resume=True))


def test_a_resume_may_change_the_court_cue_gain_and_remeasures(rally_dataset, tmp_path, tiny_config):
    out = tmp_path / "m.pt"
    cue = dataclasses.replace(TINY, court_cue_noise=1.0)
    first = train(tiny_config(rally_dataset, out, model=cue, steps=20, checkpoint_every=10, quality_seconds=1.0))
    again = train(tiny_config(rally_dataset, out, model=dataclasses.replace(cue, court_cue_gain=3.0), steps=20,
                              checkpoint_every=10, quality_seconds=1.0, resume=True))
    loaded = MotionEmbedding.load(out)
    assert loaded.model.config.court_cue_gain == 3.0 and loaded.info["metrics"]["steps"] == 20
    assert loaded.info["metrics"]["rollout"] != first.info["metrics"]["rollout"]
    assert torch.equal(first.model.experts[0].weight, again.model.experts[0].weight)
    with pytest.raises(UserError, match="model differs"):
        train(tiny_config(rally_dataset, out, model=dataclasses.replace(cue, court_cue_noise=0.5), steps=20, resume=True))


def test_bad_configs_are_user_errors(rally_dataset, tmp_path, tiny_config):
    with pytest.raises(UserError, match=".pt"):
        train(tiny_config(rally_dataset, tmp_path / "m.ckpt"))
    with pytest.raises(UserError, match="sampling-ramp"):
        train(tiny_config(rally_dataset, tmp_path / "m.pt", sampling_ramp=(0.5, 0.2)))
    with pytest.raises(UserError, match="no motion dataset"):
        train(tiny_config(tmp_path / "nowhere", tmp_path / "m.pt"))
    with pytest.raises(UserError, match="--model"):
        train(tiny_config(rally_dataset, tmp_path / "m.pt", model=ModelConfig(latent_dim=0)))
    assert not (tmp_path / "m.pt").exists()
