"""Small reference motions built in code: a standing player swaying its arms (physically easy)."""

import numpy as np
import pytest
import torch

from tennislab.humanoid.builder import HumanoidConfig
from tennislab.humanoid.skeleton import JOINT_INDEX, BodyShape
from tennislab.kinematics.fk import joint_angles_to_rotations
from tennislab.motion.clip import MotionClip
from tennislab.sim.world import build_world


def standing_clip(frames: int = 40, sway_rad: float = 0.3, name: str = "sway", **extra) -> MotionClip:
    """The model's standing pose with both shoulders swinging slowly (one cycle per 2 s)."""
    model, (layout,) = build_world([HumanoidConfig()])
    root_pos, root_quat, _ = layout.get_pose(model.qpos0)
    angles = np.zeros((frames, 23, 3))
    phase = np.sin(np.linspace(0.0, np.pi * frames / 30.0, frames))
    for joint in ("L_Shoulder", "R_Shoulder"):
        angles[:, JOINT_INDEX[joint] - 1, 0] = sway_rad * phase
    rotations = joint_angles_to_rotations(torch.as_tensor(np.tile(root_quat, (frames, 1))), torch.as_tensor(angles)).numpy()
    return MotionClip(
        fps=30.0, root_pos=np.tile(root_pos, (frames, 1)), rotations=rotations, shape=BodyShape(),
        source="mocap", meta={"name": name}, **extra,
    )


@pytest.fixture(scope="session")
def make_clip():
    return standing_clip


@pytest.fixture(scope="session")
def sway_clips() -> list[MotionClip]:
    return [standing_clip(40, 0.3, "sway_a"), standing_clip(25, -0.2, "sway_b")]
