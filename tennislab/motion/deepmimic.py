"""Import the DeepMimic humanoid mocap clips that ship inside the pybullet wheel.

pybullet_data/data/motions/humanoid3d_*.txt holds JSON {"Loop": "wrap"|"none", "Frames": [...]};
each frame is: duration (s), root position (3), root quaternion (w, x, y, z), then per joint
chest, neck, right hip, right knee, right ankle, right shoulder, right elbow, left hip, left knee,
left ankle, left shoulder, left elbow: a (w, x, y, z) quaternion for the spherical joints and one
angle for the revolute knees and elbows (about the joint's URDF axis). The skeleton is read from
pybullet_data/humanoid/humanoid.urdf, loaded by DeepMimic at globalScaling 0.25; its frame is
y up, facing +x, with +z to the character's right. Files are read from the installed package at
run time and never copied.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import torch

from tennislab.errors import UserError
from tennislab.humanoid.skeleton import BodyShape
from tennislab.kinematics.rotations import axis_angle_to_quat
from tennislab.motion.clip import MotionClip
from tennislab.motion.retarget import DEFAULT_START_XY, SourceSkeleton, resample, retarget

URDF_SCALE = 0.25
FRAME_JOINTS = (
    "chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder", "right_elbow",
    "left_hip", "left_knee", "left_ankle", "left_shoulder", "left_elbow",
)
REVOLUTE = {"right_knee", "right_elbow", "left_knee", "left_elbow"}
FRAME_WIDTH = 1 + 3 + 4 + sum(1 if j in REVOLUTE else 4 for j in FRAME_JOINTS)
# Vectors in DeepMimic's axes -> ours: our x (right) = their z, our y (forward) = their x, our z (up) = their y.
TO_OUR_AXES = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
JOINT_MAP = {
    "Pelvis": "root", "Chest": "chest", "Neck": "neck",
    "R_Hip": "right_hip", "R_Knee": "right_knee", "R_Ankle": "right_ankle",
    "R_Shoulder": "right_shoulder", "R_Elbow": "right_elbow", "R_Wrist": "right_wrist",
    "L_Hip": "left_hip", "L_Knee": "left_knee", "L_Ankle": "left_ankle",
    "L_Shoulder": "left_shoulder", "L_Elbow": "left_elbow", "L_Wrist": "left_wrist",
}
SPINE_CHAINS = (("Torso", "Spine", "Chest"),)


def motions_dir() -> Path:
    """pybullet_data/data/motions of the installed pybullet, or a UserError saying how to get it."""
    try:
        import pybullet_data
    except ImportError:
        raise UserError("DeepMimic clips come with pybullet: pip install 'tennislab[mocap]' (or pip install pybullet)") from None
    return Path(pybullet_data.getDataPath()) / "data" / "motions"


def humanoid_urdf() -> Path:
    """The DeepMimic humanoid's URDF inside the installed pybullet_data."""
    return motions_dir().parent.parent / "humanoid" / "humanoid.urdf"


def available_motions() -> list[str]:
    """Names of the humanoid clips, e.g. 'walk', 'run', 'backflip'."""
    return sorted(p.stem.removeprefix("humanoid3d_") for p in motions_dir().glob("humanoid3d_*.txt"))


def _to_our_axes_quat(q: np.ndarray) -> np.ndarray:
    """Re-express (..., 4) rotations given in DeepMimic's axes in ours."""
    return np.concatenate([q[..., :1], q[..., 1:] @ TO_OUR_AXES.T], axis=-1)


def load_skeleton(urdf: Path) -> tuple[SourceSkeleton, dict[str, np.ndarray]]:
    """The DeepMimic tree from its URDF in our axes and metres, and the revolute joints' axes (ours)."""
    try:
        # The shipped file ends in a stray NUL byte, which XML parsers refuse.
        robot = ElementTree.fromstring(urdf.read_bytes().replace(b"\x00", b""))
    except (OSError, ElementTree.ParseError) as err:
        raise UserError(f"cannot read the DeepMimic humanoid {urdf} ({err})") from None
    names, parents, offsets, axes = ["root"], [-1], [np.zeros(3)], {}
    for joint in robot.iter("joint"):
        name = joint.get("name")
        if name == "root":
            continue
        parent = joint.find("parent").get("link")
        xyz = np.array([float(v) for v in joint.find("origin").get("xyz").split()])
        names.append(name)
        parents.append(names.index(parent))
        offsets.append(TO_OUR_AXES @ xyz * URDF_SCALE)
        if joint.get("type") == "revolute":
            axes[name] = TO_OUR_AXES @ np.array([float(v) for v in joint.find("axis").get("xyz").split()])
    missing = [j for j in FRAME_JOINTS if j not in names]
    if missing:
        raise UserError(f"{urdf} lacks the DeepMimic joints {missing}")
    return SourceSkeleton(tuple(names), tuple(parents), np.array(offsets)), axes


