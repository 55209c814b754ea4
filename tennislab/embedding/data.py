"""Training material for the motion VAE: feature frames, phase targets and windows, from a dataset.

Phase is semi-supervised as in the paper: only a fraction of the player's shots keep their phase
labels (`labelled_fraction`, 20% in the paper); a frame keeps its label when the own contact
nearest to it is one of the kept shots. Held-out clips keep every label, to measure the phase
error on all labelled frames.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from tennislab.embedding.features import pose_features
from tennislab.errors import UserError
from tennislab.humanoid.skeleton import BodyShape, joint_offsets
from tennislab.motion.clip import MotionClip
from tennislab.motion.dataset import Dataset
from tennislab.motion.phase import clip_phase, phase_features

Tensor = torch.Tensor


@dataclasses.dataclass
class ClipFeatures:
    """One clip's feature frames (T-1, 288), phase (sin, cos) targets and masks, from frame 1 on."""

    features: Tensor
    phase: Tensor
    """(T-1, 2) sin and cos of the labelled phase (zeros where unknown)"""
    labelled: Tensor
    """(T-1,) bool: the phase label is used in training"""
    known: Tensor
    """(T-1,) bool: the phase is known from the clip's contacts (all shots)"""
    valid: Tensor
    """(T-1,) bool: this frame and the one before it hold trustworthy poses"""


def kept_shot_mask(clip: MotionClip, known: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """The frames of `known` whose nearest own contact is among a random `fraction` of the shots."""
    own = np.array(sorted(c.frame for c in clip.contacts if c.own), dtype=int)
    if fraction >= 1.0 or len(own) == 0:
        return known.copy() if fraction >= 1.0 else np.zeros_like(known)
    kept = rng.random(len(own)) < fraction
    frames = np.arange(clip.num_frames)
    after = np.clip(np.searchsorted(own, frames), 0, len(own) - 1)
    before = np.clip(after - 1, 0, len(own) - 1)
    nearest = np.where(np.abs(own[before] - frames) <= np.abs(own[after] - frames), before, after)
    return known & kept[nearest]


def clip_features(clip: MotionClip, labelled_fraction: float, rng: np.random.Generator) -> ClipFeatures:
    root = torch.as_tensor(clip.root_pos)
    rotations = torch.as_tensor(clip.rotations)
    features = pose_features(root, rotations, joint_offsets(clip.shape), clip.fps).float()
    theta, known = clip_phase(clip)
    labelled = kept_shot_mask(clip, known, labelled_fraction, rng)
    phase = np.where(known[:, None], phase_features(theta), 0.0)
    valid = clip.valid[1:] & clip.valid[:-1]
    return ClipFeatures(
        features=features,
        phase=torch.as_tensor(phase[1:], dtype=torch.float32),
        labelled=torch.as_tensor(labelled[1:]),
        known=torch.as_tensor(known[1:]),
        valid=torch.as_tensor(valid),
    )


@dataclasses.dataclass
class MotionData:
    """Training and held-out clips of one dataset, as features, with what the model must know of
    the data it learned from (frame rate, body shape, style)."""

    train: list[ClipFeatures]
    held_out: list[ClipFeatures]
    fps: float
    shape: BodyShape
    handedness: str
    backhand: str
    style: str


def load_motion_data(
    dataset: Dataset, held_out_fraction: float, labelled_fraction: float, seed: int, min_frames: int
) -> MotionData:
    """Features of every clip of `dataset` (one style, one frame rate), split by clip.

    The last `held_out_fraction` of the clips (at least one where there are two or more) are held
    out. Clips shorter than `min_frames` cannot give a training window and are skipped.
    """
    if len(dataset) == 0:
        raise UserError(f"the dataset at {dataset.root} holds no clips")
    styles = {e.style for e in dataset.entries}
    rates = {e.fps for e in dataset.entries}
    if len(styles) > 1:
        raise UserError(f"the dataset mixes player styles {sorted(styles)}; train one model per style (pick one with --style)")
    if len(rates) > 1:
        raise UserError(f"the dataset mixes frame rates {sorted(rates)}; the motion VAE needs one")
    rng = np.random.default_rng(seed)
    clips = [dataset.clip(i) for i in range(len(dataset)) if dataset.entries[i].frames >= min_frames]
    if not clips:
        raise UserError(f"no clip of {dataset.root} has the {min_frames} frames a training window needs")
    n_held = int(round(held_out_fraction * len(clips))) if len(clips) > 1 else 0
    n_held = min(max(n_held, 1 if held_out_fraction > 0 and len(clips) > 1 else 0), len(clips) - 1)
    split = len(clips) - n_held
    train = [clip_features(c, labelled_fraction, rng) for c in clips[:split]]
    held = [clip_features(c, 1.0, rng) for c in clips[split:]]
    first = clips[0]
    return MotionData(train, held, float(first.fps), first.shape, first.handedness, first.backhand, styles.pop())


@dataclasses.dataclass
class Windows:
    """Every window of `length` consecutive valid frames of some clips, gathered batch by batch
    from the clips' frames laid end to end (no copy per window)."""

    features: Tensor
    """(F, 288) all frames"""
    phase: Tensor
    labelled: Tensor
    starts: Tensor
    """(N,) index of each window's first frame; no window crosses from one clip into the next"""
    length: int

    @classmethod
    def of(cls, clips: list[ClipFeatures], length: int) -> "Windows":
        starts, first = [], 0
        for clip in clips:
            valid = clip.valid.numpy().astype(np.int64)
            if len(valid) >= length:
                run = np.convolve(valid, np.ones(length, dtype=np.int64), mode="valid")
                starts.append(first + np.flatnonzero(run == length))
            first += len(valid)
        if not starts or sum(len(s) for s in starts) == 0:
            raise UserError(f"no window of {length} consecutive valid frames in the training clips")
        return cls(
            features=torch.cat([c.features for c in clips]),
            phase=torch.cat([c.phase for c in clips]),
            labelled=torch.cat([c.labelled for c in clips]),
            starts=torch.as_tensor(np.concatenate(starts)),
            length=length,
        )

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    def batch(self, index: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Windows `index`: features (B, L, 288), phase (B, L, 2), labelled (B, L)."""
        frames = self.starts[index][:, None] + torch.arange(self.length)
        return self.features[frames], self.phase[frames], self.labelled[frames]
