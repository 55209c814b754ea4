"""The character's skeleton: SMPL's 24-joint tree, with offsets from a few body-shape parameters.

This module is the single source of truth for joint names, the tree, and the rest pose, shared by
the MuJoCo builder, batched kinematics, motion files, video fitting and the motion VAE.

Conventions (every stage relies on them):
- Rest pose (all rotations identity) is a T-pose standing upright, facing +y, z up, the
  character's right hand toward +x. With identity root orientation the near player (y < 0)
  faces the net.
- `offsets[j]` is joint j's position in its parent's frame in the rest pose (the pelvis's entry is
  zero: the root position *is* the pelvis joint).
- A motion gives the root position and, per joint, a local rotation relative to its parent
  (joint 0: the pelvis's orientation in the court frame). Then
  R_world[j] = R_world[parent] @ R_local[j] and p_world[j] = p_world[parent] + R_world[parent] @ offsets[j].
- Quaternions are (w, x, y, z), as in MuJoCo.
- Each non-root joint is three hinges about the body's x, y, z axes, applied in that order
  (intrinsic), so R_local = Rx(a) @ Ry(b) @ Rz(c).
"""

from __future__ import annotations

import dataclasses

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "Pelvis", "L_Hip", "R_Hip", "Torso", "L_Knee", "R_Knee", "Spine", "L_Ankle", "R_Ankle",
    "Chest", "L_Toe", "R_Toe", "Neck", "L_Thorax", "R_Thorax", "Head", "L_Shoulder",
    "R_Shoulder", "L_Elbow", "R_Elbow", "L_Wrist", "R_Wrist", "L_Hand", "R_Hand",
)
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
NUM_JOINTS = len(JOINT_NAMES)
JOINT_INDEX = {name: i for i, name in enumerate(JOINT_NAMES)}

# Joint j <-> its mirror image across the sagittal (x = 0) plane.
MIRROR: tuple[int, ...] = tuple(
    JOINT_INDEX[n.replace("L_", "#").replace("R_", "L_").replace("#", "R_")] for n in JOINT_NAMES
)

FOOT_JOINTS = (JOINT_INDEX["L_Ankle"], JOINT_INDEX["R_Ankle"], JOINT_INDEX["L_Toe"], JOINT_INDEX["R_Toe"])

# Rest-pose offsets (metres, parent frame) of a 1.75 m reference body, scaled by BodyShape.
# Proportions follow the SMPL neutral template's joint regressor output, re-expressed in our frame.
_REFERENCE_HEIGHT = 1.75
_REFERENCE_OFFSETS = {
    "Pelvis": (0.0, 0.0, 0.0),
    "L_Hip": (-0.088, 0.0, -0.082), "R_Hip": (0.088, 0.0, -0.082),
    "Torso": (0.0, -0.025, 0.110),
    "L_Knee": (-0.010, 0.005, -0.380), "R_Knee": (0.010, 0.005, -0.380),
    "Spine": (0.0, 0.010, 0.135),
    "L_Ankle": (0.0, -0.040, -0.400), "R_Ankle": (0.0, -0.040, -0.400),
    "Chest": (0.0, 0.005, 0.055),
    "L_Toe": (-0.005, 0.125, -0.060), "R_Toe": (0.005, 0.125, -0.060),
    "Neck": (0.0, -0.025, 0.215),
    "L_Thorax": (-0.080, -0.010, 0.120), "R_Thorax": (0.080, -0.010, 0.120),
    "Head": (0.0, 0.050, 0.090),
    "L_Shoulder": (-0.120, -0.010, 0.030), "R_Shoulder": (0.120, -0.010, 0.030),
    "L_Elbow": (-0.260, 0.0, 0.0), "R_Elbow": (0.260, 0.0, 0.0),
    "L_Wrist": (-0.250, 0.0, 0.0), "R_Wrist": (0.250, 0.0, 0.0),
    "L_Hand": (-0.085, 0.0, 0.0), "R_Hand": (0.085, 0.0, 0.0),
}
# Height of the ankle joint above the sole, and of the crown above the head joint, at 1.75 m.
_REFERENCE_ANKLE_HEIGHT = 0.075
_REFERENCE_CROWN_ABOVE_HEAD = 0.145

