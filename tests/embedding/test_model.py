import pytest
import torch

from tennislab.embedding.features import PHASE_DIM, POSE_DIM
from tennislab.embedding.model import ExpertLayer, ModelConfig, MotionVAE, kl_divergence

SMALL = ModelConfig(latent_dim=8, encoder_hidden=32, num_experts=3, expert_hidden=32, gate_hidden=16)


def test_expert_layer_equals_blending_the_experts_weights():
    torch.manual_seed(0)
    layer = ExpertLayer(3, 5, 4)
    x = torch.randn(7, 5)
    gate = torch.softmax(torch.randn(7, 3), dim=-1)
    w = layer.weight.view(5, 3, 4)
    blended_w = torch.einsum("bk,iko->bio", gate, w)
    blended_b = gate @ layer.bias
    expected = torch.einsum("bi,bio->bo", x, blended_w) + blended_b
    assert torch.allclose(layer(x, gate), expected, atol=1e-6)
    # one-hot gates pick one expert
    one = torch.zeros(7, 3)
    one[:, 1] = 1.0
    assert torch.allclose(layer(x, one), x @ w[:, 1] + layer.bias[1], atol=1e-6)


def test_shapes_and_latent_use():
    torch.manual_seed(0)
    model = MotionVAE(SMALL)
    pose, condition = torch.randn(4, POSE_DIM), torch.randn(4, POSE_DIM)
    out, mu, logvar = model(pose, condition)
    assert out.shape == (4, POSE_DIM + PHASE_DIM) and mu.shape == logvar.shape == (4, 8)
    a = model.decode(torch.zeros(4, 8), condition)
    b = model.decode(torch.ones(4, 8), condition)
    assert (a - b).abs().max() > 1e-3  # the decoder sees z


def test_kl_is_zero_only_at_the_prior():
    zero = torch.zeros(3, 8)
    assert kl_divergence(zero, zero) == 0
    assert kl_divergence(zero + 1.0, zero) > 0.4
    assert kl_divergence(zero, zero - 2.0) > 0


def test_bad_sizes_are_refused():
    import pytest

    with pytest.raises(ValueError):
        MotionVAE(ModelConfig(num_experts=0))


def test_residual_decoder_predicts_the_change():
    torch.manual_seed(0)
    glob = ModelConfig(**{**SMALL.__dict__, "plane_invariant": False})
    residual, direct = MotionVAE(ModelConfig(**{**glob.__dict__, "residual": True})), MotionVAE(glob)
    direct.load_state_dict(residual.state_dict())
    z, c = torch.randn(5, 8), torch.randn(5, POSE_DIM)
    a, b = residual.decode(z, c), direct.decode(z, c)
    assert torch.allclose(a[:, :POSE_DIM], c + b[:, :POSE_DIM], atol=1e-6)
    assert torch.allclose(a[:, POSE_DIM:], b[:, POSE_DIM:])


def test_plane_invariant_model_moves_with_the_player():
    """Shifting the previous pose and the encoded pose across the court shifts the decoded root
    by as much and changes nothing else: the networks do not see court x, y."""
    torch.manual_seed(0)
    model = MotionVAE(SMALL)
    assert SMALL.plane_invariant
    pose, condition, z = torch.randn(4, POSE_DIM), torch.randn(4, POSE_DIM), torch.randn(4, 8)
    shift = torch.zeros(POSE_DIM)
    shift[:2] = torch.tensor([1.5, -0.7])
    a, b = model.decode(z, condition), model.decode(z, condition + shift)
    assert torch.allclose(b[:, :2], a[:, :2] + shift[:2], atol=1e-5)
    assert torch.allclose(b[:, 2:], a[:, 2:], atol=1e-5)
    mu_a, _ = model.encode(pose, condition)
    mu_b, _ = model.encode(pose + shift, condition + shift)
    assert torch.allclose(mu_a, mu_b, atol=1e-5)
    # a globally conditioned model does see the shift
    glob = MotionVAE(ModelConfig(**{**SMALL.__dict__, "plane_invariant": False}))
    assert (glob.decode(z, condition + shift)[:, 2:] - glob.decode(z, condition)[:, 2:]).abs().max() > 1e-3


