"""Projection, IK and root trajectory on synthetic data made from a known camera and known motion."""

import numpy as np
import pytest
import torch

from tennislab.humanoid.skeleton import JOINT_INDEX, NUM_JOINTS, ankle_height, joint_offsets
from tennislab.kinematics.fk import forward_kinematics, joint_angles_to_rotations
from tennislab.kinematics.rotations import quat_geodesic
from tennislab.video.calibration import look_at_camera
from tennislab.video.ik import JOINT_LANDMARKS, IKConfig, fit_pose, landmarks_in_court_frame
from tennislab.video.projection import camera_centre, camera_rotation, ground_point, pixel_height, project
from tennislab.video.root_trajectory import RootConfig, initial_root, optimise_root

SIZE = (1920, 1080)


def broadcast_P(**kw) -> np.ndarray:
    args = dict(centre=[0.5, -32.0, 9.0], target=[0.0, -6.0, 0.0], focal=3000.0, image_size=SIZE, roll_deg=0.7)
    args.update(kw)
    return look_at_camera(**args).P


def synthetic_motion(T: int, seed: int = 0):
    """A player shuffling sideways behind the baseline, turning and swinging: root (T,3), rotations (T,24,4)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 30.0
    angles = np.zeros((T, NUM_JOINTS - 1, 3))
    base = rng.uniform(-0.4, 0.4, size=(NUM_JOINTS - 1, 3))
    for name in ("L_Knee", "R_Knee"):
        base[JOINT_INDEX[name] - 1] = (-0.6, 0.0, 0.0)
    for name in ("Torso", "Spine", "Chest", "Neck", "L_Thorax", "R_Thorax", "Head", "L_Toe", "R_Toe", "L_Hand", "R_Hand"):
        base[JOINT_INDEX[name] - 1] = 0.0
    angles[:] = base
    angles[:, JOINT_INDEX["R_Shoulder"] - 1, 2] += 0.8 * np.sin(2 * np.pi * 0.8 * t)
    angles[:, JOINT_INDEX["R_Elbow"] - 1, 2] += 0.5 * np.sin(2 * np.pi * 0.8 * t + 1.0)
    yaw = 0.6 * np.sin(2 * np.pi * 0.3 * t)
    root_q = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
    rot = joint_angles_to_rotations(torch.as_tensor(root_q), torch.as_tensor(angles)).numpy()
    # feet on the ground: the lower ankle at standing ankle height
    rel, _ = forward_kinematics(torch.zeros(T, 3, dtype=torch.float64), torch.as_tensor(rot), joint_offsets())
    lowest = rel.numpy()[:, [JOINT_INDEX["L_Ankle"], JOINT_INDEX["R_Ankle"]], 2].min(axis=1)
    root = np.stack([1.5 * np.sin(2 * np.pi * 0.25 * t), -12.0 + 0.5 * t, ankle_height() - lowest], axis=1)
    return root, rot


def fake_mediapipe(joints: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What a perfect pose model would report: 2D landmarks (T,33,3) and hip-centred world landmarks
    (T,33,3) in the virtual camera looking at the player (x right, y down, z away)."""
    T = joints.shape[0]
    world = np.zeros((T, 33, 3))
    for name, ids in JOINT_LANDMARKS.items():
        for i in ids:
            world[:, i] = joints[:, JOINT_INDEX[name]]
    uv = project(np.broadcast_to(P, (T, 3, 4)), world)
    kp = np.concatenate([uv, np.ones((T, 33, 1))], axis=-1)
    hips = 0.5 * (world[:, 23] + world[:, 24])
    R = camera_rotation(P)
    centre = camera_centre(P)
    z = hips - centre
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = R[0] - (z @ R[0])[:, None] * z
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    basis = np.stack([x, np.cross(z, x), z], axis=-1)
    local = np.einsum("nji,nkj->nki", basis, world - hips[:, None])
    return kp, local


