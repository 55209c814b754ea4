"""The kinematic player of the high-level controller: MVAE pose + arm corrections + constraints.

Each control step turns the high-level action into the next target pose (paper 7.1 and 7.4):
1. the motion VAE decodes the next frame from its previous one and the action's latent;
2. the action's three corrections set the swing arm's two wrist angles (not its twist) and the
   elbow twist, in place of the decoded ones ("overwrite", the paper) or on top of them ("offset"),
   within the humanoid's joint limits; with `racket_turn` on, three more turn the racket about its
   head centre (beyond the paper: the wrist angles turn it about the wrist, which moves the head
   off the ball as much as it changes the face);
3. the kinematic constraints turn the head and neck toward the ball and, in two-handed backhands,
   bring the free hand onto the handle by inverse kinematics of its arm;
4. forward kinematics gives the joints and the racket head.

Everything works in the player's own frame: the near half (y < 0) facing +y, which is where the
MVAE was trained. A far player is the same character seen through `tennislab.control.frames`.
The MVAE is conditioned on its own decoded frames (its training distribution), never on the
corrected pose.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal, Optional

import torch

from tennislab.embedding.features import POSE_DIM, features_to_pose
from tennislab.embedding.rollout import MotionEmbedding, Rollout
from tennislab.humanoid.builder import HumanoidConfig, build_model, hinge_names
from tennislab.humanoid.racket import dominant_wrist, racket_frame_in_wrist
from tennislab.humanoid.skeleton import JOINT_INDEX, PARENTS, joint_offsets
from tennislab.kinematics.fk import forward_kinematics
from tennislab.kinematics.rotations import (
    axis_angle_to_quat,
    euler_xyz_to_quat,
    matrix_to_quat,
    quat_apply,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_6d,
    quat_to_euler_xyz,
)

Tensor = torch.Tensor
NUM_CORRECTIONS = 3
"""dominant wrist: the two hinges that are not the twist; dominant elbow: the twist"""
NUM_RACKET_TURN = 3
"""a rotation vector in the racket head's frame (x the shaft, z the face normal)"""


@dataclasses.dataclass
class ConstraintConfig:
    """The kinematic constraints of paper 7.4."""

    look_at_ball: bool = True
    max_look_deg: float = 70.0
    """the head and neck turn toward the ball by at most this much in all"""
    aim_face: bool = False
    """beyond the paper: on the frame the racket meets the ball, turn it about its head centre so
    the return goes toward its target (`tennislab.control.face.aim_faces`, solved on the task's own
    impact and bounce estimate, on the frame the target swing meets it in the physics world)"""
    reach_ball: bool = False
    """beyond the paper: when the racket would just miss its ball, move the head centre onto the
    ball's path, the swing arm following by IK (`tennislab.control.reach.reach_balls`)"""
    two_hand_grip: bool = True
    """two-handed players: the free hand goes onto the handle by IK of its arm"""
    grip_reach_m: float = 0.35
    """the free hand is pulled onto the handle only when the MVAE already brings it this close
    (a two-handed swing); farther away it is left free (the forehand side, the recovery)"""


@dataclasses.dataclass
class CharacterConfig:
    corrections: Literal["overwrite", "offset"] = "overwrite"
    """overwrite: the action gives the three joint angles (paper); offset: it adds to the MVAE's"""
    correction_scale: float = 1.0
    """radians per unit of action"""
    racket_turn: bool = False
    """beyond the paper: three more actions turn the racket about its head centre, the swing arm
    following by two-bone IK and the wrist taking the turned orientation, so the face at contact
    can change without moving the head off the ball (measured: at the shipped rh1's contacts a face
    within 40 degrees of the one it had would have landed 59 of 104 returns in, where 3 did)"""
    racket_turn_scale: float = 1.0
    """radians of racket turn per unit of action"""
    latent_clip: float = 4.0
    """latents are clamped to +- this many prior standard deviations: far outside the prior the
    decoder extrapolates, and an autoregressive rollout can run away from the court"""
    constraints: ConstraintConfig = dataclasses.field(default_factory=ConstraintConfig)

    @property
    def num_corrections(self) -> int:
        """the action's entries after the latent"""
        return NUM_CORRECTIONS + (NUM_RACKET_TURN if self.racket_turn else 0)


