"""Quality checks of a motion VAE: long random-latent rollouts, the phase on held-out frames, and
how closely latents can make it follow held-out motion (its reach: what a controller can play).

A usable embedding keeps a character on its half of the court, upright, inside the region its
training data covers (no drift), finite, and no jerkier than the data it learned from
(tennislab.motion.metrics.jitter, the paper's Table 3 metric).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from tennislab.court.geometry import BASELINE_Y, DOUBLES_HALF_WIDTH, RUNOFF_BEHIND, RUNOFF_SIDE
from tennislab.embedding.data import ClipFeatures
from tennislab.embedding.features import POSE_DIM
from tennislab.embedding.rollout import LATENT_CORRELATION, MotionEmbedding, random_latents, rollout_batch, start_features
from tennislab.humanoid.skeleton import JOINT_INDEX, joint_offsets
from tennislab.kinematics.fk import forward_kinematics
from tennislab.motion.metrics import jitter
from tennislab.motion.phase import TWO_PI

UPRIGHT_MIN_COS = 0.5
"""a pose is upright when the pelvis-to-neck direction is within 60 degrees of vertical"""
PELVIS_HEIGHT_RANGE_M = (0.1, 1.4)
"""and its pelvis is above the court and below a jump's height (the generated library's deepest
lunges put the pelvis 0.13 m above the ground)"""
DATA_BOX_MARGIN_M = 1.0
"""a root further than this outside the training data's root bounding box has drifted"""


@dataclasses.dataclass
class RolloutQuality:
    rollouts: int
    seconds: float
    latent_correlation: float
    finite: bool
    on_court_fraction: float
    """frames whose root is on the player's half of the court or its surround"""
    upright_fraction: float
    """frames upright (upright_mask)"""
    data_upright_fraction: float
    """the same fraction over the training data, as measured when training"""
    inside_data_fraction: float
    """frames whose root lies within DATA_BOX_MARGIN_M of the training data's root box"""
    last_second_distance_m: float
    """largest distance, over rollouts, of the mean root over the last second from the data's mean root"""
    jitter: float
    """10^3 m/s^3, the generated motion's (lower is smoother)"""
    data_jitter: float
    """10^3 m/s^3, the training data's, as measured when training"""


def upright_mask(positions: torch.Tensor) -> torch.Tensor:
    """(...,) whether each pose of joint positions (..., 24, 3) is upright (see UPRIGHT_MIN_COS)."""
    pelvis = positions[..., JOINT_INDEX["Pelvis"], :]
    spine = positions[..., JOINT_INDEX["Neck"], :] - pelvis
    up_cos = spine[..., 2] / spine.norm(dim=-1).clamp_min(1e-9)
    lo, hi = PELVIS_HEIGHT_RANGE_M
    return (up_cos >= UPRIGHT_MIN_COS) & (pelvis[..., 2] >= lo) & (pelvis[..., 2] <= hi)


