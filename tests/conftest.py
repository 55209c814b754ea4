import os
from pathlib import Path

import pytest
import torch

from tennislab.embedding.rollout import MotionEmbedding
from tennislab.rl.ppo import PPOConfig

os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    """The real test material beside the checkout (../shared/data); skipped where absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real test material not found at {SHARED_DATA}")
    return SHARED_DATA


RH2_VAE = REPO / "models/embedding/rh2/mvae.pt"


@pytest.fixture(scope="session")
def embedding() -> MotionEmbedding:
    """The shipped two-handed right-hander's motion VAE (the action space of its controller)."""
    torch.set_num_threads(1)
    return MotionEmbedding.load(RH2_VAE)


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """A high-level checkpoint from two short PPO iterations (untrained, but real end to end)."""
    from tennislab.control.train import TrainArgs, run

    out = tmp_path_factory.mktemp("control") / "run"
    ppo = PPOConfig(schedule="fixed", hidden_dims=(32,), horizon=4, num_mini_batches=1, num_epochs=1)
    run(TrainArgs(out=out, stage=1, style="rh2", embedding=RH2_VAE, iterations=2, num_envs=8, launch_pool=16,
                  progress_bar=False, ppo=ppo))
    return out / "latest.pt"
