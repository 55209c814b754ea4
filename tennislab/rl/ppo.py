"""PPO through rsl-rl-lib (rsl_rl.algorithms.PPO, its MLP models, rollout storage and empirical
observation normalisation), driven by our own iteration loop.

Why our loop and not rsl-rl's OnPolicyRunner.learn: we need a progress bar with samples/s and mean
reward, checkpoints every few minutes of wall time (not every k iterations), a per-iteration hook
(residual annealing), a wall-time budget, and the simulation's share of the time for the benchmark.
The loop is the same sequence the runner uses (act, env step, process_env_step, compute_returns,
update); checkpoints hold rsl-rl's own state dicts plus our counters and configs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import time
from pathlib import Path
from typing import Any, Callable, Literal

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from tqdm import tqdm

from tennislab.config import to_dict
from tennislab.errors import UserError
from tennislab.io import atomic_path
from tennislab.rl.vecenv import POLICY_GROUP, RslVecEnv, policy_observation

LATEST = "latest.pt"
KEEP_CHECKPOINTS = 3
"""numbered checkpoints kept besides latest.pt by default (older ones are deleted; 0 keeps all)"""
CHECKPOINT_VERSION = 1
_PPO_KEYS = {"actor_state_dict", "rsl_cfg", "num_obs", "num_actions"}
"""what every PPO checkpoint holds (a motion VAE's checkpoint has the same version number)"""


@dataclasses.dataclass
class PPOConfig:
    hidden_dims: tuple[int, ...] = (512, 256)
    """actor and critic MLP widths; the paper's (1024, 1024, 512) costs ~5x more per sample on 2 CPU cores"""
    activation: str = "relu"
    init_std: float = 0.173
    """action standard deviation (exp(-1.756), facts.md)"""
    learn_std: bool = False
    learning_rate: float = 1e-4
    schedule: Literal["fixed", "adaptive"] = "adaptive"
    """adaptive: rsl-rl scales the learning rate to hold the KL near desired_kl"""
    desired_kl: float = 0.01
    gamma: float = 0.99
    lam: float = 0.95
    clip_param: float = 0.2
    horizon: int = 32
    """environment steps per environment per iteration"""
    num_mini_batches: int = 4
    num_epochs: int = 5
    value_loss_coef: float = 5.0
    entropy_coef: float = 0.0
    max_grad_norm: float = 1.0
    obs_normalization: bool = True
    actor_output_gain: float = 0.01
    """scale of the actor's initial output layer: a fresh policy acts ~0 (for imitation: plain PD
    tracking of the reference, which already stands up far better than random offsets)"""

    def __post_init__(self) -> None:
        if self.horizon < 1 or self.num_mini_batches < 1 or self.num_epochs < 1 or not self.hidden_dims:
            raise UserError("horizon, num_mini_batches, num_epochs must be positive and hidden_dims non-empty")


def rsl_train_cfg(cfg: PPOConfig) -> dict[str, Any]:
    """rsl-rl's train config dict for our PPOConfig."""
    model = {
        "class_name": "rsl_rl.models:MLPModel",
        "hidden_dims": list(cfg.hidden_dims),
        "activation": cfg.activation,
        "obs_normalization": cfg.obs_normalization,
    }
    return {
        "num_steps_per_env": cfg.horizon,
        "obs_groups": {"actor": [POLICY_GROUP], "critic": [POLICY_GROUP]},
        "multi_gpu": None,
        "algorithm": {
            "class_name": "rsl_rl.algorithms:PPO",
            "num_learning_epochs": cfg.num_epochs,
            "num_mini_batches": cfg.num_mini_batches,
            "clip_param": cfg.clip_param,
            "gamma": cfg.gamma,
            "lam": cfg.lam,
            "value_loss_coef": cfg.value_loss_coef,
            "entropy_coef": cfg.entropy_coef,
            "learning_rate": cfg.learning_rate,
            "max_grad_norm": cfg.max_grad_norm,
            "schedule": cfg.schedule,
            "desired_kl": cfg.desired_kl,
        },
        "actor": {
            **model,
            "distribution_cfg": {
                "class_name": "rsl_rl.modules:GaussianDistribution",
                "init_std": cfg.init_std,
                "learn_std": cfg.learn_std,
            },
        },
        "critic": dict(model),
    }


@dataclasses.dataclass
class Progress:
    """Counters that survive a resume."""

    iteration: int = 0
    samples: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0


class Trainer:
    """rsl-rl PPO on an RslVecEnv, with checkpoints, TensorBoard and a progress bar."""

    def __init__(
        self, env: RslVecEnv, cfg: PPOConfig, run_dir: Path, meta: dict[str, Any] | None = None,
        keep_checkpoints: int = KEEP_CHECKPOINTS, seed: int = 0,
    ) -> None:
        """`seed` seeds torch's global generator, which draws the networks' first weights and every
        sampled action: a run is the same run again with the same seed (a resumed run is not)."""
        if keep_checkpoints < 0:
            raise UserError("keep_checkpoints must be 0 (keep all) or positive")
        self.env = env
        self.keep_checkpoints = keep_checkpoints
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.meta = dict(meta or {})
        """saved with every checkpoint (task config, data, stage...)"""
        self.rsl_cfg = rsl_train_cfg(cfg)
        torch.manual_seed(seed)
        with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints both networks
            self.alg: PPO = PPO.construct_algorithm(env.get_observations(), env, self.rsl_cfg, "cpu")
        output = [m for m in self.alg.actor.mlp if isinstance(m, torch.nn.Linear)][-1]
        with torch.no_grad():
            output.weight.mul_(cfg.actor_output_gain)
            output.bias.zero_()
        self.progress = Progress()
        self.history: list[dict[str, float]] = []

    # -- checkpoints ----------------------------------------------------------------------------

    def save(self, path: Path) -> None:
        state = {
            "version": CHECKPOINT_VERSION,
            **self.alg.save(),
            "rsl_cfg": self.rsl_cfg,
            "ppo": to_dict(self.cfg),
            "progress": dataclasses.asdict(self.progress),
            "num_obs": int(self.env.get_observations()[POLICY_GROUP].shape[1]),
            "num_actions": self.env.num_actions,
            "meta": self.meta,
        }
        with atomic_path(path) as tmp:
            torch.save(state, tmp)

    def load(self, path: Path, weights_only: bool = False, state: dict[str, Any] | None = None) -> dict[str, Any]:
        """Restore a checkpoint; weights_only: the networks only (fine-tuning from another run);
        `state`: the checkpoint as already read (and changed, e.g. `widen_actions`) from `path`."""
        state = read_checkpoint(path) if state is None else state
        num_obs = int(self.env.get_observations()[POLICY_GROUP].shape[1])
        if (state["num_obs"], state["num_actions"]) != (num_obs, self.env.num_actions):
            raise UserError(
                f"{path} was trained with {state['num_obs']} observations and {state['num_actions']} actions;"
                f" this task has {num_obs} and {self.env.num_actions}"
            )
        parts = {"actor": True, "critic": "critic_state_dict" in state, "optimizer": not weights_only}
        self.alg.load(state, parts, strict=True)
        if self.cfg.schedule == "fixed":  # rsl-rl restores the saved rate; a fixed schedule runs at the configured one
            self.alg.learning_rate = self.cfg.learning_rate
            for group in self.alg.optimizer.param_groups:
                group["lr"] = self.cfg.learning_rate
        if weights_only:  # a new run starts here: remember what trained these networks before it
            self.meta["init_from"] = {"path": str(path), "stage": state.get("meta", {}).get("stage"), "samples": lineage_samples(state)}
        else:
            self.progress = Progress(**state["progress"])
            if "init_from" in state.get("meta", {}):
                self.meta.setdefault("init_from", state["meta"]["init_from"])
        return state

    # -- the loop -------------------------------------------------------------------------------

    def train(
        self,
        iterations: int,
        checkpoint_every_s: float = 300.0,
        max_wall_s: float | None = None,
        before_iteration: Callable[[int], dict[str, float]] | None = None,
        show_progress: bool = True,
    ) -> Progress:
        """Run up to `iterations` more PPO iterations (or until max_wall_s); checkpoint on the way.

        before_iteration(iteration) may change the task (e.g. anneal residuals) and returns scalars
        to log."""
        from torch.utils.tensorboard import SummaryWriter

        self.run_dir.mkdir(parents=True, exist_ok=True)
        writer = SummaryWriter(str(self.run_dir / "tensorboard"))
        task = self.env.task
        obs = self.env.get_observations()
        self.alg.train_mode()
        started = last_save = time.perf_counter()
        wall_at_start = self.progress.wall_s
        bar = tqdm(total=iterations, desc="ppo", unit="it", disable=not show_progress, dynamic_ncols=True)
        try:
            for _ in range(iterations):
                if max_wall_s is not None and time.perf_counter() - started >= max_wall_s:
                    break
                it = self.progress.iteration
                scalars = before_iteration(it) if before_iteration else {}
                t0, sim0 = time.perf_counter(), getattr(task, "sim_seconds", 0.0)
                reward_sum = torch.zeros(())
                logs: dict[str, float] = {}
                with torch.inference_mode():
                    for _ in range(self.cfg.horizon):
                        actions = self.alg.act(obs)
                        obs, rewards, dones, extras = self.env.step(actions)
                        self.alg.process_env_step(obs, rewards, dones, extras)
                        reward_sum += rewards.mean()
                        for key, value in extras["log"].items():
                            logs[key] = logs.get(key, 0.0) + float(value) / self.cfg.horizon
                    self.alg.compute_returns(obs)
                t1 = time.perf_counter()
                losses = self.alg.update()
                t2 = time.perf_counter()
                sim_s = getattr(task, "sim_seconds", 0.0) - sim0
                samples = self.env.num_envs * self.cfg.horizon
                self.progress.iteration += 1
                self.progress.samples += samples
                self.progress.wall_s = wall_at_start + (t2 - started)
                self.progress.sim_s += sim_s
                returns, lengths = self.env.pop_episode_stats()
                record = {
                    "iteration": it,
                    "samples": self.progress.samples,
                    "samples_per_s": samples / (t2 - t0),
                    "sim_samples_per_s": samples / sim_s if sim_s > 0 else float("nan"),
                    "collect_s": t1 - t0,
                    "update_s": t2 - t1,
                    "mean_reward": float(reward_sum) / self.cfg.horizon,
                    "learning_rate": self.alg.learning_rate,
                    **({"episode_return": sum(returns) / len(returns), "episode_length": sum(lengths) / len(lengths)} if returns else {}),
                    **{f"loss/{k}": v for k, v in losses.items()},
                    **{f"env{k}": v for k, v in logs.items()},
                    **scalars,
                }
                self.history.append(record)
                for key, value in record.items():
                    if key != "iteration":
                        writer.add_scalar(key, value, self.progress.samples)
                bar.update(1)
                bar.set_postfix(
                    {"samples/s": f"{record['samples_per_s']:.0f}", "reward": f"{record['mean_reward']:.3f}",
                     "ep_len": f"{record.get('episode_length', float('nan')):.0f}",
                     "mpjpe": f"{record.get('env/mpjpe_m', float('nan')):.3f}"}
                )
                if time.perf_counter() - last_save >= checkpoint_every_s:
                    self.checkpoint()
                    last_save = time.perf_counter()
        finally:
            bar.close()
            self.checkpoint()
            writer.close()
        return self.progress

    def checkpoint(self) -> Path:
        """Write model_<iteration>.pt and latest.pt (both atomic)."""
        path = self.run_dir / f"model_{self.progress.iteration:06d}.pt"
        self.save(path)
        self.save(self.run_dir / LATEST)
        if self.keep_checkpoints:
            for old in sorted(self.run_dir.glob("model_*.pt"))[:-self.keep_checkpoints]:
                old.unlink()
        return path


def lineage_samples(state: dict[str, Any]) -> int:
    """Samples that trained a checkpoint's networks: its run's and those of the runs it started from."""
    return int(state.get("progress", {}).get("samples", 0)) + int(state.get("meta", {}).get("init_from", {}).get("samples", 0))


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if path.is_dir():
        path = path / LATEST
    if not path.is_file():
        raise UserError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises many kinds for a damaged file
        raise UserError(f"{path} is not a readable checkpoint ({err})") from None
    if not isinstance(state, dict) or state.get("version") != CHECKPOINT_VERSION or not _PPO_KEYS <= state.keys():
        other = f": it is a {state['format']!r} file" if isinstance(state, dict) and "format" in state else ""
        raise UserError(f"{path} is not a tennislab PPO checkpoint (version {CHECKPOINT_VERSION}){other}")
    return state


def widen_actions(state: dict[str, Any], extra: int) -> dict[str, Any]:
    """A copy of a checkpoint whose actor has `extra` more actions, appended after the old ones:
    their mean starts at zero (the output layer's new rows and biases are zero, so the policy acts
    as before) and their exploration noise is that of the last `extra` old actions. The optimiser
    state is dropped."""
    actor = dict(state["actor_state_dict"])
    last = max(int(k.split(".")[1]) for k in actor if k.startswith("mlp.") and k.endswith(".weight"))
    weight, bias = actor[f"mlp.{last}.weight"], actor[f"mlp.{last}.bias"]
    actor[f"mlp.{last}.weight"] = torch.cat([weight, weight.new_zeros(extra, weight.shape[1])])
    actor[f"mlp.{last}.bias"] = torch.cat([bias, bias.new_zeros(extra)])
    for key in ("distribution.std_param", "distribution.log_std_param"):
        if key in actor:
            actor[key] = torch.cat([actor[key], actor[key][-extra:]])
    out = {k: v for k, v in state.items() if k != "optimizer_state_dict"}
    return {**out, "actor_state_dict": actor, "num_actions": int(state["num_actions"]) + extra}


def load_actor(path: str | Path) -> tuple[MLPModel, dict[str, Any]]:
    """The trained actor (deterministic: forward() returns the action mean) and its checkpoint."""
    state = read_checkpoint(path)
    actor_cfg = {k: v for k, v in state["rsl_cfg"]["actor"].items() if k != "class_name"}
    example = policy_observation(torch.zeros(1, state["num_obs"]))
    actor = MLPModel(example, state["rsl_cfg"]["obs_groups"], "actor", state["num_actions"], **actor_cfg)
    actor.load_state_dict(state["actor_state_dict"])
    actor.eval()
    return actor, state


def export_policy(checkpoint: str | Path, out: str | Path) -> Path:
    """A third-size copy of a checkpoint without the optimiser state: enough to run the actor and
    to start further training from it (--init-from; Adam's moments start afresh)."""
    state = read_checkpoint(checkpoint)
    keep = {k: v for k, v in state.items() if k != "optimizer_state_dict"}
    with atomic_path(out) as tmp:
        torch.save(keep, tmp)
    return Path(out)
