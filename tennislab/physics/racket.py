"""Racket-ball impact swept over one physics step, so that no hit is ever stepped over.

At 120 Hz a 50 m/s ball moves 0.4 m per step, ten times the head's thickness, so the contact is
found in continuous time. Over the step the ball follows the cubic through its start and end
states (ball.HermitePath), and the head moves from pose 0 to pose 1: its centre along the line,
its orientation rotating at a constant rate (the shortest rotation q1 q0^-1). The head is a solid
disc (a flat cylinder) whose local z axis is the string-face normal, as in
tennislab.humanoid.racket. The first time the ball's sphere touches the disc is found by
conservative advancement: every advance is the current gap divided by a bound on how fast the
gap can shrink, so it can never jump past a contact, whichever face or rim is met and however
fast the head moves and turns. At that time the ball gets the impulse of surface.sphere_impact
(restitution 0.9, friction 0.8, against the head's velocity at the contact point and its
effective mass there: the players' heads come from `RacketConfig.contact_head`, whose mass makes a
still racket return the measured 41 % of the impact speed), which also spins it, and flies the
rest of the step.

Limits: a ball that also bounced on the court within the same step is tested along the smooth
cubic between its end states; the rest of the step after a hit is pure flight.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from tennislab.kinematics.rotations import (
    axis_angle_to_quat, quat_conjugate, quat_multiply, quat_normalize, quat_to_axis_angle, quat_to_matrix,
)
from tennislab.physics.ball import MIN_SUBSTEP_HZ, BallParams, HermitePath, rk4_step, substeps_for
from tennislab.physics.surface import sphere_impact

_CERTIFY_SAMPLES = 32
_FALLBACK_SAMPLES = 1024
_BISECTIONS = 30


@dataclasses.dataclass(frozen=True)
class RacketHead:
    """The head as the paper models it: a rigid flat cylinder with string-like contact."""

    radius_m: float = 0.15
    thickness_m: float = 0.0425
    restitution: float = 0.9
    friction: float = 0.8
    effective_mass_kg: float = math.inf
    """mass the ball meets at the contact (inf: the racket's motion over the step is prescribed)"""
    contact_tolerance_m: float = 1e-4
    """a gap below this counts as touching"""
    max_iterations: int = 64
    """advancement steps before the rest of the step is densely sampled instead (only near misses
    within about a millimetre of the head creep that long)"""


@dataclasses.dataclass
class RacketHit:
    """Outcome of the swept test for N balls; rows without a hit carry the unchanged end state."""

    hit: np.ndarray            # (N,) bool
    time_fraction: np.ndarray  # (N,) fraction of the step at contact, NaN without a hit
    pos: np.ndarray            # (N, 3) ball state at the end of the step
    vel: np.ndarray
    spin: np.ndarray
    contact_point: np.ndarray  # (N, 3) world point of contact on the head (NaN without a hit)
    impulse: np.ndarray        # (N, 3) impulse on the ball, N s; the racket gets -impulse at contact_point
    ball_pos_in: np.ndarray    # (N, 3) the ball's centre at contact, before the impact (NaN without a hit)
    ball_vel_in: np.ndarray    # (N, 3) its velocity then
    normal: np.ndarray         # (N, 3) the contact normal the impact used
    head_vel: np.ndarray       # (N, 3) the head's velocity at the contact point
    head_quat: np.ndarray      # (N, 4) the head's orientation at contact (wxyz; its z is the face normal)

    @property
    def reaction(self) -> np.ndarray:
        return -self.impulse


def disc_distance(local: np.ndarray, head: RacketHead) -> np.ndarray:
    """Signed distance (N,) from points in the head frame to the solid head cylinder."""
    radial = np.sqrt(local[:, 0] ** 2 + local[:, 1] ** 2) - head.radius_m
    axial = np.abs(local[:, 2]) - 0.5 * head.thickness_m
    outside = np.sqrt(np.maximum(radial, 0.0) ** 2 + np.maximum(axial, 0.0) ** 2)
    return outside + np.minimum(np.maximum(radial, axial), 0.0)


def disc_closest_point(local: np.ndarray, toward: np.ndarray, head: RacketHead) -> tuple[np.ndarray, np.ndarray]:
    """Closest surface point of the head and the outward normal there, both in the head frame.

    A point inside the cylinder (only possible within the contact tolerance or when the step
    starts overlapping) is pushed out through the face on the side of `toward` (local, (N, 3)).
    """
    rho = np.sqrt(local[:, 0] ** 2 + local[:, 1] ** 2)
    scale = np.minimum(1.0, head.radius_m / np.maximum(rho, 1e-12))
    half = 0.5 * head.thickness_m
    closest = np.stack([local[:, 0] * scale, local[:, 1] * scale, np.clip(local[:, 2], -half, half)], axis=1)
    offset = local - closest
    length = np.linalg.norm(offset, axis=1)
    outside = length > 1e-9
    side = np.where(local[:, 2] != 0.0, np.sign(local[:, 2]), np.where(toward[:, 2] >= 0.0, 1.0, -1.0))
    normal = np.zeros_like(local)
    normal[outside] = offset[outside] / length[outside, None]
    normal[~outside, 2] = side[~outside]
    closest[~outside, 2] = side[~outside] * half
    return closest, normal


def _rotate(vec: np.ndarray, rotvec: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Rodrigues: rotate vectors (N, 3) by s (N,) times the rotation vectors (N, 3)."""
    angle = np.linalg.norm(rotvec, axis=1)
    axis = rotvec / np.where(angle > 0.0, angle, 1.0)[:, None]
    a = (s * angle)[:, None]
    cos, sin = np.cos(a), np.sin(a)
    along = np.einsum("ij,ij->i", axis, vec)[:, None] * axis
    return vec * cos + np.cross(axis, vec) * sin + along * (1.0 - cos)


class _HeadMotion:
    """The head's pose at fractions s of the step: linear centre, constant-rate rotation."""

    def __init__(self, c0: np.ndarray, q0: np.ndarray, c1: np.ndarray, q1: np.ndarray):
        self.c0 = c0
        self.dc = c1 - c0
        q0 = quat_normalize(torch.from_numpy(np.asarray(q0, dtype=np.float64)))
        q_rel = quat_multiply(quat_normalize(torch.from_numpy(np.asarray(q1, dtype=np.float64))), quat_conjugate(q0))
        self.q0 = q0.numpy()
        self.rot0 = quat_to_matrix(q0).numpy()  # head frame -> world at the step's start
        self.rotvec = quat_to_axis_angle(q_rel).numpy()  # world frame, over the whole step

    def subset(self, idx: np.ndarray) -> "_HeadMotion":
        sub = object.__new__(_HeadMotion)
        sub.c0, sub.dc, sub.q0, sub.rot0, sub.rotvec = self.c0[idx], self.dc[idx], self.q0[idx], self.rot0[idx], self.rotvec[idx]
        return sub

    def centre(self, s: np.ndarray) -> np.ndarray:
        return self.c0 + s[:, None] * self.dc

    def quat(self, s: np.ndarray) -> np.ndarray:
        """(N, 4) wxyz orientations at fractions s."""
        turn = axis_angle_to_quat(torch.from_numpy(s[:, None] * self.rotvec))
        return quat_multiply(turn, torch.from_numpy(self.q0)).numpy()

    def to_local(self, s: np.ndarray, world_vec: np.ndarray) -> np.ndarray:
        return np.einsum("nji,nj->ni", self.rot0, _rotate(world_vec, self.rotvec, -s))

    def to_world(self, s: np.ndarray, local_vec: np.ndarray) -> np.ndarray:
        return _rotate(np.einsum("nij,nj->ni", self.rot0, local_vec), self.rotvec, s)


def swept_racket_hit(
    ball_pos0: np.ndarray,
    ball_vel0: np.ndarray,
    ball_pos1: np.ndarray,
    ball_vel1: np.ndarray,
    ball_spin: np.ndarray,
    head_pos0: np.ndarray,
    head_quat0: np.ndarray,
    head_pos1: np.ndarray,
    head_quat1: np.ndarray,
    dt: float,
    head: RacketHead = RacketHead(),
    params: BallParams = BallParams(),
) -> RacketHit:
    """Test N balls against N racket heads over one step of dt seconds and apply the hits.

    The ball's states at the step's start and end come from its flight (BallFlight.step); head
    poses are centres (N, 3) and wxyz quaternions (N, 4) at the same two times.
    """
    p0, v0, p1, v1, spin, c0, c1 = (
        np.asarray(a, dtype=np.float64)
        for a in (ball_pos0, ball_vel0, ball_pos1, ball_vel1, ball_spin, head_pos0, head_pos1)
    )
    n = len(p0)
    path = HermitePath.between(p0, v0, p1, v1, dt)
    result = RacketHit(
        hit=np.zeros(n, bool), time_fraction=np.full(n, np.nan), pos=p1.copy(), vel=v1.copy(), spin=spin.copy(),
        contact_point=np.full((n, 3), np.nan), impulse=np.zeros((n, 3)), ball_pos_in=np.full((n, 3), np.nan),
        ball_vel_in=np.full((n, 3), np.nan), normal=np.full((n, 3), np.nan), head_vel=np.full((n, 3), np.nan),
        head_quat=np.full((n, 4), np.nan),
    )
    # The broad phase needs only the head's centre: its orientations (quaternion work, costly on
    # play's small batches) are made for the balls that could reach it within the step.
    rel_coef = path.coef.copy()
    rel_coef[:, 0] -= c0
    rel_coef[:, 1] -= c1 - c0
    relative = HermitePath(rel_coef, path.h)  # ball centre minus head centre, which moves linearly: a cubic too
    reach = _within_reach(relative, head, params.radius_m)
    if not len(reach):
        return result
    motion = _HeadMotion(c0[reach], np.asarray(head_quat0)[reach], c1[reach], np.asarray(head_quat1)[reach])
    s_hit = _first_touch(relative.subset(reach), motion, head, params.radius_m)
    touching = np.nonzero(~np.isnan(s_hit))[0]
    if not len(touching):
        return result
    touched, s = reach[touching], s_hit[touching]
    sub_path, sub_motion = path.subset(touched), motion.subset(touching)
    pos_c, vel_c, spin_c = sub_path.at(s), sub_path.velocity(s), spin[touched]
    centre = sub_motion.centre(s)
    local = sub_motion.to_local(s, pos_c - centre)
    rel_vel_local = sub_motion.to_local(s, vel_c - sub_motion.dc / dt)
    closest, normal_local = disc_closest_point(local, -rel_vel_local, head)
    contact = centre + sub_motion.to_world(s, closest)
    normal = sub_motion.to_world(s, normal_local)
    head_vel = sub_motion.dc / dt + np.cross(sub_motion.rotvec / dt, contact - centre)
    new_vel, new_spin, impulse = sphere_impact(
        vel_c, spin_c, normal, head_vel, head.restitution, head.friction, 0.0, params, head.effective_mass_kg
    )
    approaching = np.einsum("ij,ij->i", impulse, impulse) > 0.0
    rows, s = touched[approaching], s[approaching]
    pos_e, vel_e = _fly(pos_c[approaching], new_vel[approaching], new_spin[approaching], (1.0 - s) * dt, dt, params)
    result.hit[rows] = True
    result.time_fraction[rows] = s
    result.pos[rows], result.vel[rows], result.spin[rows] = pos_e, vel_e, new_spin[approaching]
    result.contact_point[rows] = contact[approaching]
    result.impulse[rows] = impulse[approaching]
    result.ball_pos_in[rows], result.ball_vel_in[rows] = pos_c[approaching], vel_c[approaching]
    result.normal[rows], result.head_vel[rows] = normal[approaching], head_vel[approaching]
    result.head_quat[rows] = sub_motion.subset(np.flatnonzero(approaching)).quat(s)
    return result


def _within_reach(relative: HermitePath, head: RacketHead, ball_radius: float) -> np.ndarray:
    """Indices of the balls whose centre can come within the head's bounding sphere this step
    (`relative`: the ball's centre minus the head's): the centres cannot close by more than the
    relative path's speed bound."""
    bounding = math.hypot(head.radius_m, 0.5 * head.thickness_m) + ball_radius
    start_distance = np.linalg.norm(relative.coef[:, 0], axis=1)
    return np.nonzero(start_distance - relative.speed_bound() <= bounding + head.contact_tolerance_m)[0]


def _first_touch(relative: HermitePath, motion: _HeadMotion, head: RacketHead, ball_radius: float) -> np.ndarray:
    """Fraction (N,) of the step at which each ball (past `_within_reach`; `relative`: its centre
    minus its head's) first touches its head, NaN if it does not.

    Conservative advancement: with L a bound on |d gap / ds| over the rest of the step, no
    contact can occur within gap / L of the current fraction. L comes from the ball's path
    relative to the head's centre (a cubic, since the centre moves linearly) and the head's turn.
    To skip the long creeping of near misses, the step is first sampled at _CERTIFY_SAMPLES
    points: an interval whose end gaps sum to more than L times its length cannot hold a contact,
    and the advance jumps over it. Balls still creeping after max_iterations finish on a dense
    sampling of the rest of the step.
    """
    m = len(relative.h)
    found = np.full(m, np.nan)
    sub_motion = motion
    closing = relative.speed_bound()
    turn = np.linalg.norm(motion.rotvec, axis=1)
    start_distance = np.linalg.norm(relative.coef[:, 0], axis=1)

    def gap_and_rate(rel: HermitePath, sm: _HeadMotion, s, lin, rot):
        offset = rel.at(s)
        gap = disc_distance(sm.to_local(s, offset), head) - ball_radius
        return gap, lin + rot * (np.linalg.norm(offset, axis=1) + lin * (1.0 - s))

    def gaps_on(rel: HermitePath, sm: _HeadMotion, s_grid: np.ndarray) -> np.ndarray:
        """Gaps (M, K) at fractions s_grid (M, K), in one batched evaluation."""
        m, k = s_grid.shape
        rows = np.repeat(np.arange(m), k)
        g, _ = gap_and_rate(rel.subset(rows), sm.subset(rows), s_grid.ravel(), 0.0, 0.0)
        return g.reshape(m, k)

    # Certify sample intervals free of contact.
    k = _CERTIFY_SAMPLES
    grid = np.linspace(0.0, 1.0, k + 1)
    g = gaps_on(relative, sub_motion, np.broadcast_to(grid, (m, k + 1)))
    bound = (closing + turn * (start_distance + closing))[:, None]  # L over the whole step
    free = (g[:, :-1] + g[:, 1:]) > bound / k
    # next_open[i, j]: start of the first interval >= j that may hold a contact (1.0: none).
    next_open = np.ones((m, k + 1))
    for j in range(k - 1, -1, -1):
        next_open[:, j] = np.where(free[:, j], next_open[:, j + 1], grid[j])

    s = next_open[:, 0].copy()
    idx = np.arange(m)
    for _ in range(head.max_iterations):
        gap, rate = gap_and_rate(relative, sub_motion, s, closing[idx], turn[idx])
        touching = gap <= head.contact_tolerance_m
        found[idx[touching]] = s[touching]
        s_next = s + gap / np.maximum(rate, 1e-12)
        cell = np.clip(s_next * k, 0, k).astype(int)
        s_next = np.maximum(s_next, next_open[idx, cell])
        keep = ~touching & (s_next <= 1.0)
        if not keep.any():
            return found
        if not keep.all():
            idx, relative, sub_motion = idx[keep], relative.subset(keep), sub_motion.subset(keep)
        s = s_next[keep]
    # Still creeping (a near miss or a graze within a fraction of a millimetre): sample the rest.
    fine = s[:, None] + (1.0 - s)[:, None] * np.linspace(0.0, 1.0, _FALLBACK_SAMPLES + 1)
    touching = gaps_on(relative, sub_motion, fine) <= head.contact_tolerance_m
    hit = touching.any(axis=1)
    first = np.argmax(touching, axis=1)
    rows = np.nonzero(hit)[0]
    lo, hi = fine[rows, np.maximum(first[rows] - 1, 0)], fine[rows, first[rows]]
    rel_hit, motion_hit = relative.subset(rows), sub_motion.subset(rows)
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        inside = gap_and_rate(rel_hit, motion_hit, mid, 0.0, 0.0)[0] <= head.contact_tolerance_m
        hi, lo = np.where(inside, mid, hi), np.where(inside, lo, mid)
    found[idx[rows]] = hi
    return found


def _fly(pos: np.ndarray, vel: np.ndarray, spin: np.ndarray, remaining: np.ndarray, dt: float, params: BallParams):
    """Fly balls for their own remaining times (N,) with RK4 substeps at >= 1 kHz."""
    n_sub = substeps_for(dt, MIN_SUBSTEP_HZ)
    h = remaining / n_sub
    for _ in range(n_sub):
        pos, vel = rk4_step(pos, vel, spin, h, params)
    return pos, vel