_LEG = {"L_Knee", "R_Knee", "L_Ankle", "R_Ankle"}
_ARM = {"L_Elbow", "R_Elbow", "L_Wrist", "R_Wrist", "L_Hand", "R_Hand"}
_TORSO = {"Torso", "Spine", "Chest", "Neck"}


@dataclasses.dataclass(frozen=True)
class BodyShape:
    """A few body-shape parameters in place of SMPL's betas. Default: an adult male of 1.85 m."""

    height_m: float = 1.85
    """standing height, sole to crown, in the rest pose"""
    mass_kg: float = 80.0
    """total body mass (racket excluded); geom densities are scaled to reach it"""
    leg_scale: float = 1.0
    """thigh and shank length relative to the reference proportions"""
    arm_scale: float = 1.0
    """upper arm, forearm and hand length relative to the reference proportions"""
    torso_scale: float = 1.0
    """pelvis-to-neck length relative to the reference proportions"""
    shoulder_width_scale: float = 1.0
    hip_width_scale: float = 1.0
    girth_scale: float = 1.0
    """limb and trunk thickness relative to the reference"""

    def as_array(self) -> np.ndarray:
        """The shape as a fixed-order vector (stored in motion files, fed to policies)."""
        return np.array([getattr(self, f.name) for f in dataclasses.fields(self)], dtype=np.float64)

    @classmethod
    def from_array(cls, values: np.ndarray) -> "BodyShape":
        names = [f.name for f in dataclasses.fields(cls)]
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.shape[0] != len(names):
            raise ValueError(f"body shape needs {len(names)} values ({', '.join(names)}), got {values.shape[0]}")
        return cls(**{n: float(v) for n, v in zip(names, values)})


def _unscaled_offsets(shape: BodyShape) -> np.ndarray:
    out = np.zeros((NUM_JOINTS, 3))
    for i, name in enumerate(JOINT_NAMES):
        off = np.array(_REFERENCE_OFFSETS[name], dtype=np.float64)
        if name in _LEG:
            off *= shape.leg_scale
        elif name in _ARM:
            off *= shape.arm_scale
        elif name in _TORSO:
            off *= shape.torso_scale
        elif name in ("L_Hip", "R_Hip"):
            off[0] *= shape.hip_width_scale
        elif name in ("L_Thorax", "R_Thorax", "L_Shoulder", "R_Shoulder"):
            off[0] *= shape.shoulder_width_scale
        out[i] = off
    return out


def _rest_height(offsets: np.ndarray, scale: float) -> float:
    """Sole-to-crown height of the rest pose for unscaled `offsets` scaled by `scale`."""
    pos = rest_positions_from_offsets(offsets)
    ankle = pos[JOINT_INDEX["L_Ankle"], 2]
    head = pos[JOINT_INDEX["Head"], 2]
    return scale * (head - ankle + _REFERENCE_ANKLE_HEIGHT + _REFERENCE_CROWN_ABOVE_HEAD)


def body_scale(shape: BodyShape) -> float:
    """Uniform scale that makes the rest pose exactly `shape.height_m` tall."""
    return shape.height_m / _rest_height(_unscaled_offsets(shape), 1.0)


def joint_offsets(shape: BodyShape = BodyShape()) -> np.ndarray:
    """Rest-pose offsets (24, 3) of each joint in its parent's frame, in metres."""
    return _unscaled_offsets(shape) * body_scale(shape)


def ankle_height(shape: BodyShape = BodyShape()) -> float:
    """Height of the ankle joints above the soles in the rest pose."""
    return _REFERENCE_ANKLE_HEIGHT * body_scale(shape)


def rest_positions_from_offsets(offsets: np.ndarray) -> np.ndarray:
    """World positions (24, 3) of the rest pose with the pelvis at the origin."""
    pos = np.zeros((NUM_JOINTS, 3))
    for j in range(1, NUM_JOINTS):
        pos[j] = pos[PARENTS[j]] + offsets[j]
    return pos


def rest_positions(shape: BodyShape = BodyShape()) -> np.ndarray:
    """World positions (24, 3) of the rest pose standing on z = 0 (soles on the ground)."""
    pos = rest_positions_from_offsets(joint_offsets(shape))
    pos[:, 2] += ankle_height(shape) - pos[JOINT_INDEX["L_Ankle"], 2]
    return pos