def observed_motion(T: int, seed: int):
    """Known motion seen by a known broadcast camera: (root, rotations, joints, cameras, keypoints2d, world landmarks)."""
    root, rot = synthetic_motion(T, seed=seed)
    P = broadcast_P()
    joints, _ = forward_kinematics(torch.as_tensor(root), torch.as_tensor(rot), joint_offsets())
    kp, local = fake_mediapipe(joints.numpy(), P)
    return root, rot, joints.numpy(), np.broadcast_to(P, (T, 3, 4)).copy(), kp, local


def test_ground_point_inverts_projection_and_pixel_height_scales_with_distance():
    P = broadcast_P()
    pts = np.array([[0.0, -11.885], [4.1, -6.4], [-3.0, -15.0]])
    for h in (0.0, 0.08):
        uv = project(P, np.column_stack([pts, np.full(3, h)]))
        np.testing.assert_allclose(ground_point(P, uv, h), pts, atol=1e-8)
    near, far = pixel_height(P, np.array([[0.0, -14.0], [0.0, 10.0]]), 1.85)
    assert near > 1.5 * far > 0


def test_camera_rotation_recovers_the_look_at_rotation():
    cam = look_at_camera(centre=[1.0, -30.0, 8.0], target=[0.0, -5.0, 0.0], focal=2500.0, image_size=SIZE, roll_deg=2.0)
    np.testing.assert_allclose(camera_rotation(cam.P), cam.rotation, atol=1e-9)
    np.testing.assert_allclose(camera_rotation(-3.0 * cam.P), cam.rotation, atol=1e-9)  # scale and sign free


def test_landmarks_return_to_court_axes():
    _, _, joints, cams, kp, local = observed_motion(5, seed=0)
    court = landmarks_in_court_frame(local, kp, cams)
    hips = 0.5 * (joints[:, JOINT_INDEX["L_Hip"]] + joints[:, JOINT_INDEX["R_Hip"]])
    np.testing.assert_allclose(court[:, 15], joints[:, JOINT_INDEX["L_Wrist"]] - hips, atol=1e-5)


def test_ik_recovers_a_known_pose_and_bridges_missing_frames():
    T = 20
    root, rot, joints, cams, kp, local = observed_motion(T, seed=1)
    found = np.ones(T, dtype=bool)
    found[8:11] = False
    local[~found] = np.nan
    res = fit_pose(local, kp, cams, found, cfg=IKConfig(iterations=250))
    assert np.degrees(np.nanmedian(res.direction_error)) < 4.0
    assert np.isnan(res.direction_error[~found]).all()
    # pelvis orientation (heading) recovered, also in the frames without data
    err = np.degrees(quat_geodesic(torch.as_tensor(res.rotations[:, 0]), torch.as_tensor(rot[:, 0])).numpy())
    assert np.median(err) < 10.0 and err.max() < 25.0
    fitted, _ = forward_kinematics(torch.as_tensor(root), torch.as_tensor(res.rotations), joint_offsets())
    wrist_err = np.linalg.norm(fitted.numpy()[:, JOINT_INDEX["R_Wrist"]] - joints[:, JOINT_INDEX["R_Wrist"]], axis=-1)
    assert np.median(wrist_err) < 0.12


def test_root_optimisation_recovers_the_trajectory_from_2d():
    T = 30
    root, rot, _, cams, kp, _ = observed_motion(T, seed=2)
    kp[..., :2] += np.random.default_rng(0).normal(0, 1.0, size=kp[..., :2].shape)  # 1 px keypoint noise
    found = np.ones(T, dtype=bool)
    found[12] = False
    start = initial_root(rot, kp, cams, found)
    assert np.median(np.linalg.norm(start[:, :2] - root[:, :2], axis=1)) < 0.5
    res = optimise_root(rot, kp, cams, found, 30.0, cfg=RootConfig(iterations=300, refine_pose=False))
    err = np.linalg.norm(res.root_pos - root, axis=1)
    assert np.median(err) < 0.1, err
    assert np.nanmedian(res.reprojection_px) < 2.5
    # garbage where not found must not leak in: the bridged frame is close to its neighbours
    assert err[12] < 0.2


def test_fit_refuses_a_clip_without_detections():
    with pytest.raises(ValueError):
        fit_pose(np.full((4, 33, 3), np.nan), np.full((4, 33, 3), np.nan), np.full((4, 3, 4), np.nan), np.zeros(4, bool))
