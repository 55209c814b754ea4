"""3D pose: fit the humanoid's joint rotations to mediapipe's 3D world landmarks (regularised IK).

mediapipe's world landmarks are metric and hip-centred but expressed in the frame of a camera
looking straight at the crop. They are turned into the court frame through the calibrated camera
(the viewing ray to the player gives the virtual camera's axis), then the 24-joint skeleton is fit
to them, all frames at once, in torch. The data term compares bone *directions* (the player's
limb lengths differ from our body's); the regularisers keep unobserved joints (spine, thorax, neck)
near rest, knees hinge-like, and the motion smooth in time, which also bridges frames where the
player was not found.
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import Callable, Iterator

import numpy as np
import torch

from tennislab.humanoid.skeleton import JOINT_INDEX, NUM_JOINTS, BodyShape, joint_offsets
from tennislab.kinematics.fk import forward_kinematics, joint_angles_to_rotations
from tennislab.kinematics.rotations import matrix_to_quat, matrix_to_6d, sixd_to_matrix
from tennislab.video.projection import camera_rotation

# Our joints and the mediapipe landmarks that locate them (averaged where several).
JOINT_LANDMARKS: dict[str, tuple[int, ...]] = {
    "L_Hip": (23,), "R_Hip": (24,), "L_Knee": (25,), "R_Knee": (26,),
    "L_Ankle": (27,), "R_Ankle": (28,), "L_Toe": (31,), "R_Toe": (32,),
    "L_Shoulder": (11,), "R_Shoulder": (12,), "L_Elbow": (13,), "R_Elbow": (14,),
    "L_Wrist": (15,), "R_Wrist": (16,), "L_Hand": (17, 19), "R_Hand": (18, 20),
    "Head": (7, 8),
}
MAPPED_JOINTS: tuple[int, ...] = tuple(JOINT_INDEX[n] for n in JOINT_LANDMARKS)

# Segments whose direction the fit matches: (from joint, to joint) among the mapped joints.
_SEGMENTS = (
    ("L_Hip", "R_Hip"), ("L_Shoulder", "R_Shoulder"),
    ("L_Hip", "L_Knee"), ("L_Knee", "L_Ankle"), ("L_Ankle", "L_Toe"),
    ("R_Hip", "R_Knee"), ("R_Knee", "R_Ankle"), ("R_Ankle", "R_Toe"),
    ("L_Shoulder", "L_Elbow"), ("L_Elbow", "L_Wrist"), ("L_Wrist", "L_Hand"),
    ("R_Shoulder", "R_Elbow"), ("R_Elbow", "R_Wrist"), ("R_Wrist", "R_Hand"),
    ("L_Hip", "L_Shoulder"), ("R_Hip", "R_Shoulder"),
    ("L_Shoulder", "Head"), ("R_Shoulder", "Head"),
)
SEGMENTS = np.array([(JOINT_INDEX[a], JOINT_INDEX[b]) for a, b in _SEGMENTS])

# Joints no landmark pins down: pulled toward rest (angles[j - 1] are joint j's hinges).
_UNOBSERVED = ("Torso", "Spine", "Chest", "Neck", "L_Thorax", "R_Thorax", "Head", "L_Toe", "R_Toe", "L_Hand", "R_Hand")


@dataclasses.dataclass(frozen=True)
class IKConfig:
    iterations: int = 200
    learning_rate: float = 0.07
    smooth_weight: float = 2.0
    """weight of squared joint-angle accelerations (radians per frame^2)"""
    velocity_weight: float = 0.2
    """weight of squared joint-angle velocities (radians per frame)"""
    rest_weight: float = 0.02
    """pull of every hinge toward zero"""
    unobserved_weight: float = 0.5
    """extra pull toward zero of the joints no landmark sees (spine, thorax, neck, head, toes, hands)"""
    knee_weight: float = 5.0
    """penalty on knee rotation about anything but its flexion (x) axis"""
    min_visibility: float = 0.3
    """landmarks below this visibility do not count"""


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run a block with n torch intra-op threads (restored after).

    The fits below are chains of small per-joint ops over a few hundred frames: handing them to a
    second thread costs more than it saves (one thread was ~6x cheaper in CPU and wall time on the
    shared 2-core machine, FK + backward for 125 and 1,800 frames).
    """
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def minimise(params: list[torch.Tensor], loss_fn: Callable[[], torch.Tensor], iterations: int, learning_rate: float) -> None:
    """Adam on `params` for a fixed number of steps, single-threaded (see torch_threads)."""
    opt = torch.optim.Adam(params, lr=learning_rate)
    with torch_threads(1):
        for _ in range(iterations):
            opt.zero_grad()
            loss_fn().backward()
            opt.step()