@dataclasses.dataclass
class CharacterFrame:
    """One frame of N characters, in their own frame (near half, facing +y)."""

    root_pos: Tensor         # (N, 3)
    rotations: Tensor        # (N, 24, 4) local, after corrections and constraints
    positions: Tensor        # (N, 24, 3) world joints
    world_rotations: Tensor  # (N, 24, 4)
    phase: Tensor            # (N,)
    racket_centre: Tensor    # (N, 3)
    racket_quat: Tensor      # (N, 4) head frame: z is the face normal, x the shaft
    features: Tensor         # (N, 288) pose features of this frame (the policy's character state)


def player_humanoid(embedding: MotionEmbedding) -> HumanoidConfig:
    """The body and racket of the player style an MVAE was trained on."""
    from tennislab.motion.generator.library import GRIPS

    return HumanoidConfig(
        shape=embedding.shape, handedness=embedding.handedness, backhand=embedding.backhand,
        grip=GRIPS.get(embedding.style, "eastern"),
    )


def _hinge_limits(cfg: HumanoidConfig) -> dict[str, tuple[float, float]]:
    """Joint ranges (radians) of the humanoid's limited hinges, by unprefixed hinge name."""
    model = build_model(cfg)
    out = {}
    for name in hinge_names():
        j = model.joint(name)
        if model.jnt_limited[j.id]:
            out[name] = (float(model.jnt_range[j.id, 0]), float(model.jnt_range[j.id, 1]))
    return out


