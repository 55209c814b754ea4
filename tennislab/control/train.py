"""`tennislab control train --stage N`: the high-level policy's curriculum (paper 7.3).

Stage 1 rewards reaching the ball with the racket at the swing's contact phase (eq. 8), stage 2
adds the bounce reward (eq. 9) toward three fixed targets, stage 3 asks for continuous targets.
Each stage starts from the previous stage's weights (--init-from) with the paper's learning
rate and action noise as defaults. A run folder holds config.json, TensorBoard logs,
model_<it>.pt every few minutes and latest.pt; --resume continues it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Optional

import torch

from tennislab.config import to_dict, write_resolved_config
from tennislab.control.env import RewardConfig, TaskConfig, TennisEnv, stage_task
from tennislab.embedding.rollout import MotionEmbedding
from tennislab.errors import UserError
from tennislab.io import write_json
from tennislab.rl.ppo import KEEP_CHECKPOINTS, LATEST, PPOConfig, Trainer
from tennislab.rl.vecenv import RslVecEnv

STAGE_PPO = {1: (1e-4, 0.5), 2: (2e-5, 0.2), 3: (1e-5, 0.05)}
"""stage -> (learning rate, action std): the paper's 1e-4 / 2e-5 / 1e-5 and Sigma 0.25 / 0.04 / 0.0025"""


def embedding_path(style: str) -> Path:
    """The shipped motion VAE of a player style."""
    return Path("models/embedding") / style / "mvae.pt"


@dataclasses.dataclass
class TrainArgs:
    out: Path
    """run folder (checkpoints, TensorBoard logs, config.json)"""
    stage: int = 1
    style: str = "rh1"
    """player style: its motion VAE is models/embedding/STYLE/mvae.pt unless --embedding is given"""
    embedding: Optional[Path] = None
    init_from: Optional[Path] = None
    """checkpoint (or run folder) whose networks start this run: the previous stage's"""
    resume: bool = False
    iterations: int = 1000
    max_hours: Optional[float] = None
    checkpoint_every_min: float = 3.0
    keep_checkpoints: int = KEEP_CHECKPOINTS
    """numbered checkpoints kept in the run folder besides latest.pt (0: all of them, e.g. to pick one on held-out data later)"""
    num_envs: int = 256
    launch_pool: int = 2048
    """distinct incoming balls drawn from the launcher at the start"""
    serve_fraction: float = 0.0
    """share of episodes that start with a serve (pre-serve pose, ball tossed; TaskConfig.serve_fraction)"""
    learning_rate: Optional[float] = None
    """None: the stage's (STAGE_PPO)"""
    action_std: Optional[float] = None
    """None: the stage's (STAGE_PPO)"""
    bounce_scale: Optional[float] = None
    """alpha_b of eq. 9 in 1/m^2 (None: the paper's 0.25). The paper's pays nothing for a return
    that lands 5 m or more from its target; a smaller one (e.g. 0.01) still tells a policy whose
    returns all land wide which way is better"""
    seed: int = 0
    torch_threads: int = 1
    ppo: PPOConfig = dataclasses.field(default_factory=lambda: PPOConfig(schedule="fixed", hidden_dims=(512, 256)))
    progress_bar: bool = True


def make_task(args: TrainArgs) -> TaskConfig:
    reward = RewardConfig() if args.bounce_scale is None else RewardConfig(bounce_scale=args.bounce_scale)
    return stage_task(args.stage, num_envs=args.num_envs, launch_pool=args.launch_pool, serve_fraction=args.serve_fraction, seed=args.seed,
                      reward=reward)


def run(args: TrainArgs) -> dict:
    if args.stage not in STAGE_PPO:
        raise UserError(f"--stage must be 1, 2 or 3, got {args.stage}")
    if args.resume and not (args.out / LATEST).is_file():
        raise UserError(f"nothing to resume: {args.out / LATEST} does not exist")
    if not args.resume and (args.out / LATEST).is_file():
        raise UserError(f"{args.out} already holds a run: pass --resume to continue it, or choose a new --out")
    if args.iterations < 1 or args.checkpoint_every_min <= 0 or args.num_envs < 1 or args.keep_checkpoints < 0:
        raise UserError("iterations, checkpoint_every_min and num_envs must be positive, keep_checkpoints 0 (all) or more")
    if args.bounce_scale is not None and args.bounce_scale <= 0:
        raise UserError(f"--bounce-scale must be positive, got {args.bounce_scale}")
    torch.set_num_threads(args.torch_threads)
    embedding = MotionEmbedding.load(args.embedding or embedding_path(args.style))
    lr, std = STAGE_PPO[args.stage]
    ppo = dataclasses.replace(args.ppo, learning_rate=args.learning_rate or lr, init_std=args.action_std or std)
    task_cfg = make_task(args)
    env = RslVecEnv(TennisEnv(embedding, task_cfg), cfg=to_dict(task_cfg))
    meta = {
        "task": "tennis", "stage": args.stage, "style": embedding.style,
        "embedding": str(args.embedding or embedding_path(args.style)), "env": to_dict(task_cfg),
    }
    trainer = Trainer(env, ppo, args.out, meta=meta, keep_checkpoints=args.keep_checkpoints, seed=args.seed)
    if args.resume:
        trainer.load(args.out / LATEST)
    elif args.init_from is not None:
        trainer.load(args.init_from, weights_only=True)
        # The stage's action noise replaces the previous stage's (the paper lowers it per stage).
        with torch.no_grad():
            trainer.alg.actor.distribution.std_param.fill_(ppo.init_std)
    args.out.mkdir(parents=True, exist_ok=True)
    write_resolved_config(args, args.out, name=f"config_{trainer.progress.iteration:06d}.json")
    progress = trainer.train(
        args.iterations, checkpoint_every_s=60.0 * args.checkpoint_every_min,
        max_wall_s=None if args.max_hours is None else 3600.0 * args.max_hours, show_progress=args.progress_bar,
    )
    summary = {"progress": dataclasses.asdict(progress), "last": trainer.history[-1] if trainer.history else None}
    write_json(args.out / "summary.json", summary)
    print(json.dumps(summary["progress"]))
    return summary
