"""The thin adapter between our batched tasks and rsl-rl's VecEnv.

Our tasks return (obs, reward, terminated, truncated, info) like Gymnasium; rsl-rl wants a
TensorDict of observation groups, one `dones` flag and the time-outs in `extras["time_outs"]`
(it bootstraps their value instead of treating them as failures).
"""

from __future__ import annotations

from typing import Protocol

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

POLICY_GROUP = "policy"


class BatchedTask(Protocol):
    """What a task offers: N environments stepped together on torch tensors."""

    num_envs: int
    num_actions: int
    max_episode_length: int
    episode_length_buf: torch.Tensor

    def observe(self) -> torch.Tensor: ...

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict]: ...


def policy_observation(obs: torch.Tensor) -> TensorDict:
    """A (N, D) observation as the TensorDict rsl-rl models read."""
    return TensorDict({POLICY_GROUP: obs}, batch_size=[obs.shape[0]])


class RslVecEnv(VecEnv):
    """rsl_rl.env.VecEnv over a BatchedTask; episode statistics accumulate for logging."""

    def __init__(self, task: BatchedTask, cfg: dict | None = None, device: str = "cpu") -> None:
        self.task = task
        self.num_envs = task.num_envs
        self.num_actions = task.num_actions
        self.max_episode_length = task.max_episode_length
        self.device = device
        self.cfg = cfg or {}
        self.episode_returns: list[float] = []
        self.episode_lengths: list[int] = []
        self._return = torch.zeros(task.num_envs)

    @property
    def episode_length_buf(self) -> torch.Tensor:  # shared with the task, as rsl-rl expects
        return self.task.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.task.episode_length_buf = value

    def get_observations(self) -> TensorDict:
        return policy_observation(self.task.observe())

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        lengths = self.task.episode_length_buf + 1
        obs, reward, terminated, truncated, info = self.task.step(actions)
        dones = terminated | truncated
        self._return += reward
        if dones.any():
            self.episode_returns.extend(self._return[dones].tolist())
            self.episode_lengths.extend(lengths[dones].tolist())
            self._return[dones] = 0.0
        log = {f"/{k}": v.float().mean() for k, v in info.get("terms", {}).items()}
        if "mpjpe_m" in info:
            log["/mpjpe_m"] = info["mpjpe_m"].mean()
        log["/terminated"] = terminated.float().mean()
        extras = {"time_outs": truncated.float(), "log": log}
        return policy_observation(obs), reward, dones.long(), extras

    def pop_episode_stats(self) -> tuple[list[float], list[int]]:
        """Returns and lengths of the episodes finished since the last call."""
        out = (self.episode_returns, self.episode_lengths)
        self.episode_returns, self.episode_lengths = [], []
        return out