class KinematicCharacter:
    """N players driven by high-level actions through a motion VAE; batched torch on the CPU."""

    def __init__(self, embedding: MotionEmbedding, num: int, cfg: CharacterConfig = CharacterConfig(),
                 humanoid: Optional[HumanoidConfig] = None) -> None:
        self.embedding, self.cfg, self.num = embedding, cfg, num
        self.humanoid = humanoid or player_humanoid(embedding)
        self.fps = embedding.fps
        self.offsets = torch.as_tensor(joint_offsets(self.humanoid.shape), dtype=torch.float32)
        side = "R" if self.humanoid.handedness == "right" else "L"
        free = "L" if side == "R" else "R"
        self.wrist = dominant_wrist(self.humanoid.handedness)
        self.elbow = JOINT_INDEX[f"{side}_Elbow"]
        # Hinge x runs along the arm in the T-pose (the twist); y and z bend the wrist.
        limits = _hinge_limits(self.humanoid)
        names = [f"{side}_Wrist_y", f"{side}_Wrist_z", f"{side}_Elbow_x"]
        self.correction_axes = torch.tensor([1, 2, 0])
        self.corrected_joints = torch.tensor([self.wrist, self.elbow])
        self.correction_rows = torch.tensor([0, 0, 1])
        """correction i sets axis correction_axes[i] of joint corrected_joints[correction_rows[i]]"""
        full = (-math.pi, math.pi)
        self.correction_lo = torch.tensor([limits.get(n, full)[0] for n in names])
        self.correction_hi = torch.tensor([limits.get(n, full)[1] for n in names])
        frame = racket_frame_in_wrist(self.humanoid.racket, self.humanoid.handedness, self.humanoid.grip, self.humanoid.shape)
        self.racket_quat_in_wrist = matrix_to_quat(torch.as_tensor(frame.rotation, dtype=torch.float32))
        self.head_in_wrist = torch.as_tensor(frame.head_centre, dtype=torch.float32)
        self.second_grip_in_wrist = torch.as_tensor(frame.second_grip, dtype=torch.float32)
        self.free_arm = (JOINT_INDEX[f"{free}_Shoulder"], JOINT_INDEX[f"{free}_Elbow"], JOINT_INDEX[f"{free}_Wrist"])
        self.swing_arm = (JOINT_INDEX[f"{side}_Shoulder"], self.elbow, self.wrist)
        self.head_joints = (JOINT_INDEX["Neck"], JOINT_INDEX["Head"])
        start = embedding.start_poses[:1].expand(num, -1).clone()
        self.rollout = Rollout(embedding, start, decode_poses=True)
        self.frame: Optional[CharacterFrame] = None
        self._stepped: Optional[tuple] = None
        """the last step's pose before the constraints, and the frame it gave"""
        self.previous: Optional[CharacterFrame] = None
        """the frame before the last step's"""
        self.reset(torch.arange(num), start)

    # -- reset ------------------------------------------------------------------------------------

    def reset(self, envs: Tensor, start: Tensor) -> None:
        """Put characters `envs` (indices) at start features (len(envs), 288)."""
        if start.shape != (len(envs), POSE_DIM):
            raise ValueError(f"start features must be ({len(envs)}, {POSE_DIM}), got {tuple(start.shape)}")
        self.rollout.condition[envs] = self.embedding.normalizer.normalize(start.float())
        self.rollout.root[envs] = start[:, :3].float()
        root, rotations = features_to_pose(start.float(), None, self.fps)
        frame = self._finish(root, rotations, torch.zeros(len(envs)), start.float(), None, None)
        if self.frame is None:
            self.frame = CharacterFrame(*(v.expand(self.num, *v.shape[1:]).clone() for v in dataclasses.astuple(frame)))
        else:
            for name, value in dataclasses.asdict(frame).items():
                getattr(self.frame, name)[envs] = value

    # -- one control step -------------------------------------------------------------------------

    @torch.no_grad()
    def step(self, latents: Tensor, corrections: Tensor, ball_pos: Optional[Tensor] = None) -> CharacterFrame:
        """Decode and correct the next frame of every character; ball_pos (N, 3) (NaN rows: no
        ball) steers the gaze."""
        decoded = self.rollout.step(latents.clamp(-self.cfg.latent_clip, self.cfg.latent_clip))
        if corrections.shape[-1] != self.cfg.num_corrections:
            raise ValueError(f"expected {self.cfg.num_corrections} corrections, got {corrections.shape[-1]}")
        rotations = self.apply_corrections(decoded.rotations, corrections[:, :NUM_CORRECTIONS])
        if self.cfg.racket_turn:
            rotations = self.turn_racket(decoded.root_pos, rotations, corrections[:, NUM_CORRECTIONS:] * self.cfg.racket_turn_scale)
        self.previous = self.frame
        self.frame = self._finish(decoded.root_pos, rotations, decoded.phase, None, ball_pos, self.previous)
        self._stepped = (decoded.root_pos, rotations, decoded.phase, ball_pos, self.frame)
        return self.frame

    @property
    def stepped(self) -> CharacterFrame:
        """The frame of the last `step`, before any `turn_stepped_racket`."""
        if self._stepped is None:
            raise RuntimeError("no step yet")
        return self._stepped[4]

    @torch.no_grad()
    def turn_stepped_racket(self, turn: Tensor, shift: Optional[Tensor] = None) -> CharacterFrame:
        """The frame of the last `step` again with each racket also turned by rotation vector turn
        (N, 3) in its head frame, about its head centre, and that centre moved by `shift` (N, 3,
        world frame; `turn_racket`; zero rows stay as they were), the constraints applied after it
        (the free hand follows the turned handle). Each call starts from the step's own frame, so
        a turn can be tried and taken back."""
        if self._stepped is None:
            raise RuntimeError("turn_stepped_racket needs a step first")
        root, rotations, phase, ball_pos, stepped = self._stepped
        moved = bool(turn.abs().amax() > 1e-7) or (shift is not None and bool(shift.abs().amax() > 1e-7))
        # Nothing to move (most frames the aims probe): the step's own frame, not a second FK pass.
        self.frame = (stepped if not moved else
                      self._finish(root, self.turn_racket(root, rotations, turn, shift), phase, None, ball_pos, self.previous))
        return self.frame

    def apply_corrections(self, rotations: Tensor, corrections: Tensor) -> Tensor:
        """The swing arm's wrist (two angles) and elbow twist from the action, within joint limits."""
        joints, rows = self.corrected_joints, self.correction_rows
        angles = quat_to_euler_xyz(rotations[:, joints])
        given = corrections * self.cfg.correction_scale
        if self.cfg.corrections == "offset":
            given = angles[:, rows, self.correction_axes] + given
        angles[:, rows, self.correction_axes] = self._within_limits(given)
        out = rotations.clone()
        out[:, joints] = euler_xyz_to_quat(angles)
        return out

    def corrections_of(self, rotations: Tensor) -> Tensor:
        """(..., 3) the "overwrite" corrections that reproduce the swing arm's angles of local
        rotations (..., 24, 4), within joint limits (the demonstrations' actions)."""
        angles = quat_to_euler_xyz(rotations[..., self.corrected_joints, :])[..., self.correction_rows, self.correction_axes]
        return self._within_limits(angles) / self.cfg.correction_scale

    def turn_racket(self, root: Tensor, rotations: Tensor, turn: Tensor, shift: Optional[Tensor] = None) -> Tensor:
        """Local rotations with each racket turned by rotation vector turn (N, 3), in its head
        frame, about its head centre, and that centre moved by `shift` (N, 3, world frame; None:
        kept): the wrist takes the turned orientation and the swing arm's shoulder and elbow put
        the wrist where that puts the head centre (two-bone IK; beyond the arm's reach the centre
        falls short by the shortfall). Rows with no turn and no shift are left exactly."""
        moving = turn.abs().amax(-1) > 1e-7
        if shift is not None:
            moving |= shift.abs().amax(-1) > 1e-7
        rows = torch.nonzero(moving).squeeze(-1)
        if not len(rows):
            return rotations
        positions, world = forward_kinematics(root[rows], rotations[rows], self.offsets)
        wrist_q = world[:, self.wrist]
        centre = positions[:, self.wrist] + quat_apply(wrist_q, self.head_in_wrist.expand(len(rows), 3))
        if shift is not None:
            centre = centre + shift[rows].to(centre.dtype)
        in_wrist = self.racket_quat_in_wrist.expand(len(rows), 4)
        # R' = R q with R = W Rw, so W' = W Rw q Rw^-1.
        turned_q = quat_multiply(wrist_q, quat_multiply(in_wrist, quat_multiply(axis_angle_to_quat(turn[rows]), quat_conjugate(in_wrist))))
        wrist_at = centre - quat_apply(turned_q, self.head_in_wrist.expand(len(rows), 3))
        shoulder, elbow, wrist = self.swing_arm
        local = two_bone_ik(rotations[rows], positions, world, wrist_at, self.swing_arm)
        _, world = self._refresh(local, positions, world, (shoulder, elbow))
        local[:, wrist] = quat_normalize(quat_multiply(quat_conjugate(world[:, elbow]), turned_q))
        out = rotations.clone()
        out[rows] = local
        return out

    def _within_limits(self, angles: Tensor) -> Tensor:
        return torch.maximum(torch.minimum(angles, self.correction_hi), self.correction_lo)

    def _finish(self, root: Tensor, rotations: Tensor, phase: Tensor, features: Optional[Tensor],
                ball_pos: Optional[Tensor], previous: Optional[CharacterFrame]) -> CharacterFrame:
        cons = self.cfg.constraints
        positions, world = forward_kinematics(root, rotations, self.offsets)
        # The constraints change only the head's chain or the free arm's: refresh just those joints.
        if cons.look_at_ball and ball_pos is not None:
            rotations = look_at(rotations, positions, world, ball_pos, self.head_joints, math.radians(cons.max_look_deg))
            positions, world = self._refresh(rotations, positions, world, self.head_joints)
        if cons.two_hand_grip and self.humanoid.backhand == "two":
            handle = positions[:, self.wrist] + quat_apply(world[:, self.wrist], self.second_grip_in_wrist.expand_as(root))
            near = (positions[:, self.free_arm[2]] - handle).norm(dim=-1) < cons.grip_reach_m
            if near.any():
                rotations = rotations.clone()
                rotations[near] = two_bone_ik(rotations[near], positions[near], world[near], handle[near], self.free_arm)
                positions, world = self._refresh(rotations, positions, world, self.free_arm + (self.free_arm[2] + 2,))
        return self._frame(root, rotations, positions, world, phase, features, previous)

    def body_frame(self, root: Tensor, rotations: Tensor, phase: Tensor, previous: Optional[CharacterFrame]) -> CharacterFrame:
        """The frame of a given pose of this body (the simulated character's, in the physics
        world): joints, racket head and pose features against `previous` (None: at rest)."""
        positions, world = forward_kinematics(root, rotations, self.offsets)
        return self._frame(root, rotations, positions, world, phase, None, previous)

    def racket_pose(self, root: Tensor, rotations: Tensor) -> tuple[Tensor, Tensor]:
        """Racket head centre (N, 3) and orientation (N, 4) of a given pose of this body."""
        return self._racket(*forward_kinematics(root, rotations, self.offsets))

    def _racket(self, positions: Tensor, world: Tensor) -> tuple[Tensor, Tensor]:
        wrist_q = world[:, self.wrist]
        centre = positions[:, self.wrist] + quat_apply(wrist_q, self.head_in_wrist.expand(len(wrist_q), 3))
        return centre, quat_multiply(wrist_q, self.racket_quat_in_wrist.expand_as(wrist_q))

    def _frame(self, root, rotations, positions, world, phase, features: Optional[Tensor], previous: Optional[CharacterFrame]) -> CharacterFrame:
        centre, racket_q = self._racket(positions, world)
        if features is None:
            features = self._features(root, rotations, positions, previous)
        return CharacterFrame(root, rotations, positions, world, phase, centre, racket_q, features)

    def _refresh(self, rotations: Tensor, positions: Tensor, world: Tensor, joints: tuple[int, ...]) -> tuple[Tensor, Tensor]:
        """Forward kinematics of `joints` alone (parents first), the rest kept."""
        positions, world = positions.clone(), world.clone()
        for j in sorted(joints):
            parent = PARENTS[j]
            positions[:, j] = positions[:, parent] + quat_apply(world[:, parent], self.offsets[j].expand_as(positions[:, j]))
            world[:, j] = quat_multiply(world[:, parent], quat_normalize(rotations[:, j]))
        return positions, world

    def _features(self, root: Tensor, rotations: Tensor, positions: Tensor, prev: Optional[CharacterFrame]) -> Tensor:
        """Pose features of the new frame against the previous one (backward differences)."""
        if prev is None:
            prev_root, prev_body = root, positions[:, 1:]
        else:
            prev_root, prev_body = prev.root_pos, prev.positions[:, 1:]
        body = positions[:, 1:]
        n = root.shape[0]
        return torch.cat([
            root, (root - prev_root) * self.fps, (body - root[:, None]).reshape(n, -1),
            ((body - prev_body) * self.fps).reshape(n, -1), quat_to_6d(rotations).reshape(n, -1),
        ], dim=-1)


