"""rsl-rl through our adapter and trainer, on a toy task that needs no simulator."""

import dataclasses

import pytest
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from tennislab.errors import UserError
from tennislab.rl.ppo import LATEST, PPOConfig, Trainer, export_policy, lineage_samples, load_actor, read_checkpoint, widen_actions
from tennislab.rl.vecenv import POLICY_GROUP, RslVecEnv, policy_observation


class PointTask:
    """Move a point to the origin: obs = position, action = velocity, reward = exp(-|x|^2)."""

    def __init__(self, num_envs: int = 16, dim: int = 3, horizon: int = 20) -> None:
        self.num_envs, self.num_actions, self.max_episode_length = num_envs, dim, horizon
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)
        self.generator = torch.Generator().manual_seed(0)
        self.x = torch.randn(num_envs, dim, generator=self.generator)

    def observe(self) -> torch.Tensor:
        return self.x.clone()

    def step(self, actions):
        self.x = self.x + 0.2 * actions.clamp(-1, 1)
        self.episode_length_buf += 1
        reward = torch.exp(-self.x.square().sum(-1))
        terminated = self.x.norm(dim=-1) > 4.0
        truncated = ~terminated & (self.episode_length_buf >= self.max_episode_length)
        done = terminated | truncated
        self.x[done] = torch.randn(int(done.sum()), self.x.shape[1], generator=self.generator)
        self.episode_length_buf[done] = 0
        return self.observe(), reward, terminated, truncated, {"terms": {"reward": reward}}


SMALL = PPOConfig(hidden_dims=(32,), horizon=8, num_mini_batches=2, num_epochs=2, learning_rate=1e-3, init_std=0.5)


def test_adapter_is_an_rsl_rl_vecenv():
    env = RslVecEnv(PointTask())
    assert isinstance(env, VecEnv)
    obs = env.get_observations()
    assert isinstance(obs, TensorDict) and obs[POLICY_GROUP].shape == (16, 3)
    for _ in range(20):
        obs, reward, dones, extras = env.step(torch.zeros(16, 3))
    assert reward.shape == dones.shape == extras["time_outs"].shape == (16,)
    assert dones.all() and extras["time_outs"].all()  # every episode hit its 20-step limit together
    returns, lengths = env.pop_episode_stats()
    assert lengths == [20] * 16 and env.pop_episode_stats() == ([], [])
    env.episode_length_buf = torch.full((16,), 3)  # rsl-rl may randomise episode starts
    assert (env.task.episode_length_buf == 3).all()


def test_ppo_trains_saves_and_resumes(tmp_path):
    torch.manual_seed(0)
    trainer = Trainer(RslVecEnv(PointTask()), SMALL, tmp_path / "run", meta={"task": "point"})
    progress = trainer.train(3, show_progress=False)
    assert progress.iteration == 3 and progress.samples == 3 * 16 * 8
    assert (tmp_path / "run" / LATEST).is_file() and (tmp_path / "run" / "model_000003.pt").is_file()
    assert any((tmp_path / "run" / "tensorboard").iterdir())
    record = trainer.history[-1]
    assert record["samples_per_s"] > 0 and 0 < record["mean_reward"] <= 1
    resumed = Trainer(RslVecEnv(PointTask()), SMALL, tmp_path / "run")
    resumed.load(tmp_path / "run")
    assert resumed.progress.iteration == 3 and resumed.progress.samples == progress.samples
    for a, b in zip(trainer.alg.actor.parameters(), resumed.alg.actor.parameters()):
        assert torch.equal(a, b)
    # The observation normaliser is part of the actor and comes back too.
    assert torch.equal(trainer.alg.actor.obs_normalizer._mean, resumed.alg.actor.obs_normalizer._mean)
    assert resumed.train(1, show_progress=False).iteration == 4
    fresh = Trainer(RslVecEnv(PointTask()), SMALL, tmp_path / "other")
    fresh.load(tmp_path / "run" / LATEST, weights_only=True)
    assert fresh.progress.iteration == 0
    # The new run remembers what trained its networks, through resumes and further generations.
    assert fresh.meta["init_from"]["samples"] == 4 * 16 * 8
    fresh.train(1, show_progress=False)
    resumed_fresh = Trainer(RslVecEnv(PointTask()), SMALL, tmp_path / "other")
    resumed_fresh.load(tmp_path / "other" / LATEST)
    assert resumed_fresh.meta["init_from"]["samples"] == 4 * 16 * 8
    assert lineage_samples(read_checkpoint(tmp_path / "other" / LATEST)) == 5 * 16 * 8
    third = Trainer(RslVecEnv(PointTask()), SMALL, tmp_path / "third")
    third.load(tmp_path / "other" / LATEST, weights_only=True)
    assert third.meta["init_from"]["samples"] == 5 * 16 * 8


