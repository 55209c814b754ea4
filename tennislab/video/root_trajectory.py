"""Global root trajectory in court coordinates (after GLAMR's global optimisation).

Start: the ankles' midpoint in the image, cast onto the ground plane at ankle height through the
camera, places the body; the root follows from the fitted pose. Then the root positions of all frames
(and, lightly, the joint angles) are optimised together so that the 3D joints reproject onto the 2D
keypoints, with a penalty on root acceleration (smooth, physically plausible paths), a soft ground
contact for the lower foot, and a pull toward the IK pose so the 2D term cannot bend the body
into something the 3D landmarks ruled out.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from tennislab.humanoid.skeleton import JOINT_INDEX, BodyShape, ankle_height, joint_offsets
from tennislab.kinematics.fk import forward_kinematics, joint_angles_to_rotations, rotations_to_joint_angles
from tennislab.video.ik import MAPPED_JOINTS, landmarks_to_joints, minimise
from tennislab.video.player_track import ankle_ground_point

_ANKLES = (JOINT_INDEX["L_Ankle"], JOINT_INDEX["R_Ankle"])


@dataclasses.dataclass(frozen=True)
class RootConfig:
    iterations: int = 300
    learning_rate: float = 0.02
    accel_weight: float = 1e-3
    """weight of squared root acceleration (m/s^2)^2 against squared pixel error / pixel_scale^2"""
    pixel_scale: float = 10.0
    """pixel error at which the robust (Cauchy) reprojection loss starts to flatten"""
    ground_weight: float = 50.0
    """weight of the lower ankle's squared distance (m) from its standing height"""
    pose_weight: float = 0.3
    """pull of the joint angles toward the IK solution (radians^2)"""
    refine_pose: bool = True
    """also adjust the joint rotations (not only the root) to the 2D keypoints"""
    min_confidence: float = 0.3


@dataclasses.dataclass
class RootResult:
    root_pos: np.ndarray
    """(T, 3) pelvis position in the court frame"""
    rotations: np.ndarray
    """(T, 24, 4) local rotations after refinement"""
    initial_root_pos: np.ndarray
    """(T, 3) root from the ankles' ground point alone (before optimisation)"""
    reprojection_px: np.ndarray
    """(T,) confidence-weighted mean pixel error of the mapped joints (NaN where no keypoints)"""


def _project_torch(P: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    x = torch.einsum("tij,tnj->tni", P[..., :3], X) + P[:, None, :, 3]
    return x[..., :2] / x[..., 2:3].clamp_min(1e-6)


def _interpolate(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Linear interpolation over unknown frames (held constant past the ends)."""
    t = np.arange(len(values))
    return np.stack([np.interp(t, t[known], values[known, k]) for k in range(values.shape[1])], axis=1)


def initial_root(rotations: np.ndarray, keypoints2d: np.ndarray, cameras: np.ndarray, found: np.ndarray,
                 shape: BodyShape = BodyShape()) -> np.ndarray:
    """Root positions (T, 3) that put the fitted pose's ankles over the ankles' ground point.

    The lower ankle stands at ankle height; frames without a detection are interpolated.
    """
    offsets = torch.as_tensor(joint_offsets(shape))
    rot = torch.as_tensor(rotations)
    with torch.no_grad():
        rel, _ = forward_kinematics(torch.zeros(rot.shape[0], 3, dtype=rot.dtype), rot, offsets)
    rel = rel.numpy()
    ok = found & np.isfinite(cameras.reshape(len(found), -1)).all(axis=1)
    if not ok.any():
        raise ValueError("no frame with both a camera and a detected player")
    h = ankle_height(shape)
    ground = ankle_ground_point(cameras[ok], keypoints2d[ok], h)
    rel_ankles = rel[ok][:, list(_ANKLES)]
    root = np.zeros((len(found), 3))
    root[ok, :2] = ground - rel_ankles[..., :2].mean(axis=1)
    root[ok, 2] = h - rel_ankles[..., 2].min(axis=1)
    return _interpolate(root, ok)


def optimise_root(rotations: np.ndarray, keypoints2d: np.ndarray, cameras: np.ndarray, found: np.ndarray, fps: float,
                  shape: BodyShape = BodyShape(), cfg: RootConfig = RootConfig()) -> RootResult:
    """Smooth root trajectory (and refined pose) minimising the 2D reprojection error of the joints."""
    T = rotations.shape[0]
    root0 = initial_root(rotations, keypoints2d, cameras, found, shape)
    dtype = torch.float32
    has_cam = np.isfinite(cameras.reshape(T, -1)).all(axis=1)
    P = torch.as_tensor(np.where(has_cam[:, None, None], cameras, 0.0), dtype=dtype)
    kp = landmarks_to_joints(np.nan_to_num(keypoints2d))
    conf = np.where(found[:, None] & has_cam[:, None] & (kp[..., 2] >= cfg.min_confidence), kp[..., 2], 0.0)
    target = torch.as_tensor(kp[..., :2], dtype=dtype)
    weight = torch.as_tensor(conf, dtype=dtype)
    offsets = torch.as_tensor(joint_offsets(shape), dtype=dtype)

    root_q0, angles0 = rotations_to_joint_angles(torch.as_tensor(rotations, dtype=dtype))
    angles_ik = angles0.detach()
    angles = angles_ik.clone().requires_grad_(cfg.refine_pose)
    root = torch.as_tensor(root0, dtype=dtype).clone().requires_grad_(True)
    mapped = list(MAPPED_JOINTS)
    h = float(ankle_height(shape))
    norm = weight.sum().clamp_min(1.0)

    def joints() -> torch.Tensor:
        pos, _ = forward_kinematics(root, joint_angles_to_rotations(root_q0, angles), offsets)
        return pos

    def loss_fn() -> torch.Tensor:
        pos = joints()
        err2 = ((_project_torch(P, pos[:, mapped]) - target) ** 2).sum(-1) / cfg.pixel_scale**2
        loss = (weight * torch.log1p(err2)).sum() / norm
        lower = torch.minimum(pos[:, _ANKLES[0], 2], pos[:, _ANKLES[1], 2])
        loss = loss + cfg.ground_weight * ((lower - h) ** 2).mean()
        if T >= 3:
            accel = (root[2:] - 2 * root[1:-1] + root[:-2]) * fps**2
            loss = loss + cfg.accel_weight * (accel**2).sum(-1).mean()
        if cfg.refine_pose:
            loss = loss + cfg.pose_weight * ((angles - angles_ik) ** 2).sum((1, 2)).mean()
        return loss

    minimise([root] + ([angles] if cfg.refine_pose else []), loss_fn, cfg.iterations, cfg.learning_rate)

    with torch.no_grad():
        pos = joints()
        px = (_project_torch(P, pos[:, mapped]) - target).norm(dim=-1)
        reproj = (weight * px).sum(1) / weight.sum(1).clamp_min(1e-9)
        rot = joint_angles_to_rotations(root_q0, angles)
    reproj = reproj.numpy().astype(np.float64)
    reproj[weight.sum(1).numpy() == 0] = np.nan
    return RootResult(root_pos=root.detach().numpy().astype(np.float64), rotations=rot.numpy().astype(np.float64),
                      initial_root_pos=root0, reprojection_px=reproj)
