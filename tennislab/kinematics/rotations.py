"""Batched rotation conversions in torch: the shared vocabulary of every stage.

Every function takes tensors with any leading batch dimensions (float32 or float64) and keeps
their dtype and device. Conventions (see tennislab.humanoid.skeleton):
- quaternions are (w, x, y, z), unit length, and compose like matrices: q_ab = q_a * q_b;
- rotation matrices act on column vectors: v_world = R @ v_local;
- the 6D form (Zhou et al. 2019) is the first two matrix columns, column 0 then column 1;
- the three-hinge Euler form (a, b, c) is R = Rx(a) @ Ry(b) @ Rz(c): hinges about x, then y, then
  z, each in the frame left by the previous one, as MuJoCo composes three hinges in one body.

Functions are written so that gradients stay finite at the identity and at 180-degree turns.
"""

from __future__ import annotations

import torch

Tensor = torch.Tensor

# Below this angle (radians) series expansions replace divisions by sin(angle).
_SMALL_ANGLE = 1e-4


def quat_normalize(q: Tensor, eps: float = 1e-12) -> Tensor:
    """Unit quaternion(s) in the direction of `q` (...,4)."""
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def quat_standardize(q: Tensor) -> Tensor:
    """The same rotation with w >= 0 (q and -q are one rotation)."""
    return torch.where(q[..., :1] < 0, -q, q)


def quat_conjugate(q: Tensor) -> Tensor:
    """Inverse rotation of a unit quaternion."""
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def quat_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a * b (apply b first, then a); broadcasts over leading dims."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_apply(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors v (...,3) by unit quaternions q (...,4); broadcasts."""
    u, v = torch.broadcast_tensors(q[..., 1:], v)
    uv = torch.linalg.cross(u, v)
    return v + 2.0 * (q[..., :1] * uv + torch.linalg.cross(u, uv))


