"""`tennislab bench embed`: batched motion VAE decoding, the high-level policy's per-step cost.

Each candidate steps `batch` characters (4,096 high-level environments by default) through
`steps` decoded frames; the figure is decoded frames per second (characters x steps / s).
Sizes matter, weights do not: without --checkpoint the nets are untrained, with the original
code's sizes (facts.md) and the small sizes of the shipped checkpoints.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

import torch

from tennislab.benchmark import compare, report
from tennislab.embedding.features import POSE_DIM, Normalizer
from tennislab.embedding.model import ModelConfig, MotionVAE
from tennislab.embedding.rollout import MotionEmbedding, Rollout
from tennislab.humanoid.skeleton import BodyShape

SHIPPED_SIZES = ModelConfig(num_experts=4, expert_hidden=128, encoder_hidden=128)
"""the sizes of the checkpoints in models/embedding/ (trained on 2 CPU cores)"""


@dataclasses.dataclass
class BenchArgs:
    checkpoint: Optional[Path] = None
    """time this checkpoint's net too"""
    batch: int = 4096
    """characters decoded together (one per high-level environment)"""
    steps: int = 10
    """frames decoded per timed call"""
    rounds: int = 5
    threads: int = 1
    """torch CPU threads (on a loaded 2-core machine 2 threads ran 2-40x slower than 1: they wait on each other)"""
    json: bool = False


def untrained_embedding(config: ModelConfig, seed: int = 0) -> MotionEmbedding:
    """A randomly initialised embedding of the given sizes (identity normalisation)."""
    torch.manual_seed(seed)
    model = MotionVAE(config).eval()
    normalizer = Normalizer(torch.zeros(POSE_DIM), torch.ones(POSE_DIM))
    return MotionEmbedding(model, normalizer, torch.randn(8, POSE_DIM), 30.0, BodyShape(), "right", "two", "bench", {})


def decode_call(embedding: MotionEmbedding, batch: int, steps: int, decode_poses: bool):
    """A callable decoding `steps` frames for `batch` characters from a fixed start."""
    generator = torch.Generator().manual_seed(0)
    start = embedding.start_poses[torch.randint(len(embedding.start_poses), (batch,), generator=generator)]
    latents = torch.randn(steps, batch, embedding.latent_dim, generator=generator)

    def call() -> None:
        rollout = Rollout(embedding, start, decode_poses=decode_poses)
        for z in latents:
            rollout.step(z)

    return call


def run(args: BenchArgs) -> dict:
    torch.set_num_threads(args.threads)
    nets = {"facts.md sizes (6 experts x 256)": untrained_embedding(ModelConfig()),
            "shipped sizes (4 experts x 128)": untrained_embedding(SHIPPED_SIZES)}
    if args.checkpoint is not None:
        nets[f"checkpoint {args.checkpoint}"] = MotionEmbedding.load(args.checkpoint)
    work = float(args.batch * args.steps)
    candidates = {}
    for name, embedding in nets.items():
        candidates[f"{name}, features"] = (decode_call(embedding, args.batch, args.steps, False), work)
        candidates[f"{name}, + poses (quaternions)"] = (decode_call(embedding, args.batch, args.steps, True), work)
    timings = compare(candidates, unit="frames", rounds=args.rounds)
    extra = {"batch": args.batch, "steps_per_call": args.steps, "threads": args.threads}
    return report(f"motion VAE decoding, {args.batch} characters", timings, as_json=args.json, extra=extra)
