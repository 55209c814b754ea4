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
    residual, direct = MotionVAE(ModelConfig(**{**SMALL.__dict__, "residual": True})), MotionVAE(SMALL)
    direct.load_state_dict(residual.state_dict())
    z, c = torch.randn(5, 8), torch.randn(5, POSE_DIM)
    a, b = residual.decode(z, c), direct.decode(z, c)
    assert torch.allclose(a[:, :POSE_DIM], c + b[:, :POSE_DIM], atol=1e-6)
    assert torch.allclose(a[:, POSE_DIM:], b[:, POSE_DIM:])