def quat_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrices (...,3,3) of unit quaternions (...,4)."""
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    ]
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m: Tensor) -> Tensor:
    """Unit quaternions (w >= 0) of rotation matrices (...,3,3).

    Four candidate formulas are evaluated and the best-conditioned one (largest divisor) is picked
    per element, so the result is accurate for every rotation, 180-degree turns included.
    """
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4 w^2, 4 x^2, 4 y^2, 4 z^2
    four_sq = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1
    )
    two_abs = four_sq.clamp_min(1e-12).sqrt()  # the floor keeps sqrt's gradient finite
    # Row k holds 4 * q_k * (w, x, y, z).
    candidates = torch.stack(
        [
            torch.stack([four_sq[..., 0], m21 - m12, m02 - m20, m10 - m01], dim=-1),
            torch.stack([m21 - m12, four_sq[..., 1], m10 + m01, m02 + m20], dim=-1),
            torch.stack([m02 - m20, m10 + m01, four_sq[..., 2], m12 + m21], dim=-1),
            torch.stack([m10 - m01, m20 + m02, m21 + m12, four_sq[..., 3]], dim=-1),
        ],
        dim=-2,
    )
    # The largest |q_k| is >= 1/2, so its divisor 2 * two_abs >= 1; the clamp only guards the rest.
    candidates = candidates / (2.0 * two_abs[..., None].clamp_min(0.1))
    best = two_abs.argmax(dim=-1)
    q = torch.gather(candidates, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    return quat_standardize(quat_normalize(q))


def axis_angle_to_quat(rotvec: Tensor) -> Tensor:
    """Unit quaternions of rotation vectors (axis * angle in radians, (...,3))."""
    angle = rotvec.norm(dim=-1, keepdim=True)
    half = 0.5 * angle
    small = angle < _SMALL_ANGLE
    safe_angle = torch.where(small, torch.ones_like(angle), angle)
    # sin(angle/2)/angle, with its Taylor series near zero
    scale = torch.where(small, 0.5 - angle * angle / 48.0, torch.sin(0.5 * safe_angle) / safe_angle)
    return torch.cat([torch.cos(half), rotvec * scale], dim=-1)


def quat_to_axis_angle(q: Tensor) -> Tensor:
    """Rotation vectors (...,3) of unit quaternions, angle in [0, pi]."""
    q = quat_standardize(q)
    w = q[..., :1]
    v = q[..., 1:]
    sin_half = v.norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(sin_half, w)
    small = sin_half < _SMALL_ANGLE
    safe_sin = torch.where(small, torch.ones_like(sin_half), sin_half)
    # angle / sin(angle/2) -> 2 / w near zero (w ~ 1)
    scale = torch.where(small, 2.0 / w.clamp_min(_SMALL_ANGLE) * (1.0 + sin_half * sin_half / 6.0), angle / safe_sin)
    return v * scale


def axis_angle_to_matrix(rotvec: Tensor) -> Tensor:
    return quat_to_matrix(axis_angle_to_quat(rotvec))


def matrix_to_axis_angle(m: Tensor) -> Tensor:
    return quat_to_axis_angle(matrix_to_quat(m))


def matrix_to_6d(m: Tensor) -> Tensor:
    """The 6D rotation form (...,6): column 0 then column 1 of the matrix."""
    return torch.cat([m[..., :, 0], m[..., :, 1]], dim=-1)


def sixd_to_matrix(d6: Tensor, eps: float = 1e-8) -> Tensor:
    """Rotation matrices (...,3,3) from (possibly non-orthonormal) 6D vectors, by Gram-Schmidt."""
    a, b = d6[..., :3], d6[..., 3:]
    c0 = a / a.norm(dim=-1, keepdim=True).clamp_min(eps)
    b = b - (c0 * b).sum(-1, keepdim=True) * c0
    c1 = b / b.norm(dim=-1, keepdim=True).clamp_min(eps)
    c2 = torch.linalg.cross(c0, c1)
    return torch.stack([c0, c1, c2], dim=-1)


def quat_to_6d(q: Tensor) -> Tensor:
    return matrix_to_6d(quat_to_matrix(q))


def sixd_to_quat(d6: Tensor) -> Tensor:
    return matrix_to_quat(sixd_to_matrix(d6))


def _hinge_quat(angle: Tensor, axis: int) -> Tensor:
    half = 0.5 * angle
    zero = torch.zeros_like(angle)
    parts = [torch.cos(half), zero, zero, zero]
    parts[1 + axis] = torch.sin(half)
    return torch.stack(parts, dim=-1)


def euler_xyz_to_quat(angles: Tensor) -> Tensor:
    """Quaternions of three hinge angles (...,3): R = Rx(a) @ Ry(b) @ Rz(c)."""
    a, b, c = angles.unbind(-1)
    return quat_multiply(quat_multiply(_hinge_quat(a, 0), _hinge_quat(b, 1)), _hinge_quat(c, 2))


def matrix_to_euler_xyz(m: Tensor) -> Tensor:
    """Hinge angles (a, b, c) with R = Rx(a) Ry(b) Rz(c); a, c in (-pi, pi], b in [-pi/2, pi/2].

    At gimbal lock (|b| = pi/2) only a + c or a - c is defined: a is set to 0.
    """
    # R[0,2] = sin b, R[1,2] = -sin a cos b, R[2,2] = cos a cos b, R[0,1] = -cos b sin c, R[0,0] = cos b cos c
    cos_b = torch.sqrt(m[..., 0, 0] ** 2 + m[..., 0, 1] ** 2)
    b = torch.atan2(m[..., 0, 2], cos_b)
    locked = cos_b < 1e-6
    a = torch.where(locked, torch.zeros_like(b), torch.atan2(-m[..., 1, 2], m[..., 2, 2]))
    # With cos b = 0 and a = 0: R[1,0] = sin c, R[1,1] = cos c.
    c = torch.where(locked, torch.atan2(m[..., 1, 0], m[..., 1, 1]), torch.atan2(-m[..., 0, 1], m[..., 0, 0]))
    return torch.stack([a, b, c], dim=-1)


def quat_to_euler_xyz(q: Tensor) -> Tensor:
    """Three hinge angles (...,3) of unit quaternions; see matrix_to_euler_xyz."""
    return matrix_to_euler_xyz(quat_to_matrix(q))


def quat_geodesic(q1: Tensor, q2: Tensor) -> Tensor:
    """Angle (radians, in [0, pi]) of the rotation taking q1 to q2; broadcasts."""
    rel = quat_multiply(quat_conjugate(q1), q2)
    return 2.0 * torch.atan2(rel[..., 1:].norm(dim=-1), rel[..., 0].abs())


def matrix_geodesic(m1: Tensor, m2: Tensor) -> Tensor:
    """Angle (radians, in [0, pi]) of the rotation taking m1 to m2; broadcasts."""
    rel = m1.transpose(-1, -2) @ m2
    cos = 0.5 * (rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2] - 1.0)
    skew = torch.stack([rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]], -1)
    return torch.atan2(0.5 * skew.norm(dim=-1), cos)


def quat_slerp(q0: Tensor, q1: Tensor, t: Tensor | float) -> Tensor:
    """Spherical interpolation from q0 (t = 0) to q1 (t = 1) along the shorter arc; broadcasts."""
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)
    if t.dim() > 0:
        t = t[..., None]
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)
    dot = dot.abs().clamp(max=1.0)
    theta = torch.acos(dot)
    sin_theta = torch.sin(theta)
    small = sin_theta < _SMALL_ANGLE
    safe_sin = torch.where(small, torch.ones_like(sin_theta), sin_theta)
    w0 = torch.where(small, 1.0 - t, torch.sin((1.0 - t) * theta) / safe_sin)
    w1 = torch.where(small, t, torch.sin(t * theta) / safe_sin)
    return quat_normalize(w0 * q0 + w1 * q1)
