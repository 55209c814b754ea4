"""The racket: two cylinders of real dimensions, held rigidly by the dominant wrist (palm) body.

Dimensions are a real modern racket's, not the original model's (facts.md: their handle was
0.35 m and their head 0.15 m x 0.0425 m, 0.59 kg in all): 0.686 m long (27 in), a 0.0165 m
handle radius (grip size 3), a round head of the area of a 100 sq in strung face (radius 0.143 m),
a 0.024 m frame beam and 0.30 kg. The handle/head mass split puts the balance point at
`balance_m` from the butt (0.33 m, a typical even balance).

Grip geometry, in the palm (Wrist body) frame of a RIGHT hand at rest (T-pose, palm down):
fingers along +x, thumb +y, palm normal -z. The handle lies in the palm below it, the shaft leaves
the hand toward the thumb at `shaft_angle_deg` from the forearm axis, in the palm plane.
- "eastern" (Federer's forehand): the string face is parallel to the palm, its normal the palm's.
- "semi_western" (Djokovic, Nadal): the head is turned 45 deg about the shaft, closing the face
  (the normal tilts from the palm normal away from the thumb).
A left hand is the exact mirror image (x -> -x) of the right.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Literal

import numpy as np

from tennislab.errors import UserError
from tennislab.humanoid.segments import palm_half_thickness
from tennislab.humanoid.skeleton import JOINT_INDEX, BodyShape, joint_offsets
from tennislab.motion.clip import Handedness
from tennislab.physics.ball import BallParams
from tennislab.physics.racket import RacketHead

if TYPE_CHECKING:  # torch is imported on use: building a model does not need it
    import torch

Grip = Literal["eastern", "semi_western"]
GRIPS: tuple[str, ...] = ("eastern", "semi_western")
_FACE_TURN_DEG = {"eastern": 0.0, "semi_western": 45.0}
MIRROR_X = np.diag([-1.0, 1.0, 1.0])


@dataclasses.dataclass(frozen=True)
class RacketConfig:
    """A racket's dimensions and mass (defaults: a real modern racket; see the module docstring)."""

    mass_kg: float = 0.30
    length_m: float = 0.686
    """butt to tip"""
    handle_radius_m: float = 0.0165
    head_radius_m: float = 0.143
    """radius of the round string face"""
    head_thickness_m: float = 0.024
    balance_m: float = 0.33
    """balance point, measured from the butt"""
    grip_from_butt_m: float = 0.06
    """where the palm centre holds the handle"""
    shaft_angle_deg: float = 45.0
    """angle between the forearm axis and the shaft, toward the thumb, at a neutral wrist"""
    second_grip_m: float = 0.09
    """distance up the handle from the dominant grip to the other hand's (two-handed backhand)"""
    string_restitution: float = 0.9
    """ball-strings restitution against the head's own motion (the paper's 0.9)"""
    apparent_restitution: float = 0.41
    """share of the impact speed a stationary, freely held racket returns at the centre of the
    strings (facts.md: measured 0.41; a hand-held racket behaves like a free one). It sets the
    mass the ball meets there: a head of infinite mass would return 0.9 and send every
    groundstroke about twice as fast as a real racket of the same swing speed."""

    @property
    def handle_length_m(self) -> float:
        """The handle cylinder runs from the butt to the rim of the head."""
        return self.length_m - 2.0 * self.head_radius_m

    def validate(self) -> None:
        if min(self.mass_kg, self.handle_radius_m, self.head_radius_m, self.head_thickness_m) <= 0:
            raise UserError(f"racket mass and sizes must be positive: {self}")
        if self.handle_length_m <= self.grip_from_butt_m + self.second_grip_m:
            raise UserError(f"racket length {self.length_m} m leaves no handle for the grips below a head of radius {self.head_radius_m} m")
        if not self.handle_length_m / 2 < self.balance_m < self.handle_length_m + self.head_radius_m:
            raise UserError(f"racket balance {self.balance_m} m must lie between the handle's centre and the head's centre")

    def contact_head(self, ball: BallParams = BallParams()) -> RacketHead:
        """The head as the ball's contact test sees it: its size, string restitution and the
        effective mass at the centre that reproduces `apparent_restitution` for this ball:
        e_A = (e M - m) / (M + m)  =>  M = m (1 + e_A) / (e - e_A)."""
        e, e_a = self.string_restitution, self.apparent_restitution
        if not 0.0 <= e_a < e:
            raise UserError(f"racket apparent_restitution must be in [0, string_restitution), got {e_a}")
        mass = ball.mass_kg * (1.0 + e_a) / (e - e_a)
        return RacketHead(radius_m=self.head_radius_m, thickness_m=self.head_thickness_m, restitution=e,
                          effective_mass_kg=mass)

    def head_mass_fraction(self) -> float:
        """Share of the mass in the head that puts the centre of mass at the balance point."""
        handle_centre = 0.5 * self.handle_length_m
        head_centre = self.handle_length_m + self.head_radius_m
        return (self.balance_m - handle_centre) / (head_centre - handle_centre)