def landmarks_to_joints(values: np.ndarray) -> np.ndarray:
    """Per-joint values (..., len(JOINT_LANDMARKS), C) averaged from landmark values (..., 33, C)."""
    return np.stack([values[..., list(ids), :].mean(axis=-2) for ids in JOINT_LANDMARKS.values()], axis=-2)


def landmarks_in_court_frame(world_landmarks: np.ndarray, keypoints2d: np.ndarray, cameras: np.ndarray) -> np.ndarray:
    """mediapipe world landmarks (T, 33, 3) rotated into court axes (still hip-centred, metres).

    mediapipe's frame is a virtual camera whose optical axis runs through the player: its z is the
    viewing ray to the hips, its x the real camera's x made orthogonal to it, y = z cross x.
    """
    T = world_landmarks.shape[0]
    out = np.full_like(world_landmarks, np.nan)
    ok = np.isfinite(cameras.reshape(T, -1)).all(axis=1) & np.isfinite(world_landmarks.reshape(T, -1)).all(axis=1)
    if not ok.any():
        return out
    P = cameras[ok]
    R = camera_rotation(P)
    hips = 0.5 * (keypoints2d[ok, 23, :2] + keypoints2d[ok, 24, :2])
    ray = np.linalg.solve(P[:, :, :3], np.concatenate([hips, np.ones((len(P), 1))], axis=1)[..., None])[..., 0]
    ray *= np.sign(np.einsum("ni,ni->n", ray, R[:, 2]))[:, None]  # point away from the camera
    z = ray / np.linalg.norm(ray, axis=1, keepdims=True)
    x = R[:, 0] - np.einsum("ni,ni->n", R[:, 0], z)[:, None] * z
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    basis = np.stack([x, y, z], axis=-1)  # columns: virtual camera axes in court coordinates
    out[ok] = np.einsum("nij,nkj->nki", basis, world_landmarks[ok])
    return out


def _initial_root_orientation(targets: np.ndarray) -> np.ndarray:
    """Pelvis rotations (T, 3, 3) from the hips' and shoulders' lines (rest pose faces +y, right +x)."""
    ix = {n: i for i, n in enumerate(JOINT_LANDMARKS)}
    right = (targets[:, ix["R_Hip"]] - targets[:, ix["L_Hip"]]) + (targets[:, ix["R_Shoulder"]] - targets[:, ix["L_Shoulder"]])
    up = 0.5 * (targets[:, ix["L_Shoulder"]] + targets[:, ix["R_Shoulder"]] - targets[:, ix["L_Hip"]] - targets[:, ix["R_Hip"]])
    right = right / np.maximum(np.linalg.norm(right, axis=1, keepdims=True), 1e-9)
    up = up - np.einsum("ni,ni->n", up, right)[:, None] * right
    up = up / np.maximum(np.linalg.norm(up, axis=1, keepdims=True), 1e-9)
    forward = np.cross(up, right)
    return np.stack([right, forward, up], axis=-1)


