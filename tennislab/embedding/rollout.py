"""Batched autoregressive decoding with a trained motion VAE: the high-level policy's action space.

`MotionEmbedding.load(path)` reads a checkpoint for inference (the encoder is not needed but kept).
`Rollout` steps any number of characters at once: each `step(z)` decodes one frame per character
from its previous frame and a latent (B, latent_dim), all in one batched pass. `rollout_clip` rolls
one character out into a MotionClip.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

from tennislab.embedding.features import POSE_DIM, Normalizer, features_to_pose
from tennislab.embedding.model import ModelConfig, MotionVAE
from tennislab.errors import UserError
from tennislab.humanoid.skeleton import BodyShape
from tennislab.motion.clip import Contact, MotionClip
from tennislab.motion.phase import TWO_PI

Tensor = torch.Tensor
CHECKPOINT_FORMAT = "tennislab-motion-vae"
CHECKPOINT_VERSION = 1


@dataclasses.dataclass
class MotionEmbedding:
    """A trained motion VAE with what it needs to decode: normalisation, ready poses, frame rate."""

    model: MotionVAE
    normalizer: Normalizer
    start_poses: Tensor
    """(S, 288) feature frames of ready poses from the training data, to start rollouts from"""
    fps: float
    shape: BodyShape
    handedness: str
    backhand: str
    style: str
    info: dict[str, Any]
    """training provenance and measured metrics (data, steps, root range, jitter...)"""

    @property
    def latent_dim(self) -> int:
        return self.model.config.latent_dim

    def to_checkpoint(self) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "model_config": dataclasses.asdict(self.model.config),
            "state_dict": self.model.state_dict(),
            "normalizer": self.normalizer.state_dict(),
            "start_poses": self.start_poses,
            "fps": self.fps,
            "shape": dataclasses.asdict(self.shape),
            "handedness": self.handedness,
            "backhand": self.backhand,
            "style": self.style,
            "info": self.info,
        }

    @classmethod
    def from_checkpoint(cls, data: dict[str, Any], source: str | Path = "this") -> "MotionEmbedding":
        """`source` names the data in the error for data of another kind or version."""
        if data.get("format") != CHECKPOINT_FORMAT or data.get("version") != CHECKPOINT_VERSION:
            raise UserError(f"{source} is not a motion VAE checkpoint of version {CHECKPOINT_VERSION}, one from `tennislab embed train` "
                            f"(format {data.get('format')!r}, version {data.get('version')!r})")
        model = MotionVAE(ModelConfig(**{"plane_invariant": False, **data["model_config"]}))
        model.load_state_dict(data["state_dict"])
        model.eval()
        return cls(
            model=model,
            normalizer=Normalizer.from_state_dict(data["normalizer"]),
            start_poses=data["start_poses"].float(),
            fps=float(data["fps"]),
            shape=BodyShape(**data["shape"]),
            handedness=data["handedness"],
            backhand=data["backhand"],
            style=data["style"],
            info=dict(data["info"]),
        )

    @classmethod
    def load(cls, path: str | Path) -> "MotionEmbedding":
        path = Path(path)
        if not path.is_file():
            raise UserError(f"motion VAE checkpoint not found: {path}")
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # torch raises many types for a damaged or foreign file
            raise UserError(f"{path} is not a readable motion VAE checkpoint (torch.load: {type(err).__name__})") from None
        if not isinstance(data, dict):
            raise UserError(f"{path} is not a motion VAE checkpoint")
        return cls.from_checkpoint(data, path)


@dataclasses.dataclass
class DecodedFrame:
    """One decoded frame of a batch of characters."""

    features: Tensor
    """(B, 288) pose features (court coordinates, not normalised)"""
    phase: Tensor
    """(B,) motion phase in [0, 2 pi): pi at the player's own contact"""
    root_pos: Optional[Tensor] = None
    """(B, 3), where the rollout decodes poses"""
    rotations: Optional[Tensor] = None
    """(B, 24, 4) local joint rotations, where the rollout decodes poses"""


