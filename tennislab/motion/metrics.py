"""The paper's motion-quality metrics (Table 3), as batched functions of joint positions.

Both take positions shaped (..., T, J, 3) in metres, z up, as numpy arrays or torch tensors
(only slicing, arithmetic and reductions over trailing axes are used), and reduce the frame and
point axes, leaving the leading batch axes.

- jitter: mean magnitude of the third time-derivative of the joint positions, in 10^3 m/s^3.
- foot sliding: mean horizontal displacement between adjacent frames of the foot points that
  touch the ground in both frames, in cm. Our skeleton has no mesh, so the foot points are the
  soles under the ankle and toe joints: each joint lowered by its rest-pose height above the
  ground, which puts a flat planted foot at height 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tennislab.humanoid.skeleton import FOOT_JOINTS, BodyShape, rest_positions

CONTACT_HEIGHT_M = 0.02
"""a sole point lower than this above the ground (z = 0) touches it: 2 cm leaves out feet
skimming the court in a swing (3 cm counted those in walking mocap) yet holds the ~1 cm error of
estimating soles from joints"""


def jitter_terms(positions: Any, fps: float) -> Any:
    """|d^3 p / dt^3| (..., T-3, J) in m/s^3, by the forward difference over frames t..t+3."""
    if positions.shape[-3] < 4:
        raise ValueError(f"jitter needs at least 4 frames, got {positions.shape[-3]}")
    p = positions
    d3 = (p[..., 3:, :, :] - 3 * p[..., 2:-1, :, :] + 3 * p[..., 1:-2, :, :] - p[..., :-3, :, :]) * fps**3
    return ((d3**2).sum(-1)) ** 0.5


def jitter(positions: Any, fps: float) -> Any:
    """Mean |d^3 p / dt^3| over frames and joints, in 10^3 m/s^3 (needs T >= 4)."""
    return jitter_terms(positions, fps).mean(-1).mean(-1) / 1000.0


def pelvis_run_terms(root_pos: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal pelvis speed (T-1,) in m/s and acceleration (T-2,) in m/s^2 by frame differences:
    how fast a clip asks a body to run and to stop."""
    velocity = np.diff(np.asarray(root_pos)[:, :2], axis=0) * fps
    return np.linalg.norm(velocity, axis=1), np.linalg.norm(np.diff(velocity, axis=0) * fps, axis=1)


def joint_turn_rates(rotations: np.ndarray, fps: float) -> np.ndarray:
    """(T-1, J-1) rad/s: the angle each joint's local rotation (T, J, 4), wxyz, turns through
    between adjacent frames, times fps; the root (joint 0) is left out. Either sign of a
    quaternion is the same rotation, so the angle is taken from |q_t . q_t+1|."""
    q = np.asarray(rotations, dtype=np.float64)[:, 1:]
    dot = np.abs((q[1:] * q[:-1]).sum(-1)) / (np.linalg.norm(q[1:], axis=-1) * np.linalg.norm(q[:-1], axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0)) * fps


def sole_points(positions: Any, shape: BodyShape = BodyShape()) -> Any:
    """(..., T, 4, 3) sole points under the ankle and toe joints of 24-joint positions."""
    rest_height = rest_positions(shape)[list(FOOT_JOINTS), 2]
    feet = positions[..., list(FOOT_JOINTS), :]
    drop = np.zeros((len(FOOT_JOINTS), 3))
    drop[:, 2] = rest_height
    if not isinstance(feet, np.ndarray):
        import torch

        drop = torch.as_tensor(drop, dtype=feet.dtype, device=feet.device)
    return feet - drop


def foot_slide_terms(points: Any, contact_height: float = CONTACT_HEIGHT_M) -> tuple[Any, Any]:
    """Horizontal displacement (..., T-1, P) between adjacent frames, in metres, and its contact mask
    (the point is below `contact_height` in both frames). Summing both lets datasets pool clips."""
    step = points[..., 1:, :, :2] - points[..., :-1, :, :2]
    displacement = ((step**2).sum(-1)) ** 0.5
    low = points[..., 2] < contact_height
    contact = low[..., 1:, :] & low[..., :-1, :]
    return displacement, contact


def masked(values: Any, mask: Any) -> Any:
    """`values` where `mask`, else 0 (NaN in masked-out entries, e.g. lost frames, stays out)."""
    if isinstance(values, np.ndarray):
        return np.where(mask, values, 0.0)
    import torch

    return torch.where(mask, values, torch.zeros_like(values))


def foot_sliding(positions: Any, shape: BodyShape = BodyShape(), contact_height: float = CONTACT_HEIGHT_M) -> Any:
    """Mean horizontal slide of grounded sole points per frame, in cm (NaN with no contact)."""
    displacement, contact = foot_slide_terms(sole_points(positions, shape), contact_height)
    total = masked(displacement, contact).sum(-1).sum(-1)
    count = contact.sum(-1).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return 100.0 * total / count
