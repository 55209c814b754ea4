"""Latents that make a motion VAE follow given motion: closed-loop, per frame, batched.

A controller acts through latents, so motion that no latent sequence reaches is motion no
controller can play. `fit_latents` finds, frame by frame, the latent whose decoded frame comes
nearest the wanted one, decoding each from the previous *decoded* frame, bounded as a
controller's rollout bounds it (so errors must be corrected, not just avoided). The encoder's
mean starts a few Adam steps on the decoder's error, with the root's court position weighted in
metres: in normalised units a root a metre off costs little next to the other 285 features, yet
it decides where the racket is. Uses: the MVAE's reach metric (quality.latent_reach) and the high-level
controller's demonstrations (tennislab.control.demos).
"""

from __future__ import annotations

import dataclasses

import torch

from tennislab.embedding.features import JOINT_POS, NUM_BODY, POSE_DIM
from tennislab.embedding.rollout import MotionEmbedding, bounded_condition

Tensor = torch.Tensor


@dataclasses.dataclass
class LatentFit:
    latents: Tensor
    """(B, T, latent_dim): the latent of each step, frame t+1 decoded from frame t"""
    features: Tensor
    """(B, T, 288): the decoded frames 1..T"""
    root_error_m: Tensor
    """(B, T): distance of each decoded root from the wanted one"""
    joint_error_m: Tensor
    """(B, T): mean distance of the root-relative joints from the wanted ones"""


def fit_latents(embedding: MotionEmbedding, target: Tensor, iterations: int = 20, lr: float = 0.05,
                root_weight: float = 10.0, latent_clip: float = 4.0) -> LatentFit:
    """Follow target features (B, T+1, 288) from their first frame; see the module docstring.
    `latent_clip` bounds the latents as the controller's character does."""
    if target.dim() != 3 or target.shape[-1] != POSE_DIM or target.shape[1] < 2:
        raise ValueError(f"target must be (B, T+1 >= 2, {POSE_DIM}) features, got {tuple(target.shape)}")
    model, norm = embedding.model, embedding.normalizer
    wanted = norm.normalize(target.float())
    condition = wanted[:, 0]
    latents, decoded = [], []
    for t in range(1, wanted.shape[1]):
        z = best_latent(embedding, condition, wanted[:, t], iterations, lr, root_weight, latent_clip)
        with torch.no_grad():
            condition = bounded_condition(model.decode(z, condition)[:, :POSE_DIM])
        latents.append(z)
        decoded.append(condition)
    features = norm.denormalize(torch.stack(decoded, dim=1))
    truth = target[:, 1:].float()
    joints = lambda f: f[..., JOINT_POS].reshape(*f.shape[:-1], NUM_BODY, 3)  # noqa: E731
    return LatentFit(
        latents=torch.stack(latents, dim=1), features=features,
        root_error_m=(features[..., :3] - truth[..., :3]).norm(dim=-1),
        joint_error_m=(joints(features) - joints(truth)).norm(dim=-1).mean(-1),
    )


def best_latent(embedding: MotionEmbedding, condition: Tensor, goal: Tensor, iterations: int = 20, lr: float = 0.05,
                root_weight: float = 10.0, latent_clip: float = 4.0) -> Tensor:
    """(B, latent_dim) latents whose frames decoded from `condition` come nearest `goal` (both
    (B, 288), normalised): the encoder's mean, refined by Adam (see the module docstring)."""
    model, root_scale = embedding.model, embedding.normalizer.std[:2]
    with torch.no_grad():
        z0, _ = model.encode(goal, condition)
    z = z0.clamp(-latent_clip, latent_clip).requires_grad_(True)
    opt = torch.optim.Adam([z], lr=lr)
    with torch.enable_grad():
        for _ in range(iterations):
            diff = model.decode(z, condition)[:, :POSE_DIM] - goal
            loss = diff.pow(2).mean(-1) + root_weight * (diff[:, :2] * root_scale).pow(2).sum(-1)
            opt.zero_grad()
            loss.sum().backward()
            opt.step()
            with torch.no_grad():
                z.clamp_(-latent_clip, latent_clip)
    return z.detach()
