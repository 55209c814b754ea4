"""Pinhole projection helpers for 3x4 court-to-pixel matrices, batched over frames and points."""

from __future__ import annotations

import numpy as np


def project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Pixels (..., N, 2) of court points X (..., N, 3) through cameras P (..., 3, 4); NaN for
    points behind the camera, which have no pixel."""
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        return project(P, X[None])[..., 0, :]
    Xh = np.concatenate([X, np.ones(X.shape[:-1] + (1,))], axis=-1)
    x = np.einsum("...ij,...nj->...ni", P, Xh)
    depth = x[..., 2:3]
    return x[..., :2] / np.where(depth > 1e-9, depth, np.nan)


def ground_point(P: np.ndarray, uv: np.ndarray, height: float | np.ndarray = 0.0) -> np.ndarray:
    """Court xy (..., 2) where the ray through pixel uv (..., 2) meets the plane z = height.

    The plane z = h maps to the image by the homography [p1, p2, p4 + h p3]; inverting it gives
    the ground point without forming a ray.
    """
    height = np.asarray(height, dtype=float)
    H = np.stack([P[..., 0], P[..., 1], P[..., 3] + height[..., None] * P[..., 2]], axis=-1)
    rhs = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)
    xyw = np.linalg.solve(H, rhs[..., None])[..., 0]
    return xyw[..., :2] / xyw[..., 2:3]


def camera_centre(P: np.ndarray) -> np.ndarray:
    """Camera centres (..., 3) in court coordinates: the null vector of P."""
    M, p4 = P[..., :3], P[..., 3]
    return -np.linalg.solve(M, p4[..., None])[..., 0]


def pixel_height(P: np.ndarray, ground_xy: np.ndarray, height_m: float) -> np.ndarray:
    """Image height in pixels (...) of an upright segment of `height_m` standing on ground_xy (..., 2)."""
    foot = np.concatenate([ground_xy, np.zeros(ground_xy.shape[:-1] + (1,))], axis=-1)
    head = foot + np.array([0.0, 0.0, height_m])
    uv = project(P, np.stack([foot, head], axis=-2))
    return np.linalg.norm(uv[..., 1, :] - uv[..., 0, :], axis=-1)


def camera_rotation(P: np.ndarray) -> np.ndarray:
    """World-to-camera rotations (..., 3, 3) of cameras P = K [R | t] (RQ decomposition, K > 0 diag).

    Camera axes: x to the image right, y down, z along the optical axis.
    """
    M = P[..., :3]
    # RQ via QR of the row-reversed transpose.
    flip = np.eye(3)[::-1]
    q, r = np.linalg.qr((flip @ M).swapaxes(-1, -2))
    R = flip @ q.swapaxes(-1, -2)
    K = flip @ r.swapaxes(-1, -2) @ flip
    signs = np.sign(np.diagonal(K, axis1=-2, axis2=-1))
    R = signs[..., :, None] * R
    det = np.linalg.det(R)
    return R * np.sign(det)[..., None, None]