@dataclasses.dataclass(frozen=True)
class RacketFrame:
    """The racket's placement in the dominant Wrist body's frame (metres, unit vectors).

    The racket frame has its origin at the dominant grip point on the handle axis and axes
    x = shaft (butt to tip), y = in-plane perpendicular (normal x shaft), z = string-face normal.
    """

    grip: np.ndarray
    rotation: np.ndarray
    """(3, 3) columns: the racket frame's x, y, z axes in the wrist frame"""
    head_centre: np.ndarray
    second_grip: np.ndarray
    """where the other hand holds the handle in a two-handed backhand"""

    @property
    def shaft(self) -> np.ndarray:
        return self.rotation[:, 0]

    @property
    def normal(self) -> np.ndarray:
        return self.rotation[:, 2]

    def head_centre_in_racket(self) -> np.ndarray:
        """The head centre in the racket frame (it lies on the shaft axis)."""
        return self.rotation.T @ (self.head_centre - self.grip)


def dominant_wrist(handedness: Handedness) -> int:
    """Skeleton index of the Wrist (palm) body that holds the racket."""
    return JOINT_INDEX["R_Wrist" if handedness == "right" else "L_Wrist"]


def racket_frame_in_wrist(
    racket: RacketConfig, handedness: Handedness, grip: Grip, shape: BodyShape = BodyShape()
) -> RacketFrame:
    """Where the racket sits in the dominant wrist frame for this hand, grip and body shape."""
    if handedness not in ("right", "left"):
        raise UserError(f"handedness must be 'right' or 'left', got {handedness!r}")
    if grip not in GRIPS:
        raise UserError(f"grip must be one of {GRIPS}, got {grip!r}")
    racket.validate()
    palm_length = abs(joint_offsets(shape)[JOINT_INDEX["R_Hand"], 0])
    grip_point = np.array([0.6 * palm_length, 0.0, -(palm_half_thickness(shape) + racket.handle_radius_m)])
    alpha = np.radians(racket.shaft_angle_deg)
    shaft = np.array([np.cos(alpha), np.sin(alpha), 0.0])
    palm_normal = np.array([0.0, 0.0, -1.0])
    turn = np.radians(_FACE_TURN_DEG[grip])
    # Rotating the normal about the shaft toward palm_normal x shaft (away from the thumb) closes the face.
    normal = np.cos(turn) * palm_normal + np.sin(turn) * np.cross(palm_normal, shaft)
    rotation = np.stack([shaft, np.cross(normal, shaft), normal], axis=1)
    head_centre = grip_point + shaft * (racket.handle_length_m - racket.grip_from_butt_m + racket.head_radius_m)
    second = grip_point + shaft * racket.second_grip_m
    if handedness == "left":
        # Mirror the placement; the frame keeps right-handed axes by flipping its y axis.
        grip_point, head_centre, second = MIRROR_X @ grip_point, MIRROR_X @ head_centre, MIRROR_X @ second
        rotation = MIRROR_X @ rotation @ np.diag([1.0, -1.0, 1.0])
    return RacketFrame(grip=grip_point, rotation=rotation, head_centre=head_centre, second_grip=second)


def racket_head_in_wrist(
    racket: RacketConfig, handedness: Handedness, grip: Grip, shape: BodyShape = BodyShape()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(head centre, face normal, in-plane axis along the shaft), each (3,), in the dominant
    Wrist body's frame. World values: p_wrist + R_wrist @ centre, R_wrist @ normal, R_wrist @ axis."""
    frame = racket_frame_in_wrist(racket, handedness, grip, shape)
    return frame.head_centre, frame.normal, frame.shaft


@dataclasses.dataclass(frozen=True)
class WristHead:
    """The racket head seen from its dominant wrist body, fixed once: batched forward kinematics
    output then gives the head in the world without rebuilding the grip (the hot paths call it
    every control step)."""

    wrist: int
    in_wrist: "torch.Tensor"
    """(3, 3) float64 rows: head centre, face normal, shaft axis in the wrist's frame (cast to the
    poses' dtype on use, so float64 callers keep full precision)"""

    @classmethod
    def of(cls, racket: RacketConfig, handedness: Handedness, grip: Grip, shape: BodyShape = BodyShape()) -> "WristHead":
        import torch

        vectors = np.stack(racket_head_in_wrist(racket, handedness, grip, shape))
        return cls(dominant_wrist(handedness), torch.as_tensor(vectors, dtype=torch.float64))

    def world(self, positions: "torch.Tensor", world_rotations: "torch.Tensor") -> tuple["torch.Tensor", "torch.Tensor", "torch.Tensor"]:
        """Head centre, face normal and shaft axis (...,3) from positions (...,24,3) and world
        rotations (...,24,4)."""
        from tennislab.kinematics.rotations import quat_apply

        q = world_rotations[..., self.wrist, None, :]
        centre, normal, axis = quat_apply(q, self.in_wrist.to(positions)).unbind(-2)
        return positions[..., self.wrist, :] + centre, normal, axis


def racket_head_world(
    positions: "torch.Tensor",
    world_rotations: "torch.Tensor",
    racket: RacketConfig,
    handedness: Handedness,
    grip: Grip,
    shape: BodyShape = BodyShape(),
) -> tuple["torch.Tensor", "torch.Tensor", "torch.Tensor"]:
    """Head centre, face normal and shaft axis (...,3) in the world, from batched forward
    kinematics output (positions (...,24,3), world_rotations (...,24,4))."""
    return WristHead.of(racket, handedness, grip, shape).world(positions, world_rotations)
