"""Quality of the shipped checkpoints (models/embedding/<style>/) and of the checks themselves."""

import json
import math
from pathlib import Path

import pytest
import torch

from tennislab.embedding.features import POSE_DIM, Normalizer
from tennislab.embedding.model import ModelConfig, MotionVAE
from tennislab.embedding.quality import angle_error, rollout_quality
from tennislab.embedding.rollout import MotionEmbedding
from tennislab.humanoid.skeleton import BodyShape

MODELS = Path(__file__).resolve().parents[2] / "models" / "embedding"
STYLES = ("rh1", "rh2", "lh2")


@pytest.mark.parametrize("style", STYLES)
def test_shipped_checkpoint_rolls_out_30_seconds_upright_and_smooth(style):
    embedding = MotionEmbedding.load(MODELS / style / "mvae.pt")
    assert embedding.style == style
    q = rollout_quality(embedding, seconds=30.0, rollouts=8, seed=11)
    assert q.finite
    assert q.upright_fraction >= 0.93
    # A plane-invariant MVAE takes any latent sequence a controller picks from anywhere, and its
    # motion is smoother than the data. Without a court cue nothing ties it to where the data
    # stood and random latents wander off the court (see the manifests); with the blurred cue
    # they stay on it (lh2 at court_cue_gain 2, 8 rollouts, seeds 11-14: on court 0.95-0.99).
    # Four rollouts are too few for the jitter: lh2 at seed 11 gave 0.788 against its data's
    # 0.782 (0.68-0.77 at seeds 12-14); eight gave 0.67-0.74 at seeds 11-14.
    assert embedding.model.config.plane_invariant
    if embedding.model.config.court_cue_noise is not None:
        assert q.on_court_fraction >= 0.9
    reach = json.loads((MODELS / style / "manifest.json").read_text())["metrics"]["latent_reach"]
    assert reach["clips"] > 0 and reach["root_error_mean_m"] < 0.1
    assert q.jitter < q.data_jitter


@pytest.mark.parametrize("style", STYLES)
def test_shipped_manifest_reports_the_held_out_phase_error(style):
    manifest = json.loads((MODELS / style / "manifest.json").read_text())
    metrics = manifest["metrics"]
    assert metrics["phase_frames"] > 100
    assert math.isfinite(metrics["phase_error_mean_deg"]) and metrics["phase_error_mean_deg"] < 45
    assert manifest["style"] == style and manifest["samples"]["predicted_frames"] > 0
    assert (MODELS / style / "mvae.pt").stat().st_size < 5_000_000


class _Walker(MotionVAE):
    """A 'decoder' that copies the pose and walks the root 0.2 m per frame along -y."""

    def decode(self, z, condition):
        out = torch.cat([condition, torch.zeros(*condition.shape[:-1], 2)], dim=-1)
        out[..., 1] -= 0.2
        return out


def test_the_checks_catch_a_drifting_model():
    start = torch.zeros(1, POSE_DIM)
    start[:, :3] = torch.tensor([0.0, -11.0, 0.9])
    start[:, -144:] = torch.tensor([1.0, 0, 0, 0, 1.0, 0]).repeat(24)  # identity rotations
    info = {"root_min": [-1.0, -12.0, 0.8], "root_max": [1.0, -10.0, 1.0], "root_mean": [0.0, -11.0, 0.9], "data_jitter": 1.0}
    walker = MotionEmbedding(_Walker(ModelConfig(latent_dim=2, encoder_hidden=4, num_experts=1, expert_hidden=4, gate_hidden=4)),
                             Normalizer(torch.zeros(POSE_DIM), torch.ones(POSE_DIM)), start, 30.0,
                             BodyShape(), "right", "two", "t", info)
    q = rollout_quality(walker, seconds=2.0, rollouts=2)
    assert q.finite and q.upright_fraction == 1.0
    # 0.2 m/frame from y = -11: past the back fence (y < -18.3) after ~37 frames, out of the data box after ~10
    assert q.on_court_fraction < 0.7 and q.inside_data_fraction < 0.2
    assert q.last_second_distance_m > 5.0


def test_angle_error_wraps():
    e = angle_error(torch.tensor([0.1, 6.2, 3.0]), torch.tensor([6.2, 0.1, 0.0]))
    assert torch.allclose(e, torch.tensor([2 * math.pi - 6.1, 2 * math.pi - 6.1, 3.0]), atol=1e-5)