def _parse_frames(path: Path) -> tuple[np.ndarray, bool]:
    try:
        data = json.loads(path.read_text())
        frames = np.asarray(data["Frames"], dtype=np.float64)
    except (OSError, KeyError, TypeError, ValueError) as err:
        raise UserError(f"{path} is not a DeepMimic motion file ({err})") from None
    if frames.ndim != 2 or frames.shape[1] != FRAME_WIDTH or len(frames) < 2:
        raise UserError(f"{path}: expected at least 2 frames of {FRAME_WIDTH} values, got {frames.shape}")
    if not np.isfinite(frames).all():
        raise UserError(f"{path} holds non-finite values")
    return frames, data.get("Loop") == "wrap"


def _poses(frames: np.ndarray, skeleton: SourceSkeleton, axes: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Root positions (K, 3) and local rotations (K, J, 4) of the keyframes, in our axes."""
    k = len(frames)
    rotations = np.zeros((k, len(skeleton.names), 4))
    rotations[..., 0] = 1.0
    rotations[:, 0] = _to_our_axes_quat(frames[:, 4:8])
    col = 8
    for name in FRAME_JOINTS:
        j = skeleton.index(name)
        if name in REVOLUTE:
            angle = torch.as_tensor(frames[:, col : col + 1] * axes[name])
            rotations[:, j] = axis_angle_to_quat(angle).numpy()
            col += 1
        else:
            rotations[:, j] = _to_our_axes_quat(frames[:, col : col + 4])
            col += 4
    # Some shipped files (kick) hold quaternions far from unit length; DeepMimic normalises them.
    rotations /= np.linalg.norm(rotations, axis=-1, keepdims=True)
    return frames[:, 1:4] @ TO_OUR_AXES.T, rotations


def _repeat_cycles(root: np.ndarray, rotations: np.ndarray, cycles: int) -> tuple[np.ndarray, np.ndarray]:
    """Repeat a wrapping clip (its last keyframe is its first one, moved): as DeepMimic does, each
    cycle is the first one shifted by the horizontal travel of a cycle."""
    travel = (root[-1] - root[0]) * np.array([1.0, 1.0, 0.0])
    shifted = [root[1:] + k * travel for k in range(1, cycles)]
    return np.concatenate([root, *shifted]), np.concatenate([rotations] + [rotations[1:]] * (cycles - 1))


def clip_loops(path: str | Path) -> bool:
    """Whether a DeepMimic clip is a cycle that can be repeated (its Loop is "wrap")."""
    return _parse_frames(Path(path))[1]


def load_deepmimic(
    path: str | Path,
    fps: float = 30.0,
    cycles: int = 1,
    shape: BodyShape = BodyShape(),
    start_xy: tuple[float, float] = DEFAULT_START_XY,
) -> MotionClip:
    """A DeepMimic clip retargeted onto our skeleton of `shape`, resampled to `fps`, grounded,
    starting at `start_xy` on the court (facing the net, as DeepMimic's clips start facing +x).

    A wrapping clip (walk, run, ...) can be repeated `cycles` times into one continuous clip.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"DeepMimic motion not found: {path}")
    if fps <= 0 or cycles < 1:
        raise UserError(f"fps must be positive and cycles at least 1, got fps={fps}, cycles={cycles}")
    skeleton, axes = load_skeleton(humanoid_urdf())
    frames, wraps = _parse_frames(path)
    durations = frames[:-1, 0]
    if (durations <= 0).any():
        raise UserError(f"{path} has keyframes with non-positive durations")
    root, rotations = _poses(frames, skeleton, axes)
    if cycles > 1:
        if not wraps:
            raise UserError(f"{path.name} does not loop (Loop is not 'wrap'); use cycles=1")
        root, rotations = _repeat_cycles(root, rotations, cycles)
        durations = np.tile(durations, cycles)
    times = np.concatenate([[0.0], np.cumsum(durations)])
    root, rotations = resample(times, root, rotations, fps)
    name = path.stem.removeprefix("humanoid3d_")
    return retarget(
        skeleton, root, rotations, JOINT_MAP, fps, shape, SPINE_CHAINS, start_xy,
        source="mocap", player=f"deepmimic-{name}",
        meta={"name": name, "origin": f"pybullet_data/data/motions/{path.name}", "cycles": cycles},
    )
