import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from tennislab.kinematics import rotations as rot

N = 257


def _random_rotations(seed: int = 0) -> Rotation:
    # Random plus the hard cases: identity, 180-degree turns about each axis and a diagonal.
    special = Rotation.from_rotvec(
        [[0, 0, 0], [np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [np.pi / np.sqrt(2), np.pi / np.sqrt(2), 0],
         [1e-7, 0, 0], [0, np.pi / 2, 0], [0, -np.pi / 2, 0.3]]
    )
    return Rotation.concatenate([special, Rotation.random(N - len(special), random_state=seed)])


def _wxyz(r: Rotation, dtype=torch.float64) -> torch.Tensor:
    return torch.as_tensor(r.as_quat()[:, [3, 0, 1, 2]], dtype=dtype)


def _same_rotation(q1: torch.Tensor, q2: torch.Tensor, atol: float) -> None:
    dot = (q1 * q2).sum(-1).abs()
    np.testing.assert_allclose(dot.numpy(), 1.0, atol=atol)


def test_quat_to_matrix_matches_scipy():
    r = _random_rotations()
    np.testing.assert_allclose(rot.quat_to_matrix(_wxyz(r)).numpy(), r.as_matrix(), atol=1e-12)


def test_matrix_to_quat_matches_scipy_including_half_turns():
    r = _random_rotations(1)
    q = rot.matrix_to_quat(torch.as_tensor(r.as_matrix()))
    _same_rotation(q, _wxyz(r), 1e-12)
    assert (q[:, 0] >= 0).all()


def test_multiply_and_apply_match_scipy():
    a, b = _random_rotations(2), _random_rotations(3)
    _same_rotation(rot.quat_multiply(_wxyz(a), _wxyz(b)), _wxyz(a * b), 1e-12)
    v = torch.randn(N, 3, dtype=torch.float64)
    np.testing.assert_allclose(rot.quat_apply(_wxyz(a), v).numpy(), a.apply(v.numpy()), atol=1e-12)
    # one quaternion applied to many vectors broadcasts
    many = rot.quat_apply(_wxyz(a)[:1], v)
    np.testing.assert_allclose(many.numpy(), a[0].apply(v.numpy()), atol=1e-12)
    back = rot.quat_apply(rot.quat_conjugate(_wxyz(a)), rot.quat_apply(_wxyz(a), v))
    np.testing.assert_allclose(back.numpy(), v.numpy(), atol=1e-12)


def test_axis_angle_matches_scipy_and_round_trips():
    r = _random_rotations(4)
    rv = rot.quat_to_axis_angle(_wxyz(r))
    # scipy's rotvec is also the angle in [0, pi]; at exactly pi both signs are valid
    np.testing.assert_allclose(Rotation.from_rotvec(rv.numpy()).as_matrix(), r.as_matrix(), atol=1e-12)
    assert (rv.norm(dim=-1) <= np.pi + 1e-12).all()
    _same_rotation(rot.axis_angle_to_quat(torch.as_tensor(r.as_rotvec())), _wxyz(r), 1e-12)
    np.testing.assert_allclose(rot.axis_angle_to_matrix(torch.as_tensor(r.as_rotvec())).numpy(), r.as_matrix(), atol=1e-12)


def test_sixd_round_trip_and_gram_schmidt():
    r = _random_rotations(5)
    m = torch.as_tensor(r.as_matrix())
    d6 = rot.matrix_to_6d(m)
    np.testing.assert_allclose(d6[:, :3].numpy(), r.as_matrix()[:, :, 0])
    np.testing.assert_allclose(rot.sixd_to_matrix(d6).numpy(), m.numpy(), atol=1e-12)
    # a perturbed, unnormalised 6D vector still maps to a proper rotation
    noisy = rot.sixd_to_matrix(3.0 * d6 + 0.1 * torch.randn_like(d6))
    eye = noisy.transpose(-1, -2) @ noisy
    np.testing.assert_allclose(eye.numpy(), np.broadcast_to(np.eye(3), eye.shape), atol=1e-12)
    np.testing.assert_allclose(torch.linalg.det(noisy).numpy(), 1.0, atol=1e-12)
    _same_rotation(rot.sixd_to_quat(rot.quat_to_6d(_wxyz(r))), _wxyz(r), 1e-12)


def test_three_hinge_euler_matches_scipy_intrinsic_xyz():
    angles = torch.rand(N, 3, dtype=torch.float64) * torch.tensor([2 * np.pi, np.pi, 2 * np.pi]) - torch.tensor(
        [np.pi, np.pi / 2, np.pi]
    )
    expect = Rotation.from_euler("XYZ", angles.numpy())
    q = rot.euler_xyz_to_quat(angles)
    _same_rotation(q, _wxyz(expect), 1e-12)
    np.testing.assert_allclose(rot.quat_to_euler_xyz(q).numpy(), angles.numpy(), atol=1e-9)


def test_euler_of_any_rotation_reproduces_it_even_at_gimbal_lock():
    r = _random_rotations(6)
    q = _wxyz(r)
    _same_rotation(rot.euler_xyz_to_quat(rot.quat_to_euler_xyz(q)), q, 1e-12)
    locked = rot.euler_xyz_to_quat(torch.tensor([[0.3, np.pi / 2, -0.4], [0.2, -np.pi / 2, 1.0]], dtype=torch.float64))
    _same_rotation(rot.euler_xyz_to_quat(rot.quat_to_euler_xyz(locked)), locked, 1e-9)


def test_geodesic_matches_scipy_and_is_symmetric():
    a, b = _random_rotations(7), _random_rotations(8)
    expect = (a.inv() * b).magnitude()
    qa, qb = _wxyz(a), _wxyz(b)
    np.testing.assert_allclose(rot.quat_geodesic(qa, qb).numpy(), expect, atol=1e-9)
    np.testing.assert_allclose(rot.quat_geodesic(qb, -qa).numpy(), expect, atol=1e-9)
    ma, mb = torch.as_tensor(a.as_matrix()), torch.as_tensor(b.as_matrix())
    np.testing.assert_allclose(rot.matrix_geodesic(ma, mb).numpy(), expect, atol=1e-9)


def test_slerp_matches_scipy():
    a, b = _random_rotations(9), _random_rotations(10)
    t = torch.rand(N, dtype=torch.float64)
    out = rot.quat_slerp(_wxyz(a), _wxyz(b), t)
    for i in range(0, N, 37):
        expect = Slerp([0, 1], Rotation.concatenate([a[i], b[i]]))([t[i].item()])
        _same_rotation(out[i : i + 1], _wxyz(expect), 1e-9)
    _same_rotation(rot.quat_slerp(_wxyz(a), _wxyz(a), 0.5), _wxyz(a), 1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_leading_batch_dims_and_dtype_are_kept(dtype):
    q = rot.quat_normalize(torch.randn(2, 5, 3, 4, dtype=dtype))
    for out, trailing in [
        (rot.quat_to_matrix(q), (3, 3)),
        (rot.matrix_to_quat(rot.quat_to_matrix(q)), (4,)),
        (rot.quat_to_axis_angle(q), (3,)),
        (rot.quat_to_6d(q), (6,)),
        (rot.quat_to_euler_xyz(q), (3,)),
        (rot.quat_geodesic(q, q), ()),
    ]:
        assert out.shape == (2, 5, 3) + trailing
        assert out.dtype == dtype
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    _same_rotation(rot.matrix_to_quat(rot.quat_to_matrix(q)).reshape(-1, 4), q.reshape(-1, 4), tol)


def test_gradients_are_finite_at_identity_and_half_turn():
    q = torch.tensor([[1.0, 0, 0, 0], [0, 1.0, 0, 0]], dtype=torch.float64, requires_grad=True)
    rot.quat_to_axis_angle(q).sum().backward()
    assert torch.isfinite(q.grad).all()
    rv = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    rot.axis_angle_to_quat(rv).sum().backward()
    assert torch.isfinite(rv.grad).all()
    d6 = rot.quat_to_6d(torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64)).requires_grad_(True)
    rot.matrix_to_quat(rot.sixd_to_matrix(d6)).sum().backward()
    assert torch.isfinite(d6.grad).all()
