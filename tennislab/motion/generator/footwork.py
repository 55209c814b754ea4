"""Feet and pelvis: footstep plans, swing-foot arcs, reach-limited pelvis height and leg IK.

A foot is either planted (fixed position and heading: it cannot slide) or swinging between two
plants along a lifted arc. The legs are then solved analytically for every frame so that each
ankle sits exactly where its foot says, the knee pointing over the toes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.ndimage import maximum_filter1d, uniform_filter1d

from tennislab.humanoid.skeleton import JOINT_INDEX

LEG_REACH = 0.97
"""fraction of the hip-to-ankle length a leg may stretch to (a knee never fully locks)"""


@dataclasses.dataclass(frozen=True)
class Plant:
    """A foot put down at `land` (s) and picked up at `lift` (s) (inf: stays down)."""

    foot: int
    """0 left, 1 right"""
    land: float
    lift: float
    xy: tuple[float, float]
    yaw: float
    """heading of the toes, radians, 0 = +y, > 0 toward -x"""


def min_jerk(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Rest-to-rest quintic blends between keyed values (K,) or (K, D) at sorted `times`, sampled at t."""
    times = np.asarray(times, dtype=float)
    values = np.asarray(values, dtype=float)
    idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2) if len(times) > 1 else np.zeros(len(t), int)
    if len(times) == 1:
        return np.repeat(values[:1], len(t), axis=0)
    t0, t1 = times[idx], times[idx + 1]
    s = np.clip((t - t0) / np.maximum(t1 - t0, 1e-9), 0.0, 1.0)
    blend = s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
    if values.ndim == 2:
        blend = blend[:, None]
    return values[idx] + (values[idx + 1] - values[idx]) * blend


def foot_tracks(plants: list[Plant], t: np.ndarray, ankle_height: float, lift_height: float = 0.1):
    """Per-frame ankle targets (2, T, 3), toe headings (2, T) and planted masks (2, T).

    Between two plants of a foot the ankle follows a smooth arc `lift_height` high (lower for
    short steps); before the first plant and after the last the foot stays where it is.
    """
    n = len(t)
    pos = np.zeros((2, n, 3))
    yaw = np.zeros((2, n))
    planted = np.zeros((2, n), dtype=bool)
    for foot in (0, 1):
        seq = sorted((p for p in plants if p.foot == foot), key=lambda p: p.land)
        if not seq:
            raise ValueError(f"foot {foot} has no plant")
        lands = np.array([p.land for p in seq])
        lifts = np.array([p.lift for p in seq])
        xy = np.array([p.xy for p in seq])
        yaws = np.unwrap(np.array([p.yaw for p in seq]))
        k = np.clip(np.searchsorted(lands, t, side="right") - 1, 0, len(seq) - 1)
        down = (t < lifts[k]) | (t < lands[0])
        before = t < lands[0]
        k_prev = np.where(before, 0, k)
        k_next = np.minimum(k_prev + 1, len(seq) - 1)
        s = np.clip((t - lifts[k_prev]) / np.maximum(lands[k_next] - lifts[k_prev], 1e-9), 0.0, 1.0)
        blend = s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
        swing_xy = xy[k_prev] + (xy[k_next] - xy[k_prev]) * blend[:, None]
        step = np.linalg.norm(xy[k_next] - xy[k_prev], axis=1)
        height = np.minimum(lift_height, 0.04 + 0.15 * step) * np.sin(np.pi * s) ** 2
        swing_yaw = yaws[k_prev] + (yaws[k_next] - yaws[k_prev]) * blend
        pos[foot, :, :2] = np.where(down[:, None], xy[k_prev], swing_xy)
        pos[foot, :, 2] = ankle_height + np.where(down, 0.0, height)
        yaw[foot] = np.where(down, yaws[k_prev], swing_yaw)
        planted[foot] = down
    return pos, yaw, planted


def _rz(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros(yaw.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1], out[..., 2, 2] = c, -s, s, c, 1.0
    return out


def axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) by `angle` (...,) about the unit `axis` (3,) (Rodrigues)."""
    k = np.asarray(axis, dtype=float)
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    a = np.asarray(angle, dtype=float)[..., None, None]
    return np.eye(3) + np.sin(a) * cross + (1.0 - np.cos(a)) * (cross @ cross)


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _frame(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Orthonormal frame (..., 3, 3) with column 0 along `first` and column 1 toward `second`."""
    a = _normalize(first)
    b = _normalize(second - (second * a).sum(-1, keepdims=True) * a)
    return np.stack([a, b, np.cross(a, b)], axis=-1)


