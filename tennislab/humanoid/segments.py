"""The collision and mass primitives (capsules, boxes, a sphere) of each body, from a BodyShape.

Each body spans from its joint toward its children, as SMPL's segments do; lengths come from the
skeleton's offsets, thicknesses from reference radii (1.75 m body) scaled by the body scale and
`shape.girth_scale`. Everything is expressed in the body's own frame, which in the rest pose is
aligned with the world (x right, y forward, z up), so primitives are axis-aligned and the
left side is the exact mirror image of the right.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from tennislab.humanoid.skeleton import JOINT_INDEX, BodyShape, ankle_height, body_scale, joint_offsets

Kind = Literal["capsule", "box", "sphere"]
# Body geoms touch the ground and any geom with conaffinity 1, never each other (self-collision off).
BODY_CONTYPE = 1
BODY_CONAFFINITY = 0

# Reference thicknesses (metres, 1.75 m body, girth 1).
_LIMB_RADIUS = {
    "Hip": 0.070, "Knee": 0.050, "Neck": 0.050, "Thorax": 0.050, "Shoulder": 0.045, "Elbow": 0.037,
}
_PELVIS_RADIUS = 0.090
# (half-width along x, radius) of the three lateral trunk capsules
_TRUNK = {"Torso": (0.060, 0.095), "Spine": (0.070, 0.100), "Chest": (0.085, 0.110)}
_HEAD_RADIUS = 0.100
_FOOT_HALF_WIDTH = 0.045
_HEEL_BEHIND_ANKLE = 0.060
_TOE_LENGTH = 0.050
_TOE_HEIGHT = 0.030
_FOOT_HEIGHT_OF_ANKLE = 0.75
"""the foot box rises from the sole to this fraction of the ankle height"""
_PALM_HALF_WIDTH = 0.042
_PALM_HALF_THICKNESS = 0.015
_FINGERS_LENGTH = 0.080
_FINGERS_HALF_THICKNESS = 0.011


@dataclasses.dataclass(frozen=True)
class Primitive:
    """One geom in its body's frame. Capsule: `size` = (radius,) between `start` and `end`;
    box: `size` = half extents about `start`; sphere: `size` = (radius,) at `start`."""

    joint: int
    kind: Kind
    size: tuple[float, ...]
    start: tuple[float, float, float]
    end: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def volume(self) -> float:
        """Volume in m^3, as MuJoCo computes it for mass from density."""
        if self.kind == "capsule":
            r = self.size[0]
            length = float(np.linalg.norm(np.subtract(self.end, self.start)))
            return np.pi * r * r * length + 4.0 / 3.0 * np.pi * r**3
        if self.kind == "box":
            return 8.0 * float(np.prod(self.size))
        return 4.0 / 3.0 * np.pi * self.size[0] ** 3


def _t(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def palm_half_thickness(shape: BodyShape) -> float:
    """Half thickness of the palm box (the Wrist bodies); the racket handle rests below it."""
    return _PALM_HALF_THICKNESS * body_scale(shape) * shape.girth_scale


def body_primitives(shape: BodyShape = BodyShape()) -> list[Primitive]:
    """All primitives of the body (racket excluded), in skeleton joint order."""
    off = joint_offsets(shape)
    scale = body_scale(shape)
    girth = scale * shape.girth_scale
    sole = ankle_height(shape)
    prims: list[Primitive] = []
    zero = (0.0, 0.0, 0.0)

    def child(name: str) -> np.ndarray:
        return off[JOINT_INDEX[name]]

    hip = child("R_Hip")
    prims.append(Primitive(0, "capsule", (_PELVIS_RADIUS * girth,), _t([-0.8 * hip[0], 0, 0.5 * hip[2]]), _t([0.8 * hip[0], 0, 0.5 * hip[2]])))
    for name, nxt in (("Torso", "Spine"), ("Spine", "Chest"), ("Chest", "Neck")):
        half, radius = _TRUNK[name]
        mid = 0.5 * child(nxt)
        prims.append(Primitive(JOINT_INDEX[name], "capsule", (radius * girth,), _t(mid - [half * girth, 0, 0]), _t(mid + [half * girth, 0, 0])))
    prims.append(Primitive(JOINT_INDEX["Neck"], "capsule", (_LIMB_RADIUS["Neck"] * girth,), zero, _t(child("Head"))))
    head = JOINT_INDEX["Head"]
    prims.append(Primitive(head, "sphere", (_HEAD_RADIUS * girth,), (0.0, 0.0, 0.045 * scale)))
    limb_child = {"Hip": "Knee", "Knee": "Ankle", "Thorax": "Shoulder", "Shoulder": "Elbow", "Elbow": "Wrist"}
    for side in ("L_", "R_"):
        for part, nxt in limb_child.items():
            prims.append(Primitive(JOINT_INDEX[side + part], "capsule", (_LIMB_RADIUS[part] * girth,), zero, _t(child(side + nxt))))
        # Foot: from the heel to the toe joint, sole on the ground in the rest pose.
        toe = child(side + "Toe")
        y0, y1 = -_HEEL_BEHIND_ANKLE * scale, toe[1]
        z0, z1 = -sole, -(1.0 - _FOOT_HEIGHT_OF_ANKLE) * sole
        prims.append(Primitive(JOINT_INDEX[side + "Ankle"], "box", (_FOOT_HALF_WIDTH * girth, 0.5 * (y1 - y0), 0.5 * (z1 - z0)), (0.5 * toe[0], 0.5 * (y0 + y1), 0.5 * (z0 + z1))))
        toe_sole = -(sole + toe[2])  # the ground in the toe's frame
        toe_half_height = 0.5 * _TOE_HEIGHT * scale
        prims.append(Primitive(JOINT_INDEX[side + "Toe"], "box", (_FOOT_HALF_WIDTH * girth, 0.5 * _TOE_LENGTH * scale, toe_half_height), (0.0, 0.5 * _TOE_LENGTH * scale, toe_sole + toe_half_height)))
        # Palm (Wrist body) to the Hand joint, then the fingers (Hand body).
        hand = child(side + "Hand")
        prims.append(Primitive(JOINT_INDEX[side + "Wrist"], "box", (0.5 * abs(hand[0]), _PALM_HALF_WIDTH * girth, palm_half_thickness(shape)), _t(0.5 * hand)))
        fingers = _FINGERS_LENGTH * scale * shape.arm_scale * np.sign(hand[0])
        prims.append(Primitive(JOINT_INDEX[side + "Hand"], "box", (0.5 * abs(fingers), _PALM_HALF_WIDTH * girth, _FINGERS_HALF_THICKNESS * girth), (0.5 * fingers, 0.0, 0.0)))
    return prims
