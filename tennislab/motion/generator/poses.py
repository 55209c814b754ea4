"""Key poses of tennis strokes and a batched solver that bends them to hit a given ball.

A key pose is a full set of upper-body hinge angles (pelvis orientation, trunk, both arms) at one
instant of a stroke: the ready stance, the end of the backswing, contact, the follow-through.
Templates below give each key's nominal angles for a right-handed player (left-handed clips are
mirrored afterwards). The solver (`solve_key_poses`) then moves every key of a batch at once,
through torch forward kinematics, so that
- at contact the racket head centre sits on the ball and the face points where the shot goes;
- the free hand holds the racket where it should (the throat in the ready stance and the
  one-handed backswing, the handle above the dominant hand in two-handed backhands);
- angles stay near the template and inside joint ranges.

Angles are in the skeleton's convention: per joint R = Rx(a) Ry(b) Rz(c). For the non-dominant
(left) arm the templates are written as for a right arm and mirrored (b, c -> -b, -c), so "arm
forward" and "arm down" read the same for both arms.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from tennislab.humanoid.racket import RacketConfig, racket_frame_in_wrist
from tennislab.humanoid.skeleton import JOINT_INDEX, NUM_JOINTS, BodyShape
from tennislab.kinematics.fk import forward_kinematics
from tennislab.kinematics.rotations import axis_angle_to_quat, euler_xyz_to_quat, quat_apply, quat_multiply

# Joints whose angles key poses set (the legs come from foot placement, see footwork.py).
FREE_ARM = ("L_Shoulder", "L_Elbow", "L_Wrist")
SOLVED_JOINTS = ("Pelvis", "Torso", "Spine", "Chest", "R_Shoulder", "R_Elbow", "R_Wrist", "L_Shoulder", "L_Elbow", "L_Wrist")
_LEFT_ARM = FREE_ARM

# Hinge ranges (degrees, right-arm convention) the solver keeps to: a plausible human range.
RANGES_DEG: dict[str, tuple[tuple[float, float], ...]] = {
    "Torso": ((-25, 20), (-20, 20), (-35, 35)),
    "Spine": ((-20, 20), (-15, 15), (-35, 35)),
    "Chest": ((-15, 20), (-15, 15), (-30, 30)),
    "R_Shoulder": ((-100, 100), (-110, 100), (-70, 150)),
    "R_Elbow": ((-90, 90), (-15, 15), (0, 145)),
    "R_Wrist": ((-40, 40), (-75, 75), (-30, 25)),
}
for _arm in ("Shoulder", "Elbow", "Wrist"):
    RANGES_DEG[f"L_{_arm}"] = RANGES_DEG[f"R_{_arm}"]


@dataclasses.dataclass(frozen=True)
class KeyTemplate:
    """Nominal upper-body pose; angles in degrees, arms in right-arm convention."""

    pelvis: tuple[float, float, float]
    """(yaw, forward lean, roll) in degrees; yaw > 0 turns the body to its left"""
    joints: dict[str, tuple[float, float, float]]
    free_hand: str | None = None
    """'throat' or 'handle': where the free hand holds the racket in this key, if it does"""


def _trunk(twist: float, lean: float = -8.0, side: float = 0.0) -> dict[str, tuple[float, float, float]]:
    """Spread a trunk twist/lean/side bend over the three spine joints (Torso 40%, Spine 35%, Chest 25%)."""
    return {name: (lean * w, side * w, twist * w) for name, w in (("Torso", 0.4), ("Spine", 0.35), ("Chest", 0.25))}


def _pose(pelvis, twist, lean, dom, free, side=0.0, head=(0.0, 0.0, 0.0), free_hand=None) -> KeyTemplate:
    dom_s, dom_e, dom_w = dom
    free_s, free_e, free_w = free
    joints = {
        **_trunk(twist, lean, side),
        "Neck": (head[0] * 0.5, head[1] * 0.5, head[2] * 0.5),
        "Head": (head[0] * 0.5, head[1] * 0.5, head[2] * 0.5),
        "R_Shoulder": dom_s, "R_Elbow": dom_e, "R_Wrist": dom_w,
        "L_Shoulder": free_s, "L_Elbow": free_e, "L_Wrist": free_w,
    }
    return KeyTemplate(pelvis=pelvis, joints=joints, free_hand=free_hand)


# Arms as (shoulder, elbow, wrist) triples of hinge angles (degrees, right-arm convention).
_READY_DOM = ((-20.0, 55.0, 35.0), (0.0, 0.0, 85.0), (0.0, -20.0, 0.0))
_READY_FREE = ((20.0, 60.0, 40.0), (0.0, 0.0, 95.0), (0.0, 0.0, 0.0))

TEMPLATES: dict[str, KeyTemplate] = {
    "ready": _pose((0, 12, 0), 0, -10, _READY_DOM, _READY_FREE, head=(8, 0, 0), free_hand="throat"),
    # Forehand: unit turn to the right, racket back, free arm pointing at the ball.
    "forehand_back": _pose((-40, 10, 0), -60, -8, ((-40, 25, -35), (0, 0, 45), (0, -55, 0)), ((0, 15, 75), (0, 0, 20), (0, 0, 0)), head=(5, 0, 40)),
    "forehand_contact": _pose((5, 12, 0), 10, -10, ((-30, 45, 45), (0, 0, 25), (0, -45, 0)), ((0, 45, 45), (0, 0, 90), (0, 0, 0)), head=(10, 0, -10)),
    "forehand_follow": _pose((35, 8, 0), 65, -8, ((10, -25, 120), (0, 0, 110), (0, 0, 0)), ((0, 75, 0), (0, 0, 60), (0, 0, 0)), head=(5, 0, -40)),
    # One-handed backhand: big shoulder turn (~120 deg), free hand on the throat until the swing.
    "backhand1_back": _pose((65, 10, 0), 55, -10, ((0, 45, 110), (0, 0, 40), (0, 10, 0)), ((20, 60, 60), (0, 0, 95), (0, 0, 0)), head=(5, 0, -60), free_hand="throat"),
    "backhand1_contact": _pose((40, 12, 0), 0, -10, ((0, 30, 60), (0, 0, 5), (0, 15, 0)), ((0, 40, -50), (0, 0, 10), (0, 0, 0)), head=(10, 0, -35)),
    "backhand1_follow": _pose((15, 8, 0), -25, -5, ((0, -55, 15), (0, 0, 10), (0, 10, 0)), ((0, 30, -70), (0, 0, 10), (0, 0, 0)), head=(0, 0, -20)),
    # Two-handed backhand: smaller turn (~85 deg), both hands on the handle throughout.
    "backhand2_back": _pose((55, 10, 0), 30, -10, ((0, 50, 100), (0, 0, 50), (0, 10, 0)), ((0, 55, 20), (0, 0, 60), (0, 0, 0)), head=(5, 0, -45), free_hand="handle"),
    "backhand2_contact": _pose((20, 12, 0), -5, -10, ((0, 40, 55), (0, 0, 20), (0, 10, 0)), ((0, 45, 30), (0, 0, 40), (0, 0, 0)), head=(10, 0, -25), free_hand="handle"),
    "backhand2_follow": _pose((-35, 8, 0), -55, -5, ((0, -30, -10), (0, 0, 90), (0, 0, 0)), ((0, -10, 80), (0, 0, 100), (0, 0, 0)), head=(0, 0, -10), free_hand="handle"),
    # Slice: racket high behind the non-dominant shoulder, open face, forward and down through contact.
    "slice_back": _pose((65, 10, 0), 45, -8, ((20, 10, 115), (0, 0, 80), (0, 0, 0)), ((20, 60, 60), (0, 0, 95), (0, 0, 0)), head=(5, 0, -55), free_hand="throat"),
    "slice_contact": _pose((40, 14, 0), 5, -12, ((30, 35, 70), (0, 0, 25), (0, 0, 0)), ((0, 40, -50), (0, 0, 10), (0, 0, 0)), head=(10, 0, -35)),
    "slice_follow": _pose((25, 10, 0), -10, -8, ((40, 0, 20), (0, 0, 15), (0, 0, 0)), ((0, 30, -60), (0, 0, 10), (0, 0, 0)), head=(5, 0, -20)),
    # Serve (side-on, facing +x at the start): trophy, racket drop, contact overhead, follow across.
    "serve_stance": _pose((-80, 5, 0), 0, -5, _READY_DOM, _READY_FREE, head=(5, 0, 50), free_hand="throat"),
    "serve_trophy": _pose((-95, -5, 0), -20, 15, ((80, 0, -25), (0, 0, 100), (0, -30, 0)), ((0, -95, 10), (0, 0, 0), (0, 0, 0)), side=-10, head=(-10, 0, 60)),
    "serve_drop": _pose((-75, 0, 0), -10, 10, ((120, -20, -10), (0, 0, 120), (0, -40, 0)), ((0, -40, 40), (0, 0, 60), (0, 0, 0)), side=-8, head=(-15, 0, 45)),
    "serve_contact": _pose((-25, 15, 0), 15, -10, ((0, -95, 20), (0, 0, 5), (0, 20, 0)), ((0, 60, 50), (0, 0, 90), (0, 0, 0)), side=10, head=(-10, 0, 0)),
    "serve_follow": _pose((25, 18, 0), 35, -15, ((-40, 50, 100), (0, 0, 40), (0, 20, 0)), ((0, 70, 20), (0, 0, 60), (0, 0, 0)), head=(5, 0, -20)),
}
def _mirror_free_arm(values: np.ndarray) -> np.ndarray:
    """Right-arm-convention angles (..., 3) -> left-arm angles: (a, b, c) -> (a, -b, -c)."""
    return values * np.array([1.0, -1.0, -1.0])


def template_angles(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(pelvis (3,), joint angles (24, 3)) in radians of template `name`, left arm mirrored."""
    tpl = TEMPLATES[name]
    angles = np.zeros((NUM_JOINTS, 3))
    for joint, values in tpl.joints.items():
        v = np.radians(values)
        angles[JOINT_INDEX[joint]] = _mirror_free_arm(v) if joint in _LEFT_ARM else v
    return np.radians(tpl.pelvis), angles