class Rollout:
    """Autoregressive generation for a batch of characters (one per environment).

    Each step feeds the decoder's normalised output back as the next condition, as in training
    with scheduled sampling at its end. `decode_poses=False` skips the 6D -> quaternion
    conversion for callers that use the features only.
    """

    def __init__(self, embedding: MotionEmbedding, start: Tensor, decode_poses: bool = True):
        if start.dim() != 2 or start.shape[1] != POSE_DIM:
            raise ValueError(f"start poses must be (B, {POSE_DIM}) features, got {tuple(start.shape)}")
        self.embedding = embedding
        self.decode_poses = decode_poses
        self.condition = embedding.normalizer.normalize(start.float())
        self.root = start[:, :3].float().clone()

    @property
    def batch_size(self) -> int:
        return int(self.condition.shape[0])

    @torch.no_grad()
    def step(self, z: Tensor) -> DecodedFrame:
        if z.shape != (self.batch_size, self.embedding.latent_dim):
            raise ValueError(f"latents must be ({self.batch_size}, {self.embedding.latent_dim}), got {tuple(z.shape)}")
        out = self.embedding.model.decode(z.float(), self.condition)
        self.condition = bounded_condition(out[:, :POSE_DIM])
        features = self.embedding.normalizer.denormalize(self.condition)
        phase = torch.remainder(torch.atan2(out[:, POSE_DIM], out[:, POSE_DIM + 1]), TWO_PI)
        frame = DecodedFrame(features=features, phase=phase)
        if self.decode_poses:
            frame.root_pos, frame.rotations = features_to_pose(features, self.root, self.embedding.fps)
            self.root = frame.root_pos
        else:
            self.root = features[:, :3]
        return frame


CONDITION_BOUND = 6.0
"""normalised features fed back into the decoder are clipped to +- this many data standard
deviations (the root's court x, y excepted: a player may stand anywhere). The training frames lie
within it; past it the decoder extrapolates, and fed back, an extrapolated frame can grow without
end (measured: one of four 30 s random-latent rollouts of the plane-invariant rh1 MVAE reached
1e8 m before this bound)."""


def bounded_condition(frame: Tensor) -> Tensor:
    """A decoded normalised frame (B, 288) made safe to condition the next decode on."""
    return torch.cat([frame[:, :2], frame[:, 2:].clamp(-CONDITION_BOUND, CONDITION_BOUND)], dim=1)


LATENT_CORRELATION = 0.95
"""default frame-to-frame correlation of random latents (see random_latents)"""


def random_latents(frames: int, batch: int, dim: int, generator: torch.Generator, correlation: float = LATENT_CORRELATION) -> Tensor:
    """(frames, batch, dim) random latents: each frame's a draw from the VAE's prior N(0, I),
    correlated with the frame before by `correlation` (an AR(1) process, z_t = c z_{t-1} +
    sqrt(1 - c^2) e_t). Independent draws every frame (correlation 0) change the transition at
    30 Hz and make the motion jerky; the original code drove recovery with a latent random walk,
    and this is a random walk that stays on the prior."""
    if not 0.0 <= correlation < 1.0:
        raise UserError(f"latent correlation must be in [0, 1), got {correlation}")
    noise = torch.randn(frames, batch, dim, generator=generator)
    if frames == 0:
        return noise
    keep = (1.0 - correlation**2) ** 0.5
    out = [noise[0]]
    for e in noise[1:]:
        out.append(correlation * out[-1] + keep * e)
    return torch.stack(out)