def two_bone_ik(base, parent_rot, upper, lower, hinge, bend_sign, target, pole, max_reach=LEG_REACH):
    """Analytic two-bone IK: local rotations of the upper joint (T, 3, 3) and of the hinge (T, 3, 3).

    base (T, 3): the upper joint's world position; parent_rot (T, 3, 3): its parent's world
    rotation; upper (3,): the hinge joint's offset in the upper frame; lower (T, 3) or (3,): the end
    point in the hinge frame; hinge (3,): the hinge axis; bend_sign: which way it bends; target
    (T, 3): where the end point must go; pole (T, 3): world direction the hinge axis should face
    (it is made perpendicular to base->target). Targets beyond `max_reach` of the chain's length
    are pulled in (the only case the end point misses).
    """
    k = np.asarray(hinge, dtype=float)
    upper = np.asarray(upper, dtype=float)
    lower = np.broadcast_to(np.asarray(lower, dtype=float), target.shape)
    lu, ll = np.linalg.norm(upper), np.linalg.norm(lower, axis=-1)
    to_target = target - base
    dist = np.clip(np.linalg.norm(to_target, axis=-1), np.abs(lu - ll) + 1e-3, max_reach * (lu + ll))
    # |u + R_k(t) l|^2 = lu^2 + ll^2 + 2 [(u.k)(l.k) + |u_p||l_p| cos(t + phi)], u_p, l_p ⟂ k.
    u_p = upper - (upper @ k) * k
    l_p = lower - (lower @ k)[..., None] * k
    r = np.linalg.norm(u_p) * np.linalg.norm(l_p, axis=-1)
    phi = np.arctan2(np.cross(u_p, l_p) @ k, l_p @ u_p)
    cos_term = ((dist**2 - lu**2 - ll**2) / 2.0 - (upper @ k) * (lower @ k)) / np.maximum(r, 1e-9)
    angle = bend_sign * np.arccos(np.clip(cos_term, -1.0, 1.0)) - phi
    angle = (angle + np.pi) % (2 * np.pi) - np.pi
    hinge_rot = axis_rotation(k, angle)
    chain = upper + np.einsum("tij,tj->ti", hinge_rot, lower)
    rest_frame = _frame(chain, np.broadcast_to(k, chain.shape))
    world_frame = _frame(to_target, pole)
    upper_world = world_frame @ np.swapaxes(rest_frame, -1, -2)
    return np.swapaxes(parent_rot, -1, -2) @ upper_world, hinge_rot


def leg_length(offsets: np.ndarray, side: str) -> float:
    return float(np.linalg.norm(offsets[JOINT_INDEX[f"{side}_Knee"]]) + np.linalg.norm(offsets[JOINT_INDEX[f"{side}_Ankle"]]))


def leg_ik(hip: np.ndarray, pelvis_rot: np.ndarray, ankle: np.ndarray, foot_yaw: np.ndarray, offsets: np.ndarray, side: str):
    """Local rotation matrices (hip, knee, ankle) (T, 3, 3) that put the ankle at `ankle` (T, 3).

    The knee flexes about its x axis, facing the foot's right so it points over the toes; the
    ankle keeps the foot flat with heading `foot_yaw`.
    """
    toes = _rz(foot_yaw)
    hip_local, knee_rot = two_bone_ik(
        hip, pelvis_rot, offsets[JOINT_INDEX[f"{side}_Knee"]], offsets[JOINT_INDEX[f"{side}_Ankle"]],
        np.array([1.0, 0.0, 0.0]), -1.0, ankle, toes[..., :, 0],
    )
    thigh_world = pelvis_rot @ hip_local
    ankle_local = np.swapaxes(thigh_world @ knee_rot, -1, -2) @ toes
    return hip_local, knee_rot, ankle_local


def reach_limited_height(nominal: np.ndarray, limit: np.ndarray, fps: float, window_s: float = 0.24) -> np.ndarray:
    """Pelvis height: the nominal profile, lowered smoothly wherever a planted leg could not reach.

    The shortfall is spread (running maximum) before it is smoothed, so the result never rises
    above the limit, and frames far from any shortfall keep the nominal height exactly.
    """
    width = max(3, int(round(window_s * fps)) | 1)
    shortfall = maximum_filter1d(np.maximum(nominal - limit, 0.0), size=width, mode="nearest")
    return nominal - uniform_filter1d(shortfall, size=width // 2 | 1, mode="nearest")