def test_checkpoint_rotation_keeps_the_newest_or_all(tmp_path):
    for keep, expected in [(2, ["model_000003.pt", "model_000004.pt"]), (0, [f"model_00000{i}.pt" for i in range(1, 5)])]:
        trainer = Trainer(RslVecEnv(PointTask()), SMALL, tmp_path / str(keep), keep_checkpoints=keep)
        for _ in range(4):
            trainer.train(1, show_progress=False)
        assert sorted(p.name for p in (tmp_path / str(keep)).glob("model_*.pt")) == expected
    with pytest.raises(UserError):
        Trainer(RslVecEnv(PointTask()), SMALL, tmp_path / "bad", keep_checkpoints=-1)


def test_files_that_are_not_ppo_checkpoints_are_user_errors(tmp_path):
    (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="not a readable checkpoint"):
        read_checkpoint(tmp_path / "garbage.pt")
    # a motion VAE checkpoint carries the same version number but none of a policy's parts
    torch.save({"format": "tennislab-motion-vae", "version": 1, "state_dict": {}}, tmp_path / "mvae.pt")
    with pytest.raises(UserError, match="not a tennislab PPO checkpoint.*motion-vae"):
        load_actor(tmp_path / "mvae.pt")


@pytest.mark.slow
def test_ppo_learns_the_toy_task(tmp_path):
    torch.manual_seed(0)
    trainer = Trainer(RslVecEnv(PointTask(num_envs=64)), SMALL, tmp_path)
    trainer.train(30, show_progress=False)
    rewards = [r["mean_reward"] for r in trainer.history]
    assert sum(rewards[-5:]) / 5 > sum(rewards[:5]) / 5 + 0.1


def test_exported_actor_acts_like_the_trained_one(tmp_path):
    trainer = Trainer(RslVecEnv(PointTask()), SMALL, tmp_path)
    trainer.train(2, show_progress=False)
    small = export_policy(tmp_path / LATEST, tmp_path / "policy.pt")
    assert "optimizer_state_dict" not in read_checkpoint(small)
    actor, state = load_actor(small)
    obs = policy_observation(torch.randn(5, 3))
    trainer.alg.eval_mode()
    assert torch.allclose(actor(obs), trainer.alg.actor(obs))
    assert state["progress"]["iteration"] == 2
    further = Trainer(RslVecEnv(PointTask()), SMALL, tmp_path / "further")
    further.load(small, weights_only=True)  # the export also starts further training
    assert torch.allclose(further.alg.actor(obs), actor(obs))


def test_a_fresh_actor_starts_near_zero_actions():
    trainer = Trainer(RslVecEnv(PointTask()), dataclasses.replace(SMALL, actor_output_gain=0.0), "unused")
    assert trainer.alg.actor(policy_observation(torch.randn(8, 3) * 10)).abs().max() == 0


def test_a_fixed_schedule_resumes_at_the_configured_learning_rate(tmp_path):
    fixed = dataclasses.replace(SMALL, schedule="fixed", learning_rate=3e-4)
    Trainer(RslVecEnv(PointTask()), fixed, tmp_path / "run").train(1, show_progress=False)
    slower = Trainer(RslVecEnv(PointTask()), dataclasses.replace(fixed, learning_rate=1e-4), tmp_path / "run")
    slower.load(tmp_path / "run")
    assert slower.alg.learning_rate == 1e-4
    assert all(group["lr"] == 1e-4 for group in slower.alg.optimizer.param_groups)


def test_widened_actions_start_at_zero_and_leave_the_old_ones_as_they_were(tmp_path):
    trainer = Trainer(RslVecEnv(PointTask()), SMALL, tmp_path)
    trainer.train(2, show_progress=False)
    state = read_checkpoint(tmp_path / LATEST)
    wide = widen_actions(state, 2)
    assert wide["num_actions"] == 5 and "optimizer_state_dict" not in wide
    more = Trainer(RslVecEnv(WideTask()), SMALL, tmp_path / "wide")
    more.load(tmp_path / LATEST, weights_only=True, state=wide)
    obs = policy_observation(torch.randn(7, 3))
    trainer.alg.eval_mode()
    more.alg.eval_mode()
    out = more.alg.actor(obs)
    assert torch.allclose(out[:, :3], trainer.alg.actor(obs)) and torch.equal(out[:, 3:], torch.zeros(7, 2))
    std = wide["actor_state_dict"]["distribution.std_param"]
    assert torch.equal(std[3:], std[1:3]), "the new actions explore like the last old ones"
    with pytest.raises(UserError, match="actions"):
        more.load(tmp_path / LATEST, weights_only=True)


class WideTask(PointTask):
    """PointTask's observations with two more (ignored) actions."""

    def __init__(self) -> None:
        super().__init__()
        self.num_actions = 5

    def step(self, actions):
        return super().step(actions[:, :3])
