"""`tennislab embed sample CKPT --seconds 10 --out FILE`: motion from a trained motion VAE."""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import tyro

from tennislab.embedding.rollout import LATENT_CORRELATION
from tennislab.errors import UserError
from tennislab.motion.clip import save_clip

DEFAULT_SECONDS = 10.0


@dataclasses.dataclass
class SampleArgs:
    checkpoint: tyro.conf.Positional[Path]
    """motion VAE checkpoint (.pt) from `tennislab embed train`"""
    out: Path
    """motion clip (.npz) or video of it on the court (.mp4)"""
    seconds: Optional[float] = None
    """length to generate (default 10 s; with --latents, their count sets the length)"""
    latents: Optional[Path] = None
    """a latent sequence (.npy, frames x latent size) to decode instead of random latents"""
    seed: int = 0
    latent_correlation: float = LATENT_CORRELATION
    """frame-to-frame correlation of the random latents, in [0, 1) (0: an independent draw each frame)"""
    start: Optional[int] = None
    """index of the checkpoint's ready pose to start from (default: one at random)"""
    camera: str = "follow"
    """for .mp4: follow, or a fixed preset (broadcast, far, side, high, player)"""
    width: int = 1280
    height: int = 720


def _latents(args: SampleArgs) -> Optional[torch.Tensor]:
    if args.latents is None:
        return None
    if not args.latents.is_file():
        raise UserError(f"latent sequence not found: {args.latents}")
    try:
        array = np.load(args.latents, allow_pickle=False)
    except (OSError, EOFError, ValueError) as err:
        raise UserError(f"{args.latents} is not a readable .npy array ({err})") from None
    return torch.as_tensor(np.asarray(array, dtype=np.float32))


def sample(args: SampleArgs) -> None:
    """Roll a trained motion VAE out from a ready pose and write the motion (or its video)."""
    from tennislab.embedding.rollout import MotionEmbedding, rollout_clip

    if args.out.suffix not in (".npz", ".mp4"):
        raise UserError(f"--out must end in .npz (a motion clip) or .mp4 (a video), got {args.out}")
    latents = _latents(args)
    if latents is not None and args.seconds is not None:
        raise UserError("give --seconds or --latents, not both: the latent sequence sets the length")
    seconds = DEFAULT_SECONDS if args.seconds is None else args.seconds
    if latents is None and not (np.isfinite(seconds) and seconds > 0):
        raise UserError(f"--seconds must be positive, got {seconds}")
    embedding = MotionEmbedding.load(args.checkpoint)
    frames = len(latents) if latents is not None else int(round(seconds * embedding.fps))
    if frames < 1:
        raise UserError("nothing to generate: the length is under one frame")
    clip = rollout_clip(embedding, frames, latents=latents, seed=args.seed, start_index=args.start, correlation=args.latent_correlation)
    if args.out.suffix == ".npz":
        save_clip(args.out, clip)
        print(f"wrote {clip.num_frames} frames ({clip.duration_s:.1f} s, {sum(c.own for c in clip.contacts)} own contacts by phase) to {args.out}")
        return
    from tennislab.motion.commands import RenderArgs, render

    with tempfile.TemporaryDirectory() as tmp:
        clip_path = Path(tmp) / "rollout.npz"
        save_clip(clip_path, clip)
        render(RenderArgs(clip=clip_path, out=args.out, camera=args.camera, width=args.width, height=args.height))