def _range_arrays() -> tuple[np.ndarray, np.ndarray]:
    low = np.full((NUM_JOINTS, 3), -np.pi)
    high = np.full((NUM_JOINTS, 3), np.pi)
    for joint, ranges in RANGES_DEG.items():
        r = np.radians(np.array(ranges, dtype=float))
        if joint in _LEFT_ARM:
            m = _mirror_free_arm(r.T).T  # mirror both bounds, then re-sort each hinge
            r = np.sort(m, axis=1)
        low[JOINT_INDEX[joint]], high[JOINT_INDEX[joint]] = r[:, 0], r[:, 1]
    return low, high


JOINT_LOW, JOINT_HIGH = _range_arrays()


def pelvis_quat(pelvis: torch.Tensor) -> torch.Tensor:
    """Pelvis orientation (..., 4) from (yaw, forward lean, roll): Rz(yaw) Rx(-lean) Ry(roll)."""
    def hinge(angle: torch.Tensor, axis: int) -> torch.Tensor:
        vec = torch.zeros(angle.shape + (3,), dtype=angle.dtype)
        vec[..., axis] = angle
        return axis_angle_to_quat(vec)

    return quat_multiply(quat_multiply(hinge(pelvis[..., 0], 2), hinge(-pelvis[..., 1], 0)), hinge(pelvis[..., 2], 1))


