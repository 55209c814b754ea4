"""Training the motion VAE: `tennislab embed train DATASET --out CKPT`.

Batches of short windows (facts.md: 100 sequences of 10 frames). Within a window each frame is
reconstructed from the previous one; with scheduled sampling the previous frame is, with a
probability ramping from 0 to 1 over `sampling_ramp` of training, the model's own prediction
instead of the data's, so it learns to recover from its own errors as in a rollout. Loss =
reconstruction + beta KL + phase_weight * phase (labelled frames only).

Outputs: CKPT (the model for inference, see rollout.MotionEmbedding), CKPT with suffix
.resume.pt (model, optimiser and step, for --resume), config.json and manifest.json beside CKPT.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Optional

import torch
import tyro
from tqdm import tqdm

from tennislab.benchmark import machine_description
from tennislab.config import RESOLVED_CONFIG_NAME, to_dict, write_resolved_config
from tennislab.embedding.data import MotionData, Windows, load_motion_data
from tennislab.embedding.features import POSE_DIM, Normalizer, feature_positions
from tennislab.embedding.model import ModelConfig, MotionVAE, kl_divergence
from tennislab.embedding.quality import angle_error, latent_reach, phase_error, rollout_quality, upright_mask
from tennislab.embedding.rollout import MotionEmbedding
from tennislab.errors import UserError
from tennislab.io import atomic_path, write_json
from tennislab.motion.dataset import load_dataset
from tennislab.motion.metrics import jitter_terms

MAX_START_POSES = 256
MANIFEST_NAME = "manifest.json"
READY_PHASE_RAD = 0.2
"""frames whose labelled phase is this close to 0 (the opponent's contact) are ready poses"""


@dataclasses.dataclass
class TrainConfig:
    dataset: tyro.conf.Positional[Path]
    """motion dataset folder (generated, imported or physically corrected motion)"""
    out: Path
    """checkpoint to write (.pt); config.json, manifest.json and a .resume.pt go beside it"""
    style: Optional[str] = None
    """train on the clips of this player style only (rh1, rh2, lh2); the dataset must hold one style otherwise"""
    model: ModelConfig = ModelConfig()
    steps: int = 20000
    """optimiser steps"""
    batch_size: int = 100
    """sequences per batch"""
    window: int = 10
    """frames predicted per sequence"""
    lr: float = 1e-4
    beta: float = 0.5
    """weight of the KL term: too large and the decoder ignores z, too small and motion degrades"""
    phase_weight: float = 10.0
    sampling_ramp: tuple[float, float] = (0.1, 0.2)
    """fractions of training between which the chance of feeding back predictions ramps from 0 to 1"""
    labelled_fraction: float = 0.2
    """fraction of the player's shots whose phase labels are used (the paper's 20%)"""
    held_out_fraction: float = 0.1
    """fraction of the clips held out for the phase error and validation loss"""
    seed: int = 0
    checkpoint_every: int = 1000
    """steps between checkpoints (and held-out evaluations)"""
    resume: bool = False
    """continue from the .resume.pt beside --out"""
    threads: int = 1
    """torch CPU threads"""
    quality_seconds: float = 30.0
    """length of the random-latent rollouts measured at the end of training (0: skip)"""
    progress: bool = True
    note: str = ""
    """free text for the manifest (e.g. how this run differs from the paper's)"""

    def validate(self) -> None:
        if self.out.suffix != ".pt":
            raise UserError(f"--out must be a .pt checkpoint file, got {self.out}")
        for name in ("steps", "batch_size", "window", "checkpoint_every", "threads"):
            if getattr(self, name) < 1:
                raise UserError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(self, name)}")
        lo, hi = self.sampling_ramp
        if not 0.0 <= lo <= hi <= 1.0:
            raise UserError(f"--sampling-ramp must be two fractions 0 <= a <= b <= 1, got {self.sampling_ramp}")
        if not 0.0 < self.labelled_fraction <= 1.0:
            raise UserError(f"--labelled-fraction must be in (0, 1], got {self.labelled_fraction}")
        if not 0.0 <= self.held_out_fraction < 1.0:
            raise UserError(f"--held-out-fraction must be in [0, 1), got {self.held_out_fraction}")
        if not (self.lr > 0 and self.beta >= 0 and self.phase_weight >= 0):
            raise UserError("--lr must be positive and --beta, --phase-weight non-negative")
        try:
            self.model.validate()
        except ValueError as err:
            raise UserError(f"--model: {err}") from None