def start_features(embedding: MotionEmbedding, count: int, generator: torch.Generator, index: Optional[int] = None) -> Tensor:
    """(count, 288) ready poses: the one at `index`, or drawn at random from the checkpoint's."""
    n = embedding.start_poses.shape[0]
    if index is not None:
        if not 0 <= index < n:
            raise UserError(f"start pose {index} is outside the checkpoint's {n} ready poses")
        return embedding.start_poses[index].expand(count, -1).clone()
    return embedding.start_poses[torch.randint(n, (count,), generator=generator)]


def rollout_batch(embedding: MotionEmbedding, latents: Tensor, start: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Roll B characters through latents (T, B, latent_dim) from start features (B, 288).

    Returns root positions (B, T+1, 3), rotations (B, T+1, 24, 4) and phase (B, T+1), the start
    pose first (its phase is that of the first decoded frame: the start pose carries none).
    """
    rollout = Rollout(embedding, start)
    root0, rot0 = features_to_pose(start.float(), None, embedding.fps)
    roots, rots, phases = [root0], [rot0], []
    for z in latents:
        frame = rollout.step(z)
        roots.append(frame.root_pos)
        rots.append(frame.rotations)
        phases.append(frame.phase)
    phase = torch.stack([phases[0]] + phases, dim=1) if phases else torch.zeros(start.shape[0], 1)
    return torch.stack(roots, dim=1), torch.stack(rots, dim=1), phase


def phase_contacts(phase: np.ndarray) -> list[Contact]:
    """Contacts where the phase passes pi (own hit) or wraps past 2 pi (the opponent's hit)."""
    step = np.remainder(np.diff(phase), TWO_PI)
    forward = step < np.pi
    own = forward & (phase[:-1] < np.pi) & (phase[:-1] + step >= np.pi)
    opponent = forward & (phase[:-1] + step >= TWO_PI)
    contacts = [Contact(frame=int(t) + 1, own=True) for t in np.flatnonzero(own)]
    contacts += [Contact(frame=int(t) + 1, own=False) for t in np.flatnonzero(opponent & ~own)]
    return sorted(contacts, key=lambda c: c.frame)


def rollout_clip(
    embedding: MotionEmbedding,
    frames: int,
    latents: Optional[Tensor] = None,
    seed: int = 0,
    start_index: Optional[int] = None,
    correlation: float = LATENT_CORRELATION,
) -> MotionClip:
    """One character rolled out for `frames` decoded frames into a MotionClip.

    Random latents come from random_latents (`correlation`); a given latent sequence (frames,
    latent_dim) replaces them. The clip's contacts are read off the predicted phase, and the
    phase itself is kept in `meta["phase"]`.
    """
    generator = torch.Generator().manual_seed(seed)
    latents_given = latents is not None
    if latents is None:
        latents = random_latents(frames, 1, embedding.latent_dim, generator, correlation)
    else:
        if latents.dim() != 2 or latents.shape[1] != embedding.latent_dim:
            raise UserError(f"a latent sequence must be (frames, {embedding.latent_dim}), got {tuple(latents.shape)}")
        if not torch.isfinite(latents).all():
            raise UserError("the latent sequence holds NaN or infinite values")
        latents = latents[:, None, :]
    start = start_features(embedding, 1, generator, start_index)
    root, rotations, phase = rollout_batch(embedding, latents, start)
    if not (torch.isfinite(root).all() and torch.isfinite(rotations).all()):
        raise UserError("the rollout diverged to non-finite poses; the checkpoint is unusable")
    theta = phase[0].numpy().astype(np.float64)
    return MotionClip(
        fps=embedding.fps,
        root_pos=root[0].double().numpy(),
        rotations=rotations[0].double().numpy(),
        shape=embedding.shape,
        source="generated",
        player=f"mvae-{embedding.style}",
        handedness=embedding.handedness,
        backhand=embedding.backhand,
        contacts=phase_contacts(theta),
        meta={"name": "mvae_rollout", "generator": "tennislab.embedding", "seed": seed, "latent_correlation": None if latents_given else correlation, "phase": [round(float(t), 4) for t in theta]},
    )
