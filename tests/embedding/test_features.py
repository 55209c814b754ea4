import numpy as np
import torch

from tennislab.embedding.features import (
    JOINT_VEL,
    POSE_DIM,
    ROOT_VEL,
    Normalizer,
    feature_positions,
    features_to_pose,
    pose_features,
)
from tennislab.humanoid.skeleton import joint_offsets
from tennislab.kinematics.fk import forward_kinematics
from tennislab.kinematics.rotations import quat_geodesic


def _clip_tensors(make_rally, seed=0):
    clip = make_rally(seed, frames=30)
    return clip, torch.as_tensor(clip.root_pos), torch.as_tensor(clip.rotations), joint_offsets(clip.shape)


def test_layout_is_the_original_288():
    assert POSE_DIM == 3 + 3 + 69 + 69 + 24 * 6


def test_features_decode_back_to_the_pose(make_rally):
    clip, root, rot, offsets = _clip_tensors(make_rally)
    f = pose_features(root, rot, offsets, clip.fps)
    assert f.shape == (29, POSE_DIM)
    decoded_root, decoded_rot = features_to_pose(f, None, clip.fps)
    assert torch.allclose(decoded_root, root[1:])
    assert quat_geodesic(decoded_rot, rot[1:]).max() < 1e-6
    positions, _ = forward_kinematics(root, rot, offsets)
    assert torch.allclose(feature_positions(f), positions[1:], atol=1e-9)


def test_velocities_are_backward_differences_in_court_axes(make_rally):
    clip, root, rot, offsets = _clip_tensors(make_rally, 1)
    f = pose_features(root, rot, offsets, clip.fps)
    positions, _ = forward_kinematics(root, rot, offsets)
    assert torch.allclose(f[:, ROOT_VEL], (root[1:] - root[:-1]) * clip.fps)
    body_vel = (positions[1:, 1:] - positions[:-1, 1:]) * clip.fps
    assert torch.allclose(f[:, JOINT_VEL].reshape(-1, 23, 3), body_vel, atol=1e-9)


def test_root_blends_position_and_integrated_velocity(make_rally):
    clip, root, rot, offsets = _clip_tensors(make_rally, 2)
    f = pose_features(root, rot, offsets, clip.fps)
    shifted = f.clone()
    shifted[:, :3] += 0.1  # a root-position error the velocity does not share
    decoded, _ = features_to_pose(shifted[1:], root[1:-1], clip.fps)
    assert torch.allclose(decoded, root[2:] + 0.05)


def test_batched_features_match_one_clip_at_a_time(make_rally):
    clips = [_clip_tensors(make_rally, s) for s in range(2)]
    root = torch.stack([c[1] for c in clips])
    rot = torch.stack([c[2] for c in clips])
    f = pose_features(root, rot, clips[0][3], 30.0)
    assert torch.allclose(f[1], pose_features(clips[1][1], clips[1][2], clips[0][3], 30.0))


def test_normalizer_round_trip_and_floor():
    x = torch.randn(50, 4) * torch.tensor([1.0, 5.0, 0.0, 2.0]) + 3.0
    n = Normalizer.fit(x)
    assert n.std[2] == Normalizer.MIN_STD
    assert torch.allclose(n.denormalize(n.normalize(x)), x, atol=1e-5)
    assert torch.allclose(n.normalize(x)[:, [0, 1, 3]].std(0), torch.ones(3), atol=1e-4)
    restored = Normalizer.from_state_dict(n.state_dict())
    assert np.allclose(restored.mean.numpy(), n.mean.numpy())
