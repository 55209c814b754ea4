"""`tennislab imitate train`: the two-stage PPO training of the imitation policy (paper section 5).

Stage "pretrain" tracks general motion (the imported mocap); stage "finetune" starts from a
pre-trained checkpoint (--init-from) and tracks tennis motion (generated and video-derived clips)
with the power penalty on. A run folder holds config.json, TensorBoard logs, model_<it>.pt every
few minutes and latest.pt; `--resume` continues a run from its latest.pt (weights, optimiser,
observation normaliser, iteration, sample and wall-time counters).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Literal, Optional

import torch
import tyro

from tennislab.config import to_dict, write_resolved_config
from tennislab.errors import UserError
from tennislab.humanoid.builder import HumanoidConfig
from tennislab.imitation.env import ImitationEnv, ImitationEnvConfig
from tennislab.imitation.reference import ReferenceBank, build_bank
from tennislab.io import write_json
from tennislab.motion.clip import MotionClip
from tennislab.motion.dataset import load_dataset
from tennislab.rl.ppo import KEEP_CHECKPOINTS, LATEST, PPOConfig, Trainer
from tennislab.rl.vecenv import RslVecEnv

Stage = Literal["pretrain", "finetune"]
FINETUNE_POWER_WEIGHT = 1e-8
"""power penalty coefficient of fine-tuning (W^-2). Measured on the generated rh1 library early in
fine-tuning: sum_j (qdot_j tau_j)^2 averages ~5e5 W^2, so the penalty is ~0.005 per step against
tracking rewards of 0.15-0.2. Late in a 4.6e6-sample fine-tuning (2026-12-19, models/imitation/manifest.json
session_10_*) it averaged 2.7e6 W^2, ~0.027 per step against a mean reward of 0.09: it weighs in."""

IMITATION_LEARNING_RATE = 2e-4
"""fixed learning rate of the imitation policy. rsl-rl's adaptive-KL schedule held its rate at the
1e-5 floor through a whole run (fixed std 0.173 on 75 actions makes the KL jumpy); facts.md's fixed
2e-5 / 1e-5 suit the paper's 1e9 samples, not the ~1e6-1e7 a CPU run gets."""


@dataclasses.dataclass
class TrainArgs:
    data: tyro.conf.Positional[tuple[Path, ...]]
    """motion dataset folders to track (mocap for pretrain; tennis clips for finetune)"""
    out: Path
    """run folder (checkpoints, TensorBoard logs, config.json)"""
    stage: Stage = "pretrain"
    init_from: Optional[Path] = None
    """checkpoint (or run folder) whose networks start this run; required for finetune unless resuming"""
    resume: bool = False
    """continue the run in --out from its latest.pt"""
    iterations: int = 1000
    """PPO iterations to run now (on top of a resumed run's)"""
    max_hours: Optional[float] = None
    """stop (with a checkpoint) after this much wall time"""
    checkpoint_every_min: float = 5.0
    keep_checkpoints: int = KEEP_CHECKPOINTS
    """numbered checkpoints kept in the run folder besides latest.pt (0: all of them, e.g. to pick one on held-out data later)"""
    power_weight: Optional[float] = None
    """power penalty coefficient; None: 0 for pretrain, FINETUNE_POWER_WEIGHT for finetune"""
    residual_anneal: Optional[tuple[int, int]] = None
    """(first, last) iteration of a linear ramp of the residual scale down to 0"""
    torch_threads: int = 1
    """torch threads for the policy (the simulation has its own, env.nthread)"""
    env: ImitationEnvConfig = dataclasses.field(default_factory=ImitationEnvConfig)
    ppo: PPOConfig = dataclasses.field(default_factory=lambda: PPOConfig(schedule="fixed", learning_rate=IMITATION_LEARNING_RATE))
    progress_bar: bool = True


def load_clips(paths: tuple[Path, ...]) -> list[MotionClip]:
    if not paths:
        raise UserError("give at least one motion dataset folder")
    clips = [clip for path in paths for clip in load_dataset(path).clips()]
    if not clips:
        raise UserError(f"the datasets {', '.join(map(str, paths))} hold no clips")
    return clips


