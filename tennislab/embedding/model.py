"""The conditional motion VAE (Ling et al. 2020, as the paper adapts it in section 6).

Encoder q(z | x_t, x_{t-1}): an ELU MLP. Decoder p(x_t, phase_t | z, x_{t-1}): a mixture of
experts whose gating network (a 64-64 ELU MLP of z and x_{t-1}) blends the experts' layers
(MANN-style); z is fed to every decoder layer, so the decoder cannot learn to ignore it by
burying it under the pose. All poses are normalised features (features.py); the decoder's output
is the normalised next pose (with ModelConfig.residual the experts predict its change from the
previous one) followed by (sin, cos) of its phase.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import torch
from torch import nn

from tennislab.embedding.features import PHASE_DIM, POSE_DIM

Tensor = torch.Tensor


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Network sizes. Defaults: the original code's (facts.md, "Motion VAE")."""

    latent_dim: int = 32
    encoder_hidden: int = 256
    """width of the encoder's two ELU layers"""
    num_experts: int = 6
    expert_hidden: int = 256
    """width of each expert's two hidden layers"""
    gate_hidden: int = 64
    """width of the gating network's two ELU layers"""
    residual: bool = False
    """decode the next pose as the previous pose plus a predicted change, instead of the pose
    itself. Off by default: with it, our short CPU runs fitted better but their rollouts diverged
    (errors integrate); predicting the global pose itself keeps rollouts on the court."""
    plane_invariant: bool = True
    """the networks never see where on the court the player stands: the root's x and y are taken
    relative to the previous frame's (the decoder predicts the step, added back to the previous
    position). Beyond the paper, whose features are global: with a few minutes of training data a
    globally conditioned MVAE ties each motion to where it stood in the data and cannot carry the
    player to a ball elsewhere (measured: the best latents a per-frame optimiser finds leave the
    root of a held-out rally 0.58 m from its data on average). Checkpoints without this field
    were trained globally and load with it off."""
    court_cue_noise: Optional[float] = None
    """with plane_invariant: None, the networks see nothing of the court position; a value, they
    see the root's court x, y as a coarse cue, blurred in training by Gaussian noise of this
    standard deviation (in the normaliser's units, i.e. the data's spread of x, y). A sharp cue
    ties each motion to where it stood in the data (the globally conditioned MVAE); none lets
    random latents wander off the court; a blurred one can only say roughly where the player is,
    enough to lean back toward where the data stood, too little to snap to it."""
    court_cue_gain: float = 1.0
    """with court_cue_noise: in use (not in training) the cue is multiplied by this. Above 1 the
    networks are told the player stands further from the middle of the data than it does, so they
    lean back toward it harder. Training never sees it, so it may be changed on a trained model
    (`tennislab embed train ... --resume --model.court-cue-gain G` re-measures at the same step).
    Measured on 2026-12-18 on rh1's keyed-swing cue MVAE (16 random-latent 30 s rollouts, seeds 2
    and 3, with a throwaway script that is not kept): on court 0.92 at gain 1, 0.98 at 2, 3 and 4;
    jitter 0.67, 0.68, 0.72, 0.73 (data 0.74); latent reach 2.9 cm at 1, 2 and 3. What the
    resume command above re-measures (seed 0) is in models/embedding/rh1/manifest.json. The
    shipped MVAEs use 2."""

    def validate(self) -> None:
        for name in ("latent_dim", "encoder_hidden", "num_experts", "expert_hidden", "gate_hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.court_cue_noise is not None and (self.court_cue_noise < 0 or not self.plane_invariant):
            raise ValueError("court_cue_noise must be >= 0 and needs plane_invariant")
        if self.court_cue_gain <= 0 or (self.court_cue_gain != 1.0 and self.court_cue_noise is None):
            raise ValueError("court_cue_gain must be positive and needs court_cue_noise")


class ExpertLayer(nn.Module):
    """A linear layer per expert, blended per sample by the gate: sum_k g_k (W_k x + b_k).

    Blending outputs equals blending weights (the layer is linear in W), and one matmul against all
    experts' weights side by side is cheaper than building a weight matrix per sample.
    """

    def __init__(self, num_experts: int, in_dim: int, out_dim: int):
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(in_dim, num_experts * out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(num_experts, out_dim).uniform_(-bound, bound))
        self.num_experts, self.out_dim = num_experts, out_dim

    def forward(self, x: Tensor, gate: Tensor) -> Tensor:
        per_expert = (x @ self.weight).view(*x.shape[:-1], self.num_experts, self.out_dim) + self.bias
        return (gate.unsqueeze(-1) * per_expert).sum(-2)


class MotionVAE(nn.Module):
    def __init__(self, config: ModelConfig = ModelConfig()):
        super().__init__()
        config.validate()
        self.config = config
        z, h, e, g = config.latent_dim, config.encoder_hidden, config.expert_hidden, config.gate_hidden
        self.encoder = nn.Sequential(
            nn.Linear(2 * POSE_DIM, h), nn.ELU(), nn.Linear(h, h), nn.ELU(), nn.Linear(h, 2 * z)
        )
        self.gate = nn.Sequential(
            nn.Linear(z + POSE_DIM, g), nn.ELU(), nn.Linear(g, g), nn.ELU(), nn.Linear(g, config.num_experts)
        )
        k = config.num_experts
        self.experts = nn.ModuleList(
            [ExpertLayer(k, z + POSE_DIM, e), ExpertLayer(k, z + e, e), ExpertLayer(k, z + e, POSE_DIM + PHASE_DIM)]
        )

    def _planar(self, condition: Tensor) -> tuple[Tensor, Tensor]:
        """(the condition the networks see, the root xy it was moved by): with plane_invariant,
        the condition's root stands at x = y = 0 (in normalised units; both frames share one
        normaliser, so a shift is the same number for the pose and its condition)."""
        shift = torch.zeros_like(condition[..., :2])
        if self.config.plane_invariant:
            shift = condition[..., :2]
            noise = self.config.court_cue_noise
            if noise is None:
                cue = torch.zeros_like(shift)
            else:
                cue = shift + noise * torch.randn_like(shift) if self.training else self.config.court_cue_gain * shift
            condition = torch.cat([cue, condition[..., 2:]], dim=-1)
        return condition, shift

    def encode(self, pose: Tensor, condition: Tensor) -> tuple[Tensor, Tensor]:
        """Mean and log-variance of q(z | pose, previous pose), both (..., latent_dim)."""
        condition, shift = self._planar(condition)
        pose = torch.cat([pose[..., :2] - shift, pose[..., 2:]], dim=-1)
        mu, logvar = self.encoder(torch.cat([pose, condition], dim=-1)).chunk(2, dim=-1)
        return mu, logvar.clamp(-20.0, 10.0)

    def decode(self, z: Tensor, condition: Tensor) -> Tensor:
        """(..., 288 + 2): the normalised next pose and (sin, cos) of its phase."""
        condition, shift = self._planar(condition)
        gate = torch.softmax(self.gate(torch.cat([z, condition], dim=-1)), dim=-1)
        h = condition
        for i, layer in enumerate(self.experts):
            h = layer(torch.cat([z, h], dim=-1), gate)
            if i < len(self.experts) - 1:
                h = nn.functional.elu(h)
        if self.config.residual:
            h = torch.cat([condition + h[..., :POSE_DIM], h[..., POSE_DIM:]], dim=-1)
        return torch.cat([h[..., :2] + shift, h[..., 2:]], dim=-1)

    def forward(self, pose: Tensor, condition: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Reconstruction through a sampled latent: (decoder output, mu, logvar)."""
        mu, logvar = self.encode(pose, condition)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        return self.decode(z, condition), mu, logvar


def kl_divergence(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(q || N(0, I)) per latent dimension, averaged over dimensions and samples.

    Averaged (not summed) over dimensions so that beta weighs it against the per-feature mean
    squared error on the same scale whatever the latent size.
    """
    return (-0.5 * (1.0 + logvar - mu.pow(2) - logvar.exp())).mean()