def rollout_quality(
    embedding: MotionEmbedding, seconds: float = 30.0, rollouts: int = 16, seed: int = 0, correlation: float = LATENT_CORRELATION
) -> RolloutQuality:
    """Roll `rollouts` characters for `seconds` with random latents (random_latents) and measure them."""
    generator = torch.Generator().manual_seed(seed)
    frames = int(round(seconds * embedding.fps))
    start = start_features(embedding, rollouts, generator)
    latents = random_latents(frames, rollouts, embedding.latent_dim, generator, correlation)
    root, rotations, _ = rollout_batch(embedding, latents, start)
    finite = bool(torch.isfinite(root).all() and torch.isfinite(rotations).all())
    data_upright = float(embedding.info.get("data_upright_fraction", float("nan")))
    if not finite:
        nan = float("nan")
        return RolloutQuality(rollouts, seconds, correlation, False, 0.0, 0.0, data_upright, 0.0, nan, nan, float(embedding.info["data_jitter"]))
    positions, _ = forward_kinematics(root.double(), rotations.double(), joint_offsets(embedding.shape))
    xy = root[..., :2].double()
    on_court = (xy[..., 0].abs() <= DOUBLES_HALF_WIDTH + RUNOFF_SIDE) & (xy[..., 1] < 0) & (xy[..., 1] >= -(BASELINE_Y + RUNOFF_BEHIND))
    upright = upright_mask(positions)
    box_lo = torch.as_tensor(embedding.info["root_min"][:2], dtype=torch.float64) - DATA_BOX_MARGIN_M
    box_hi = torch.as_tensor(embedding.info["root_max"][:2], dtype=torch.float64) + DATA_BOX_MARGIN_M
    inside = ((xy >= box_lo) & (xy <= box_hi)).all(-1)
    last = xy[:, -max(1, int(round(embedding.fps))) :].mean(1)
    data_mean = torch.as_tensor(embedding.info["root_mean"][:2], dtype=torch.float64)
    return RolloutQuality(
        rollouts=rollouts,
        seconds=seconds,
        latent_correlation=correlation,
        finite=True,
        on_court_fraction=float(on_court.double().mean()),
        upright_fraction=float(upright.double().mean()),
        data_upright_fraction=data_upright,
        inside_data_fraction=float(inside.double().mean()),
        last_second_distance_m=float((last - data_mean).norm(dim=-1).max()),
        jitter=float(jitter(positions, embedding.fps).mean()),
        data_jitter=float(embedding.info["data_jitter"]),
    )


def angle_error(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """|predicted - target| on the circle, in [0, pi]."""
    d = torch.remainder(predicted - target, TWO_PI)
    return torch.minimum(d, TWO_PI - d)


@torch.no_grad()
def phase_error(embedding: MotionEmbedding, clips: list[ClipFeatures]) -> dict[str, float]:
    """Phase error on every frame of `clips` whose phase is known, one step ahead.

    Each frame is decoded from the true previous frame and the encoder's mean latent for the true
    frame (reconstruction), so this measures how well the decoder reads the phase off the motion.
    """
    errors = []
    for clip in clips:
        ok = clip.known[1:] & clip.valid[1:]
        if not ok.any():
            continue
        x = embedding.normalizer.normalize(clip.features)
        mu, _ = embedding.model.encode(x[1:], x[:-1])
        out = embedding.model.decode(mu, x[:-1])
        predicted = torch.atan2(out[:, POSE_DIM], out[:, POSE_DIM + 1])
        target = torch.atan2(clip.phase[1:, 0], clip.phase[1:, 1])
        errors.append(angle_error(predicted, target)[ok])
    if not errors:
        return {"phase_frames": 0, "phase_error_mean_deg": float("nan"), "phase_error_median_deg": float("nan")}
    e = torch.cat(errors).double() * (180.0 / np.pi)
    return {"phase_frames": int(e.numel()), "phase_error_mean_deg": float(e.mean()), "phase_error_median_deg": float(e.median())}


def latent_reach(embedding: MotionEmbedding, clips: list[ClipFeatures], frames: int = 150, iterations: int = 12) -> dict[str, float]:
    """How closely the best latents (tennislab.embedding.inversion.fit_latents, closed loop) make
    the MVAE follow the first `frames` frames of held-out clips: root and joint errors in metres."""
    from tennislab.embedding.inversion import fit_latents

    usable = [c for c in clips if int(c.valid.sum()) > frames]
    if not usable:
        return {"clips": 0, "frames": 0, "root_error_mean_m": float("nan"), "root_error_p95_m": float("nan"),
                "joint_error_mean_m": float("nan")}
    target = torch.stack([c.features[c.valid][: frames + 1] for c in usable])
    fit = fit_latents(embedding, target, iterations=iterations)
    return {"clips": len(usable), "frames": frames, "root_error_mean_m": float(fit.root_error_m.mean()),
            "root_error_p95_m": float(fit.root_error_m.quantile(0.95)), "joint_error_mean_m": float(fit.joint_error_m.mean())}