def test_the_court_cue_is_blurred_in_training_and_sharp_in_use():
    """With a court cue the networks do see where the player stands: exactly when rolled out,
    through noise in training; the decoded root still moves with the previous one."""
    torch.manual_seed(0)
    model = MotionVAE(ModelConfig(**{**SMALL.__dict__, "court_cue_noise": 0.5}))
    condition, z = torch.randn(4, POSE_DIM), torch.randn(4, 8)
    shift = torch.zeros(POSE_DIM)
    shift[:2] = torch.tensor([1.5, -0.7])
    model.eval()
    a, b = model.decode(z, condition), model.decode(z, condition + shift)
    assert torch.equal(a, model.decode(z, condition))
    assert (b[:, 2:] - a[:, 2:]).abs().max() > 1e-3
    model.train()
    assert (model.decode(z, condition) - model.decode(z, condition)).abs().max() > 1e-4
    sharp = MotionVAE(ModelConfig(**{**SMALL.__dict__, "court_cue_noise": 0.0}))
    sharp.load_state_dict(model.state_dict())
    model.eval()
    assert torch.allclose(sharp.decode(z, condition), model.decode(z, condition))
    for bad in ({"court_cue_noise": -0.1}, {"court_cue_noise": 0.5, "plane_invariant": False},
                {"court_cue_gain": 2.0}, {"court_cue_noise": 0.5, "court_cue_gain": 0.0}):
        with pytest.raises(ValueError):
            MotionVAE(ModelConfig(**{**SMALL.__dict__, **bad}))


def test_the_court_cue_gain_scales_the_cue_in_use_only():
    """A gain g makes the networks see a player at court cue c as one at g * c when rolled out;
    training (whose cue is noisy) is untouched, so the trained weights need no change."""
    torch.manual_seed(0)
    plain = MotionVAE(ModelConfig(**{**SMALL.__dict__, "court_cue_noise": 0.5}))
    gained = MotionVAE(ModelConfig(**{**SMALL.__dict__, "court_cue_noise": 0.5, "court_cue_gain": 3.0}))
    gained.load_state_dict(plain.state_dict())
    plain.eval()
    gained.eval()
    condition, z = torch.randn(4, POSE_DIM), torch.randn(4, 8)
    tripled = condition.clone()
    tripled[:, :2] *= 3.0
    a, b = gained.decode(z, condition), plain.decode(z, tripled)
    # the same motion, but each decoded from (and added back to) its own root position
    assert torch.allclose(a[:, 2:], b[:, 2:], atol=1e-5)
    assert torch.allclose(a[:, :2] - condition[:, :2], b[:, :2] - tripled[:, :2], atol=1e-5)
    assert (a[:, 2:] - plain.decode(z, condition)[:, 2:]).abs().max() > 1e-3
    for model in (plain, gained):
        model.train()
    torch.manual_seed(1)
    c = plain.decode(z, condition)
    torch.manual_seed(1)
    assert torch.equal(c, gained.decode(z, condition))


def test_checkpoints_from_before_plane_invariance_load_global():
    import dataclasses

    from tennislab.embedding.features import Normalizer
    from tennislab.embedding.rollout import MotionEmbedding
    from tennislab.humanoid.skeleton import BodyShape

    model = MotionVAE(SMALL)
    emb = MotionEmbedding(model, Normalizer(torch.zeros(POSE_DIM), torch.ones(POSE_DIM)), torch.zeros(2, POSE_DIM), 30.0,
                          BodyShape(), "right", "one", "rh1", {})
    data = emb.to_checkpoint()
    assert MotionEmbedding.from_checkpoint(data).model.config.plane_invariant
    old = dict(data, model_config={k: v for k, v in dataclasses.asdict(SMALL).items() if k != "plane_invariant"})
    assert not MotionEmbedding.from_checkpoint(old).model.config.plane_invariant