def resume_path(out: Path) -> Path:
    return out.with_suffix(".resume.pt")


def sampling_probability(step: int, cfg: TrainConfig) -> float:
    """Chance of conditioning on the model's own prediction at `step` (scheduled sampling)."""
    lo, hi = (f * cfg.steps for f in cfg.sampling_ramp)
    if step < lo:
        return 0.0
    if step >= hi:
        return 1.0
    return (step - lo) / (hi - lo)


def sequence_loss(
    model: MotionVAE, x: torch.Tensor, phase: torch.Tensor, labelled: torch.Tensor, p_own: float, cfg: TrainConfig
) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss of normalised windows x (B, L+1, 288): each frame from the one before, fed back or not."""
    condition = x[:, 0]
    recon = kl = phase_sq = torch.zeros(())
    n_labelled = labelled[:, 1:].sum().clamp_min(1)
    steps = x.shape[1] - 1
    for t in range(1, steps + 1):
        out, mu, logvar = model(x[:, t], condition)
        prediction = out[:, :POSE_DIM]
        recon = recon + (prediction - x[:, t]).pow(2).mean()
        kl = kl + kl_divergence(mu, logvar)
        sq = (out[:, POSE_DIM:] - phase[:, t]).pow(2).sum(-1)
        phase_sq = phase_sq + (sq * labelled[:, t]).sum()
        if p_own > 0:
            own = torch.rand(x.shape[0], 1) < p_own
            condition = torch.where(own, prediction.detach(), x[:, t])
        else:
            condition = x[:, t]
    recon, kl, phase_loss = recon / steps, kl / steps, phase_sq / n_labelled
    loss = recon + cfg.beta * kl + cfg.phase_weight * phase_loss
    return loss, {"recon": recon.item(), "kl": kl.item(), "phase": phase_loss.item()}


def data_summary(data: MotionData) -> dict:
    """What rollouts are judged against: the training data's root range and jitter."""
    roots = torch.cat([c.features[c.valid, :3] for c in data.train]).double()
    terms = [jitter_terms(feature_positions(c.features.double()), data.fps) for c in data.train if len(c.features) >= 4]
    all_terms = torch.cat([t.reshape(-1) for t in terms])
    return {
        "root_min": roots.min(0).values.tolist(),
        "root_max": roots.max(0).values.tolist(),
        "root_mean": roots.mean(0).tolist(),
        "data_jitter": float(all_terms.mean()) / 1000.0,
        "data_upright_fraction": float(torch.cat([upright_mask(feature_positions(c.features[c.valid].double())) for c in data.train]).double().mean()),
        "train_clips": len(data.train),
        "held_out_clips": len(data.held_out),
        "train_frames": int(sum(len(c.features) for c in data.train)),
        "held_out_frames": int(sum(len(c.features) for c in data.held_out)),
        "labelled_train_frames": int(sum(int(c.labelled.sum()) for c in data.train)),
        "known_train_frames": int(sum(int(c.known.sum()) for c in data.train)),
    }


def ready_poses(data: MotionData, generator: torch.Generator) -> torch.Tensor:
    """Up to MAX_START_POSES feature frames where a labelled phase is near 0 (the player ready for
    the opponent's shot); the first valid frame of each clip where no label is near 0."""
    picks = []
    for c in data.train:
        theta = torch.atan2(c.phase[:, 0], c.phase[:, 1])
        near = c.labelled & c.valid & (angle_error(theta, torch.zeros(())) < READY_PHASE_RAD)
        picks.append(c.features[near])
    poses = torch.cat(picks)
    if len(poses) == 0:
        poses = torch.stack([c.features[int(torch.argmax(c.valid.int()))] for c in data.train])
    if len(poses) > MAX_START_POSES:
        poses = poses[torch.randperm(len(poses), generator=generator)[:MAX_START_POSES]]
    return poses.clone()