def task_humanoid(clips: list[MotionClip]) -> HumanoidConfig:
    """The simulated player: the first clip's body shape, hand and backhand (all clips are tracked on it)."""
    first = clips[0]
    return HumanoidConfig(shape=first.shape, handedness=first.handedness, backhand=first.backhand)


def residual_scale_at(iteration: int, base: float, anneal: Optional[tuple[int, int]]) -> float:
    """The residual scale of an iteration: base until anneal[0], linearly to 0 at anneal[1]."""
    if anneal is None:
        return base
    first, last = anneal
    if last <= first:
        return base if iteration < first else 0.0
    return base * min(1.0, max(0.0, (last - iteration) / (last - first)))


def make_env(bank: ReferenceBank, cfg: ImitationEnvConfig, humanoid: HumanoidConfig) -> RslVecEnv:
    return RslVecEnv(ImitationEnv(bank, cfg, humanoid), cfg=to_dict(cfg))


def run(args: TrainArgs) -> dict:
    if args.stage == "finetune" and args.init_from is None and not args.resume:
        raise UserError("stage finetune starts from a pre-trained policy: give --init-from CHECKPOINT (or --resume)")
    if args.resume and not (args.out / LATEST).is_file():
        raise UserError(f"nothing to resume: {args.out / LATEST} does not exist")
    if not args.resume and (args.out / LATEST).is_file():
        raise UserError(f"{args.out} already holds a run: pass --resume to continue it, or choose a new --out")
    if args.iterations < 1 or args.checkpoint_every_min <= 0 or args.keep_checkpoints < 0:
        raise UserError("iterations and checkpoint_every_min must be positive, keep_checkpoints 0 (all) or more")
    torch.set_num_threads(args.torch_threads)
    power = args.power_weight if args.power_weight is not None else (FINETUNE_POWER_WEIGHT if args.stage == "finetune" else 0.0)
    reward = dataclasses.replace(args.env.reward, power_weight=power)
    args = dataclasses.replace(args, power_weight=power, env=dataclasses.replace(args.env, reward=reward))  # the reward it trains on, as written below
    clips = load_clips(args.data)
    bank = build_bank(clips, clips[0].shape, clips[0].fps)
    humanoid = task_humanoid(clips)
    env = make_env(bank, args.env, humanoid)
    meta = {
        "stage": args.stage,
        "data": [str(p) for p in args.data],
        "clips": len(clips),
        "frames": bank.num_frames,
        "fps": bank.fps,
        "env": to_dict(args.env),
        "humanoid": {"shape": dataclasses.asdict(humanoid.shape), "handedness": humanoid.handedness, "backhand": humanoid.backhand},
    }
    trainer = Trainer(env, args.ppo, args.out, meta=meta, keep_checkpoints=args.keep_checkpoints, seed=args.env.seed)
    if args.resume:
        trainer.load(args.out / LATEST)
    elif args.init_from is not None:
        trainer.load(args.init_from, weights_only=True)
    args.out.mkdir(parents=True, exist_ok=True)
    write_resolved_config(args, args.out, name=f"config_{trainer.progress.iteration:06d}.json")
    task = env.task

    def before_iteration(iteration: int) -> dict[str, float]:
        task.residual_scale = residual_scale_at(iteration, args.env.residual_scale, args.residual_anneal)
        trainer.meta["env"]["residual_scale"] = task.residual_scale  # checkpoints hold the scale in use
        return {"residual_scale": task.residual_scale}

    try:
        progress = trainer.train(
            args.iterations,
            checkpoint_every_s=60.0 * args.checkpoint_every_min,
            max_wall_s=None if args.max_hours is None else 3600.0 * args.max_hours,
            before_iteration=before_iteration,
            show_progress=args.progress_bar,
        )
    finally:
        task.close()
    summary = {"progress": dataclasses.asdict(progress), "last": trainer.history[-1] if trainer.history else None}
    write_json(args.out / "summary.json", summary)
    print(json.dumps(summary["progress"]))
    return summary
