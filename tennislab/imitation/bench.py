"""`tennislab bench imitate`: end-to-end PPO training samples/s of the imitation policy.

Both figures come from the same training iterations: end-to-end samples/s (simulation, reward and
observation, policy inference, PPO update) and the simulation-only figure (samples over the time
spent inside BatchedSim.step). Their ratio says how much of the simulator's speed training keeps.
The reference is the first clip the rh1 motion generator makes (seed 0), so the benchmark needs no
data on disk.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from pathlib import Path
from typing import Optional

import torch

from tennislab.benchmark import machine_description
from tennislab.errors import UserError
from tennislab.imitation.env import ImitationEnvConfig
from tennislab.imitation.reference import build_bank
from tennislab.imitation.train import make_env, task_humanoid
from tennislab.io import write_json
from tennislab.motion.clip import MotionClip
from tennislab.rl.ppo import PPOConfig, Trainer


@dataclasses.dataclass
class ImitateBenchArgs:
    num_envs: tuple[int, ...] = (64, 256)
    """environment counts to measure"""
    iterations: int = 3
    """timed PPO iterations per count (after one warm-up iteration)"""
    horizon: int = 32
    hidden_dims: tuple[int, ...] = PPOConfig.hidden_dims
    nthread: Optional[int] = None
    """simulation threads; None = all cores"""
    torch_threads: int = 1
    json: bool = False
    out: Optional[Path] = None


def run(args: ImitateBenchArgs) -> dict:
    if args.iterations < 1 or not args.num_envs or min(args.num_envs) < 1:
        raise UserError("need iterations >= 1 and positive environment counts")
    from tennislab.motion.generator.library import generate_clips

    return measure(args, next(iter(generate_clips("rh1", 0.5, seed=0))))


def measure(args: ImitateBenchArgs, clip: MotionClip) -> dict:
    """The benchmark with `clip` as the reference."""
    torch.set_num_threads(args.torch_threads)
    bank = build_bank([clip], clip.shape, clip.fps)
    ppo = PPOConfig(horizon=args.horizon, hidden_dims=args.hidden_dims)
    results = []
    for n in args.num_envs:
        env = make_env(bank, ImitationEnvConfig(num_envs=n, nthread=args.nthread), task_humanoid([clip]))
        try:
            with tempfile.TemporaryDirectory() as run_dir:
                trainer = Trainer(env, ppo, Path(run_dir))
                trainer.train(1, show_progress=False)
                sim_before = env.task.sim_seconds
                trainer.train(args.iterations, show_progress=False)
                timed = trainer.history[1:]
                sim_s = env.task.sim_seconds - sim_before
        finally:
            env.task.close()
        samples = n * args.horizon * len(timed)
        collect_s = sum(r["collect_s"] for r in timed)
        update_s = sum(r["update_s"] for r in timed)
        results.append({
            "num_envs": n,
            "samples": samples,
            "end_to_end_samples_per_s": samples / (collect_s + update_s),
            "sim_only_samples_per_s": samples / sim_s,
            "ratio": sim_s / (collect_s + update_s),  # end-to-end over sim-only
            "share_env_and_policy": (collect_s - sim_s) / (collect_s + update_s),
            "share_update": update_s / (collect_s + update_s),
        })
    summary = {
        "benchmark": "imitate: PPO training samples/s (sim + env + policy + update) beside the sim-only figure of the same run",
        "machine": machine_description(),
        "threads": env.task.sim.cfg.threads,
        "horizon": args.horizon,
        "hidden_dims": list(args.hidden_dims),
        "iterations": args.iterations,
        "results": results,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"# {summary['benchmark']}  ({summary['machine']}, {summary['threads']} threads)")
        print(f"  {'envs':>5} {'end-to-end/s':>12} {'sim-only/s':>11} {'ratio':>6} {'env+pol':>7} {'update':>6}")
        for r in results:
            print(f"  {r['num_envs']:>5} {r['end_to_end_samples_per_s']:>12.0f} {r['sim_only_samples_per_s']:>11.0f} {r['ratio']:>6.3f}"
                  f" {r['share_env_and_policy']:>7.2f} {r['share_update']:>6.2f}")
    if args.out is not None:
        write_json(args.out, summary)
    return summary