@torch.no_grad()
def held_out_loss(model: MotionVAE, normalizer: Normalizer, data: MotionData, cfg: TrainConfig) -> Optional[float]:
    """Teacher-forced loss on held-out windows (no scheduled sampling), or None without any."""
    if not data.held_out:
        return None
    try:
        windows = Windows.of(data.held_out, cfg.window + 1)
    except UserError:
        return None
    generator = torch.Generator().manual_seed(cfg.seed + 1)
    index = torch.randperm(len(windows), generator=generator)[: 4 * cfg.batch_size]
    feats, phase, known = windows.batch(index)
    loss, _ = sequence_loss(model, normalizer.normalize(feats), phase, known, 0.0, cfg)
    return float(loss)


def save_checkpoint(path: Path, obj: dict) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def train(cfg: TrainConfig) -> MotionEmbedding:
    """Train (or resume) and write the checkpoint, its resolved config and its metrics."""
    cfg.validate()
    torch.set_num_threads(cfg.threads)
    dataset = load_dataset(cfg.dataset)
    if cfg.style is not None:
        dataset = dataset.select(style=cfg.style)
    data = load_motion_data(dataset, cfg.held_out_fraction, cfg.labelled_fraction, cfg.seed, cfg.window + 1)
    windows = Windows.of(data.train, cfg.window + 1)
    normalizer = Normalizer.fit(windows.features)
    torch.manual_seed(cfg.seed)
    generator = torch.Generator().manual_seed(cfg.seed)
    model = MotionVAE(cfg.model)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    start_step, elapsed = 0, 0.0
    history: list[dict] = []
    if cfg.resume:
        state = _load_resume(cfg)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        start_step, elapsed, history = int(state["step"]), float(state["elapsed_s"]), list(state["history"])
        generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
    info = {**data_summary(data), "dataset": str(cfg.dataset), "style": data.style}
    embedding = MotionEmbedding(model, normalizer, ready_poses(data, torch.Generator().manual_seed(cfg.seed)),
                                data.fps, data.shape, data.handedness, data.backhand, data.style, info)
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    write_resolved_config(cfg, cfg.out.parent)

    def checkpoint(step: int) -> None:
        model.eval()
        row = {"step": step, "held_out_loss": held_out_loss(model, normalizer, data, cfg), **phase_error(embedding, data.held_out)}
        model.train()
        history.append(row)
        embedding.info.update(steps=step, train_seconds=round(elapsed + time.perf_counter() - t0, 1), history=history)
        save_checkpoint(resume_path(cfg.out), {
            "config": to_dict(cfg), "model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": step,
            "elapsed_s": elapsed + time.perf_counter() - t0, "history": history,
            "generator": generator.get_state(), "torch_rng": torch.get_rng_state(),
        })
        save_checkpoint(cfg.out, embedding.to_checkpoint())

    t0 = time.perf_counter()
    model.train()
    bar = tqdm(range(start_step, cfg.steps), initial=start_step, total=cfg.steps, disable=not cfg.progress, desc="embed train")
    for step in bar:
        index = torch.randint(len(windows), (cfg.batch_size,), generator=generator)
        feats, phase, labelled = windows.batch(index)
        loss, parts = sequence_loss(model, normalizer.normalize(feats), phase, labelled, sampling_probability(step, cfg), cfg)
        if not torch.isfinite(loss):
            raise UserError(f"training diverged at step {step} (loss {float(loss)}); try a lower --lr")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        if step % 20 == 0:
            bar.set_postfix(loss=f"{loss.item():.3f}", recon=f"{parts['recon']:.3f}", kl=f"{parts['kl']:.3f}", phase=f"{parts['phase']:.3f}")
        if (step + 1) % cfg.checkpoint_every == 0 and step + 1 < cfg.steps:
            checkpoint(step + 1)
    bar.close()
    checkpoint(cfg.steps)
    model.eval()
    measure(embedding, cfg.out, cfg.quality_seconds, cfg.seed, data.held_out)
    write_json(cfg.out.parent / MANIFEST_NAME, manifest(cfg.out, sys.argv))
    return embedding