def _fill_gaps(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Values (T, ...) with unknown frames copied from the nearest known frame."""
    idx = np.flatnonzero(known)
    nearest = idx[np.clip(np.searchsorted(idx, np.arange(len(known))), 0, len(idx) - 1)]
    prev = idx[np.clip(np.searchsorted(idx, np.arange(len(known))) - 1, 0, len(idx) - 1)]
    t = np.arange(len(known))
    pick = np.where(np.abs(prev - t) < np.abs(nearest - t), prev, nearest)
    return values[pick]


@dataclasses.dataclass
class IKResult:
    rotations: np.ndarray
    """(T, 24, 4) local joint rotations (w, x, y, z); joint 0 the pelvis in the court frame"""
    direction_error: np.ndarray
    """(T,) mean angle in radians between fitted and observed segment directions (NaN: no data)"""


def _segment_directions(points: torch.Tensor) -> torch.Tensor:
    seg = points[..., SEGMENTS[:, 1], :] - points[..., SEGMENTS[:, 0], :]
    return seg / seg.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def fit_pose(world_landmarks: np.ndarray, keypoints2d: np.ndarray, cameras: np.ndarray, found: np.ndarray,
             shape: BodyShape = BodyShape(), cfg: IKConfig = IKConfig()) -> IKResult:
    """Joint rotations of every frame fit to the landmarks of the frames where `found`.

    world_landmarks (T, 33, 3) and keypoints2d (T, 33, 3) come from the player track; cameras
    (T, 3, 4). Frames not found are filled by the smoothness terms.
    """
    T = world_landmarks.shape[0]
    if not found.any():
        raise ValueError("no frame with a detected player to fit")
    court = landmarks_in_court_frame(world_landmarks, keypoints2d, cameras)
    usable = found & np.isfinite(court.reshape(T, -1)).all(axis=1)
    targets = np.zeros((T, len(JOINT_LANDMARKS), 3))
    targets[usable] = landmarks_to_joints(court[usable])
    vis = np.zeros((T, len(JOINT_LANDMARKS)))
    vis[usable] = landmarks_to_joints(keypoints2d[usable, :, 2:3])[..., 0]
    vis = np.where(vis >= cfg.min_visibility, vis, 0.0)

    # Targets indexed like our 24 joints, so segment directions come out the same way for both.
    full = np.zeros((T, NUM_JOINTS, 3))
    full[:, list(MAPPED_JOINTS)] = targets
    full_vis = np.zeros((T, NUM_JOINTS))
    full_vis[:, list(MAPPED_JOINTS)] = vis
    dtype = torch.float32
    target_dirs = _segment_directions(torch.as_tensor(full, dtype=dtype))
    seg_weight = torch.as_tensor(np.minimum(full_vis[:, SEGMENTS[:, 0]], full_vis[:, SEGMENTS[:, 1]]), dtype=dtype)

    root0 = _fill_gaps(_initial_root_orientation(targets), usable)
    root6 = matrix_to_6d(torch.as_tensor(root0, dtype=dtype)).clone().requires_grad_(True)
    angles = torch.zeros((T, NUM_JOINTS - 1, 3), dtype=dtype, requires_grad=True)
    offsets = torch.as_tensor(joint_offsets(shape), dtype=dtype)
    zero_root = torch.zeros((T, 3), dtype=dtype)

    rest_w = torch.full((NUM_JOINTS - 1, 3), cfg.rest_weight, dtype=dtype)
    for name in _UNOBSERVED:
        rest_w[JOINT_INDEX[name] - 1] += cfg.unobserved_weight
    for name in ("L_Knee", "R_Knee"):
        rest_w[JOINT_INDEX[name] - 1, 1:] += cfg.knee_weight

    def rotations() -> torch.Tensor:
        return joint_angles_to_rotations(matrix_to_quat(sixd_to_matrix(root6)), angles)

    norm = seg_weight.sum().clamp_min(1.0)

    def loss_fn() -> torch.Tensor:
        pos, _ = forward_kinematics(zero_root, rotations(), offsets)
        dirs = _segment_directions(pos)
        loss = (seg_weight * ((dirs - target_dirs) ** 2).sum(-1)).sum() / norm
        loss = loss + (rest_w * angles**2).mean(dim=0).sum() / (NUM_JOINTS - 1)
        if T >= 3:
            params = torch.cat([angles.reshape(T, -1), root6], dim=1)
            loss = loss + cfg.smooth_weight * ((params[2:] - 2 * params[1:-1] + params[:-2]) ** 2).sum(1).mean()
            loss = loss + cfg.velocity_weight * ((params[1:] - params[:-1]) ** 2).sum(1).mean()
        return loss

    minimise([root6, angles], loss_fn, cfg.iterations, cfg.learning_rate)

    with torch.no_grad():
        rot = rotations()
        pos, _ = forward_kinematics(zero_root, rot, offsets)
        cos = (_segment_directions(pos) * target_dirs).sum(-1).clamp(-1.0, 1.0)
        angle = torch.arccos(cos)
        w = seg_weight
        err = (w * angle).sum(1) / w.sum(1).clamp_min(1e-9)
    err = err.double().numpy()
    err[~usable] = np.nan
    return IKResult(rotations=rot.double().numpy(), direction_error=err)