def _rotate_joint(rotations: Tensor, world: Tensor, joint: int, q_world: Tensor) -> Tensor:
    """Local rotations with joint `joint` turned by world-frame rotation q_world (N, 4):
    W' = q W, so L' = P^-1 q P L with P the parent's world rotation."""
    parent = world[:, PARENTS[joint]]
    local = quat_multiply(quat_conjugate(parent), quat_multiply(q_world, quat_multiply(parent, rotations[:, joint])))
    out = rotations.clone()
    out[:, joint] = quat_normalize(local)
    return out


def _arc(a: Tensor, b: Tensor, max_angle: Optional[float] = None, fraction: float = 1.0) -> Tensor:
    """Quaternions (N, 4) turning directions a toward b (N, 3) by `fraction` of the shortest arc,
    at most max_angle radians."""
    a = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    b = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    axis = torch.cross(a, b, dim=-1)
    sin = axis.norm(dim=-1)
    angle = torch.atan2(sin, (a * b).sum(-1))
    if max_angle is not None:
        angle = angle.clamp(max=max_angle)
    angle = angle * fraction
    axis = axis / sin.clamp_min(1e-9)[:, None]
    half = 0.5 * angle
    q = torch.cat([torch.cos(half)[:, None], torch.sin(half)[:, None] * axis], dim=-1)
    return torch.where((sin > 1e-7)[:, None], q, torch.tensor([1.0, 0.0, 0.0, 0.0]).expand_as(q))