def measure(embedding: MotionEmbedding, out: Path, quality_seconds: float, seed: int, held_out: list | None = None) -> dict:
    """Final metrics into the checkpoint: held-out phase error (last evaluation), random-latent
    rollouts, with correlated latents (the default for sampling) and independent ones, and the
    latent reach on held-out clips."""
    embedding.model.eval()
    metrics = {"steps": embedding.info["steps"], "train_seconds": embedding.info["train_seconds"], **embedding.info["history"][-1]}
    if quality_seconds > 0:
        metrics["rollout"] = dataclasses.asdict(rollout_quality(embedding, quality_seconds, seed=seed))
        metrics["rollout_independent_latents"] = dataclasses.asdict(rollout_quality(embedding, quality_seconds, seed=seed, correlation=0.0))
    if held_out:
        metrics["latent_reach"] = latent_reach(embedding, held_out)
    embedding.info["metrics"] = metrics
    save_checkpoint(out, embedding.to_checkpoint())
    return metrics


def manifest(checkpoint: Path, argv: list[str]) -> dict:
    """What a trained checkpoint is: the command, its data, how much it saw, time, machine, metrics."""
    embedding = MotionEmbedding.load(checkpoint)
    info = embedding.info
    config = json.loads((checkpoint.parent / RESOLVED_CONFIG_NAME).read_text())["config"]
    dataset = load_dataset(info["dataset"]) if Path(info["dataset"]).exists() else None
    steps = int(info["steps"])
    return {
        "command": shlex.join(["tennislab", *argv[1:]] if argv and argv[0].endswith("tennislab") else argv),
        "checkpoint": checkpoint.name,
        "checkpoint_bytes": checkpoint.stat().st_size,
        "style": embedding.style,
        "data": {
            "dataset": info["dataset"],
            "dataset_info": None if dataset is None else dataset.info,
            "minutes": None if dataset is None else round(dataset.select(style=embedding.style).duration_s / 60.0, 2),
            **{k: info.get(k) for k in ("train_clips", "held_out_clips", "train_frames", "held_out_frames",
                                        "labelled_train_frames", "known_train_frames", "data_jitter", "data_upright_fraction")},
        },
        "samples": {"steps": steps, "batch_size": config["batch_size"], "window": config["window"],
                    "predicted_frames": steps * config["batch_size"] * config["window"]},
        "model": {**config["model"], "parameters": sum(p.numel() for p in embedding.model.parameters())},
        "wall_time_s": info["train_seconds"],
        "machine": machine_description(),
        "note": config.get("note", ""),
        "metrics": info.get("metrics", {}),
    }


def _load_resume(cfg: TrainConfig) -> dict:
    path = resume_path(cfg.out)
    if not path.is_file():
        raise UserError(f"--resume: no {path} to resume from")
    state = torch.load(path, map_location="cpu", weights_only=True)
    saved = state["config"]
    # The gain of the court cue acts only in use, so a trained model may take another one.
    if dataclasses.replace(ModelConfig(**saved["model"]), court_cue_gain=cfg.model.court_cue_gain) != cfg.model:
        raise UserError(f"--resume: model differs from the run being resumed ({saved['model']} there, {to_dict(cfg)['model']} now)")
    for key in ("window", "batch_size", "dataset", "style", "seed", "labelled_fraction", "held_out_fraction"):
        if saved[key] != to_dict(cfg)[key]:
            raise UserError(f"--resume: {key} differs from the run being resumed ({saved[key]!r} there, {to_dict(cfg)[key]!r} now)")
    if int(state["step"]) > cfg.steps:
        raise UserError(f"--resume: the run is already at step {state['step']}, past --steps {cfg.steps}")
    return state


def run(cfg: TrainConfig) -> None:
    """CLI entry: train and print where everything went."""
    embedding = train(cfg)
    print(json.dumps(embedding.info["metrics"], indent=2))
    print(f"wrote {cfg.out} ({cfg.steps} steps, {embedding.info['train_seconds']:.0f} s) and {cfg.out.parent / MANIFEST_NAME}")