def local_rotations(pelvis: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """(..., 24, 4) local quaternions from pelvis (yaw, lean, roll) and hinge angles (..., 24, 3)."""
    quats = euler_xyz_to_quat(angles)
    return torch.cat([pelvis_quat(pelvis)[..., None, :], quats[..., 1:, :]], dim=-2)


@dataclasses.dataclass(frozen=True)
class RacketPoints:
    """Points of the racket in the dominant wrist's frame (right-handed)."""

    head_centre: np.ndarray
    head_normal: np.ndarray
    throat: np.ndarray
    """where the free hand rests in the ready stance"""
    upper_grip: np.ndarray
    """where the free hand holds a two-handed backhand, just above the dominant hand"""
    head_rotation: np.ndarray
    """(3, 3) the racket's frame (x the shaft, z the face normal) in the wrist's"""


@dataclasses.dataclass
class KeyBatch:
    """B key poses to solve together (numpy, radians, metres, court frame)."""

    root: np.ndarray               # (B, 3)
    pelvis: np.ndarray             # (B, 3)
    angles: np.ndarray             # (B, 24, 3) start and prior
    contact: np.ndarray            # (B, 3) racket-head target (used where contact_weight > 0)
    contact_weight: np.ndarray     # (B,)
    normal: np.ndarray             # (B, 3) wanted racket-face normal (sign-free)
    normal_weight: np.ndarray      # (B,)
    free_hand: np.ndarray          # (B, 3) racket point (wrist frame) the free hand holds
    free_hand_weight: np.ndarray   # (B,)
    root_free: np.ndarray          # (B,) bool: may the solver move the pelvis position?
    root_z_max: np.ndarray         # (B,) highest pelvis the legs allow
    root_z_min: np.ndarray         # (B,) lowest pelvis of an athletic crouch

    def __len__(self) -> int:
        return self.root.shape[0]


@dataclasses.dataclass
class SolvedKeys:
    root: np.ndarray
    pelvis: np.ndarray
    angles: np.ndarray
    contact_error: np.ndarray
    """(B,) racket-head distance to the target after solving (m)"""
    free_hand_error: np.ndarray


def racket_points(grip: str, shape: BodyShape, racket: RacketConfig = RacketConfig()) -> RacketPoints:
    """The racket's points in a right wrist's frame for this grip and body (see humanoid.racket)."""
    frame = racket_frame_in_wrist(racket, "right", grip, shape)
    throat = frame.grip + frame.shaft * (racket.handle_length_m - racket.grip_from_butt_m - 0.03)
    return RacketPoints(head_centre=frame.head_centre, head_normal=frame.normal, throat=throat, upper_grip=frame.second_grip,
                        head_rotation=frame.rotation)


def racket_world(positions: torch.Tensor, world_rot: torch.Tensor, point: torch.Tensor) -> torch.Tensor:
    """World position of a point given in the dominant (right) wrist frame."""
    wrist = JOINT_INDEX["R_Wrist"]
    return positions[..., wrist, :] + quat_apply(world_rot[..., wrist, :], point)


def solve_key_poses(
    batch: KeyBatch, offsets: np.ndarray, racket: RacketPoints, joints: tuple[str, ...] = SOLVED_JOINTS, iterations: int = 150
) -> SolvedKeys:
    """Adjust all key poses at once by gradient descent through forward kinematics.

    The loss weighs the racket-head miss (cm-scale), the face direction, the free-hand grip, a
    pull toward the template and soft joint ranges. Afterwards a pose whose pelvis may move is
    translated by its remaining miss, so the racket head lands on the target exactly.
    """
    dt = torch.float64
    root0 = torch.as_tensor(batch.root, dtype=dt)
    pelvis0 = torch.as_tensor(batch.pelvis, dtype=dt)
    angles0 = torch.as_tensor(batch.angles, dtype=dt)
    mask = torch.zeros(NUM_JOINTS, 3, dtype=dt)
    for j in joints:
        if j != "Pelvis":
            mask[JOINT_INDEX[j]] = 1.0
    pelvis_free = float("Pelvis" in joints)
    low = torch.as_tensor(JOINT_LOW, dtype=dt)
    high = torch.as_tensor(JOINT_HIGH, dtype=dt)
    target = torch.as_tensor(batch.contact, dtype=dt)
    w_contact = torch.as_tensor(batch.contact_weight, dtype=dt)
    normal_t = torch.as_tensor(batch.normal, dtype=dt)
    w_normal = torch.as_tensor(batch.normal_weight, dtype=dt)
    hand_pt = torch.as_tensor(batch.free_hand, dtype=dt)
    w_hand = torch.as_tensor(batch.free_hand_weight, dtype=dt)
    root_free = torch.as_tensor(batch.root_free, dtype=dt)[:, None]
    z_max = torch.as_tensor(batch.root_z_max, dtype=dt)
    z_min = torch.as_tensor(batch.root_z_min, dtype=dt)
    head = torch.as_tensor(racket.head_centre, dtype=dt)
    head_n = torch.as_tensor(racket.head_normal, dtype=dt)
    offsets_t = torch.as_tensor(offsets, dtype=dt)
    left_hand = JOINT_INDEX["L_Hand"]
    wrist = JOINT_INDEX["R_Wrist"]

    # Bending the trunk is dearer than bending the knees (moving the pelvis down) or the arms.
    prior = torch.full((NUM_JOINTS, 3), 2.0, dtype=dt)
    prior[[JOINT_INDEX[j] for j in ("Torso", "Spine", "Chest")], 0] = 20.0
    root_prior = torch.tensor([20.0, 20.0, 10.0], dtype=dt)
    pelvis_prior = torch.tensor([2.0, 30.0, 30.0], dtype=dt)
    d_angles = torch.zeros_like(angles0, requires_grad=True)
    d_pelvis = torch.zeros_like(pelvis0, requires_grad=True)
    d_root = torch.zeros_like(root0, requires_grad=True)
    params = [d_angles, d_pelvis, d_root]
    moments = [(torch.zeros_like(p), torch.zeros_like(p)) for p in params]

    def evaluate():
        angles = angles0 + d_angles * mask
        pelvis = pelvis0 + d_pelvis * pelvis_free
        root = root0 + d_root * root_free
        pos, rot = forward_kinematics(root, local_rotations(pelvis, angles), offsets_t)
        head_w = racket_world(pos, rot, head)
        normal_w = quat_apply(rot[:, wrist], head_n.expand_as(head_w))
        hand_w = racket_world(pos, rot, hand_pt)
        miss = (head_w - target).norm(dim=-1)
        grip = (pos[:, left_hand] - hand_w).norm(dim=-1)
        return angles, head_w, normal_w, miss, grip, root

    for step in range(iterations):
        angles, head_w, normal_w, miss, grip, root = evaluate()
        face = 1.0 - (normal_w * normal_t).sum(-1) ** 2
        over = torch.relu(angles - high) + torch.relu(low - angles)
        loss = (
            w_contact * (miss / 0.02) ** 2
            + w_normal * face * 20.0
            + w_hand * (grip / 0.02) ** 2
            + (prior * (d_angles * mask).pow(2)).sum((-1, -2))
            + (pelvis_prior * d_pelvis.pow(2)).sum(-1)
            + (root_prior * (d_root * root_free).pow(2)).sum(-1)
            + 400.0 * over.pow(2).sum((-1, -2))
            + 1e4 * (torch.relu(root[:, 2] - z_max) + torch.relu(z_min - root[:, 2])).pow(2)
        ).sum()
        grads = torch.autograd.grad(loss, params)
        # Adam by hand (torch.optim's first use imports torch._dynamo: seconds of start-up).
        lr = 0.05 if step < iterations // 2 else 0.015
        with torch.no_grad():
            for p, g, (m, v) in zip(params, grads, moments):
                m.mul_(0.9).add_(g, alpha=0.1)
                v.mul_(0.999).addcmul_(g, g, value=0.001)
                m_hat = m / (1 - 0.9 ** (step + 1))
                v_hat = v / (1 - 0.999 ** (step + 1))
                p.sub_(lr * m_hat / (v_hat.sqrt() + 1e-8))
    with torch.no_grad():
        angles, head_w, normal_w, miss, grip, root = evaluate()
        # Translate movable poses by their remaining miss: the racket then meets the ball exactly.
        shift = (target - head_w) * root_free * (w_contact > 0)[:, None]
        root = root + shift
        miss = (head_w + shift - target).norm(dim=-1) * (w_contact > 0)
    return SolvedKeys(
        root=root.numpy(),
        pelvis=(pelvis0 + d_pelvis * pelvis_free).detach().numpy(),
        angles=angles.detach().numpy(),
        contact_error=miss.numpy(),
        free_hand_error=(grip * (w_hand > 0)).detach().numpy(),
    )