def look_at(rotations: Tensor, positions: Tensor, world: Tensor, target: Tensor, joints: tuple[int, int],
            max_angle: float) -> Tensor:
    """Turn the neck and head (half each) so the face (+y of the head in the rest pose) points at
    `target` (N, 3); rows with a NaN target are left alone."""
    neck, head = joints
    valid = torch.isfinite(target).all(-1)
    if not valid.any():
        return rotations
    target = torch.where(valid[:, None], target, positions[:, head] + quat_apply(world[:, head], torch.tensor([0.0, 1.0, 0.0]).expand_as(target)))
    face = quat_apply(world[:, head], torch.tensor([0.0, 1.0, 0.0]).expand_as(target))
    half = _arc(face, target - positions[:, head], max_angle, 0.5)
    out = _rotate_joint(rotations, world, neck, half)
    # The neck's turn carried the head along; turn the head by the other half about the same axis.
    turned = world.clone()
    turned[:, neck] = quat_multiply(world[:, PARENTS[neck]], out[:, neck])
    return _rotate_joint(out, turned, head, half)


def two_bone_ik(rotations: Tensor, positions: Tensor, world: Tensor, target: Tensor, arm: tuple[int, int, int]) -> Tensor:
    """Shoulder and elbow rotations that put the wrist joint of `arm` (shoulder, elbow, wrist
    indices) at target (N, 3), or as close as the arm reaches; analytic, batched."""
    s_i, e_i, w_i = arm
    s, e, w = positions[:, s_i], positions[:, e_i], positions[:, w_i]
    upper, lower = (e - s).norm(dim=-1), (w - e).norm(dim=-1)
    reach = (target - s).norm(dim=-1).clamp(min=(upper - lower).abs() + 1e-4, max=upper + lower - 1e-4)
    # 1. Bend the elbow so the shoulder-wrist distance equals the reach (law of cosines).
    cos_now = ((s - e) * (w - e)).sum(-1) / (upper * lower).clamp_min(1e-9)
    cos_want = (upper**2 + lower**2 - reach**2) / (2.0 * upper * lower).clamp_min(1e-9)
    bend = torch.acos(cos_now.clamp(-1, 1)) - torch.acos(cos_want.clamp(-1, 1))
    axis = torch.cross(e - s, w - e, dim=-1)
    fallback = torch.cross(e - s, torch.tensor([0.0, 0.0, 1.0]).expand_as(s), dim=-1)
    axis = torch.where((axis.norm(dim=-1) > 1e-6)[:, None], axis, fallback)
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    half = 0.5 * bend
    q_elbow = torch.cat([torch.cos(half)[:, None], torch.sin(half)[:, None] * axis], dim=-1)
    out = _rotate_joint(rotations, world, e_i, q_elbow)
    w_new = e + quat_apply(q_elbow, w - e)
    # 2. Swing the shoulder so the wrist points at the target.
    q_shoulder = _arc(w_new - s, target - s)
    return _rotate_joint(out, world, s_i, q_shoulder)
