import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from tennislab.humanoid.skeleton import NUM_JOINTS, PARENTS, BodyShape, joint_offsets, rest_positions_from_offsets
from tennislab.kinematics import fk
from tennislab.kinematics.rotations import quat_geodesic, quat_normalize


def _random_pose(batch: tuple[int, ...], seed: int = 0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    root = torch.randn(batch + (3,), generator=g, dtype=dtype)
    rotations = quat_normalize(torch.randn(batch + (NUM_JOINTS, 4), generator=g, dtype=dtype))
    return root, rotations


def test_identity_pose_is_the_rest_pose():
    offsets = joint_offsets(BodyShape())
    root = torch.tensor([0.5, -12.0, 1.0], dtype=torch.float64)
    rotations = torch.zeros(NUM_JOINTS, 4, dtype=torch.float64)
    rotations[:, 0] = 1
    pos, world = fk.forward_kinematics(root, rotations, offsets)
    np.testing.assert_allclose(pos.numpy(), rest_positions_from_offsets(offsets) + root.numpy(), atol=1e-12)
    np.testing.assert_allclose(world.numpy(), rotations.numpy())


def test_matches_a_per_joint_scipy_reference_for_a_batch():
    offsets = joint_offsets(BodyShape(height_m=1.7, arm_scale=1.1))
    root, rotations = _random_pose((3, 5))
    pos, world = fk.forward_kinematics(root, rotations, offsets)
    assert pos.shape == (3, 5, NUM_JOINTS, 3) and world.shape == (3, 5, NUM_JOINTS, 4)
    flat_root, flat_rot = root.reshape(-1, 3).numpy(), rotations.reshape(-1, NUM_JOINTS, 4).numpy()
    for b in range(flat_root.shape[0]):
        local = [Rotation.from_quat(flat_rot[b, j, [1, 2, 3, 0]]) for j in range(NUM_JOINTS)]
        r_world, p_world = [local[0]], [flat_root[b]]
        for j in range(1, NUM_JOINTS):
            p = PARENTS[j]
            p_world.append(p_world[p] + r_world[p].apply(offsets[j]))
            r_world.append(r_world[p] * local[j])
        np.testing.assert_allclose(pos.reshape(-1, NUM_JOINTS, 3)[b].numpy(), np.stack(p_world), atol=1e-12)
        expect = torch.as_tensor(np.stack([r.as_quat()[[3, 0, 1, 2]] for r in r_world]))
        assert quat_geodesic(world.reshape(-1, NUM_JOINTS, 4)[b], expect).max() < 1e-9


def test_gradients_flow_to_the_local_rotations_and_the_root():
    """The pose solvers (motion.generator.poses, aim) differentiate through FK: the level-wise
    chain must keep autograd's gradients equal to finite differences."""
    offsets = joint_offsets(BodyShape())
    root, rotations = _random_pose((2,))
    root, rotations = root.double().requires_grad_(True), rotations.double().requires_grad_(True)
    weights = torch.randn(2, NUM_JOINTS, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    loss = lambda r, q: (fk.forward_kinematics(r, q, offsets)[0] * weights).sum()
    assert torch.autograd.gradcheck(loss, (root, rotations), eps=1e-6, atol=1e-6)


def test_per_sample_offsets_and_float32():
    shapes = [BodyShape(), BodyShape(height_m=1.6, leg_scale=0.9)]
    offsets = torch.as_tensor(np.stack([joint_offsets(s) for s in shapes]), dtype=torch.float32)
    root, rotations = _random_pose((2,), dtype=torch.float32)
    pos, _ = fk.forward_kinematics(root, rotations, offsets)
    for i, s in enumerate(shapes):
        single, _ = fk.forward_kinematics(root[i], rotations[i], joint_offsets(s))
        np.testing.assert_allclose(pos[i].numpy(), single.numpy(), atol=1e-6)
    assert pos.dtype == torch.float32


def test_joint_angles_round_trip_through_rotations():
    _, rotations = _random_pose((4,), seed=2)
    root_quat, angles = fk.rotations_to_joint_angles(rotations)
    assert angles.shape == (4, NUM_JOINTS - 1, 3)
    back = fk.joint_angles_to_rotations(root_quat, angles)
    assert quat_geodesic(back, rotations).max() < 1e-9


def test_velocities_of_a_uniform_spin_and_drift():
    fps, frames = 30.0, 12
    t = torch.arange(frames, dtype=torch.float64) / fps
    omega = torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64)
    rotvec = t[:, None] * omega
    quats = torch.as_tensor(Rotation.from_rotvec(rotvec.numpy()).as_quat()[:, [3, 0, 1, 2]])[:, None, :]
    positions = (t[:, None] * torch.tensor([1.0, 2.0, -3.0], dtype=torch.float64) + 0.5 * t[:, None] ** 2)[:, None, :]
    w = fk.angular_velocity(quats, fps)
    np.testing.assert_allclose(w[:, 0].numpy(), np.broadcast_to(omega.numpy(), (frames, 3)), atol=1e-9)
    v = fk.linear_velocity(positions, fps)
    expect = torch.tensor([1.0, 2.0, -3.0], dtype=torch.float64) + t[:, None]
    np.testing.assert_allclose(v[1:-1, 0].numpy(), expect[1:-1].numpy(), atol=1e-9)


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError):
        fk.forward_kinematics(torch.zeros(3), torch.zeros(23, 4), joint_offsets())
    with pytest.raises(ValueError):
        fk.linear_velocity(torch.zeros(1, 24, 3), 30.0)
