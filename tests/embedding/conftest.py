from pathlib import Path

import numpy as np
import pytest
import torch

from tennislab.embedding.model import ModelConfig
from tennislab.embedding.train import TrainConfig, train

from tennislab.humanoid.skeleton import NUM_JOINTS
from tennislab.kinematics.rotations import euler_xyz_to_quat
from tennislab.motion.clip import Contact, MotionClip
from tennislab.motion.dataset import write_dataset

CYCLE = 40
"""frames from one own contact to the next in the synthetic rallies"""


def rally_clip(seed: int, frames: int = 160) -> MotionClip:
    """A smooth periodic 'rally': the root sways along the baseline, every joint swings with the
    shot cycle, own contacts every CYCLE frames and the opponent's half a cycle later."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 30.0
    w = 2 * np.pi * 30.0 / CYCLE
    offset = rng.uniform(0, CYCLE)
    phase = w * (t + offset / 30.0)
    root = np.stack([0.6 * np.sin(phase), -11.5 + 0.1 * np.cos(phase), 0.93 + 0.03 * np.sin(2 * phase)], axis=1)
    amp = rng.uniform(0.1, 0.4, size=(NUM_JOINTS - 1, 3))
    lag = rng.uniform(0, 2 * np.pi, size=(NUM_JOINTS - 1, 3))
    angles = amp * np.sin(phase[:, None, None] + lag)
    hinges = euler_xyz_to_quat(torch.as_tensor(angles)).numpy()
    yaw = 0.3 * np.sin(phase)
    pelvis = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
    rotations = np.concatenate([pelvis[:, None], hinges], axis=1)
    # phase pi (own contact) where phase % 2pi == pi, the opponent's at 0
    first_own = int(np.ceil((np.pi - phase[0] % (2 * np.pi)) % (2 * np.pi) / (w / 30.0)))
    contacts = []
    for f in range(first_own, frames, CYCLE):
        contacts.append(Contact(frame=f, own=True, stroke="forehand"))
        if f + CYCLE // 2 < frames:
            contacts.append(Contact(frame=f + CYCLE // 2, own=False))
    return MotionClip(fps=30.0, root_pos=root, rotations=rotations, contacts=contacts, meta={"name": f"rally{seed}"})


@pytest.fixture(scope="session")
def rally_dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("rallies") / "data"
    write_dataset(root, (rally_clip(s) for s in range(6)), info={"generator": "tests"})
    return root


@pytest.fixture
def make_rally():
    return rally_clip


TINY = ModelConfig(latent_dim=8, encoder_hidden=48, num_experts=2, expert_hidden=48, gate_hidden=16)


def _tiny_config(dataset, out, **kw) -> TrainConfig:
    base = dict(model=TINY, steps=40, batch_size=16, window=4, lr=2e-3, checkpoint_every=20,
                quality_seconds=2.0, progress=False, labelled_fraction=0.5, held_out_fraction=0.2)
    return TrainConfig(dataset=dataset, out=out, **{**base, **kw})


@pytest.fixture(scope="session")
def tiny_config():
    """TrainConfig for a net small enough to train in seconds on the synthetic rallies."""
    return _tiny_config


@pytest.fixture(scope="session")
def trained(rally_dataset, tmp_path_factory):
    """(MotionEmbedding, checkpoint path) of a tiny net trained for 40 steps."""
    out = tmp_path_factory.mktemp("run") / "m" / "mvae.pt"
    return train(_tiny_config(rally_dataset, out)), out
