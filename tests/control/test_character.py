import math

import mujoco
import numpy as np
import pytest
import torch

from tennislab.control.character import CharacterConfig, ConstraintConfig, KinematicCharacter, two_bone_ik
from tennislab.embedding.features import JOINT_VEL
from tennislab.humanoid.builder import HumanoidLayout, build_model
from tennislab.humanoid.skeleton import JOINT_INDEX
from tennislab.kinematics.fk import forward_kinematics, rotations_to_joint_angles
from tennislab.kinematics.rotations import quat_apply, quat_to_euler_xyz, quat_to_matrix

NO_CONSTRAINTS = ConstraintConfig(look_at_ball=False, two_hand_grip=False)


def _step(character, n, corrections=None, ball=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(n, character.embedding.latent_dim, generator=g) * 0.5
    c = torch.zeros(n, 3) if corrections is None else corrections
    return character.step(z, c, ball)


def test_corrections_overwrite_wrist_and_elbow_twist_within_limits(embedding):
    ch = KinematicCharacter(embedding, 4, CharacterConfig(constraints=NO_CONSTRAINTS))
    wanted = torch.tensor([[0.3, -0.2, 0.5], [-0.1, 0.4, -0.3], [0.2, 5.0, -5.0], [0.0, 0.0, 0.0]])
    frame = _step(ch, 4, wanted)
    wrist = quat_to_euler_xyz(frame.rotations[:, JOINT_INDEX["R_Wrist"]])
    elbow = quat_to_euler_xyz(frame.rotations[:, JOINT_INDEX["R_Elbow"]])
    got = torch.stack([wrist[:, 1], wrist[:, 2], elbow[:, 0]], 1)
    expected = torch.maximum(torch.minimum(wanted, ch.correction_hi), ch.correction_lo)
    assert torch.allclose(got, expected, atol=1e-4)
    assert (expected[2, 1:] != wanted[2, 1:]).all(), "row 2 asks beyond the wrist's and elbow's limits and must be clamped"


def test_offset_corrections_add_to_the_decoded_angles(embedding):
    base = KinematicCharacter(embedding, 2, CharacterConfig(corrections="offset", constraints=NO_CONSTRAINTS))
    moved = KinematicCharacter(embedding, 2, CharacterConfig(corrections="offset", constraints=NO_CONSTRAINTS))
    f0 = _step(base, 2, torch.zeros(2, 3))
    f1 = _step(moved, 2, torch.tensor([[0.05, 0.0, 0.0]] * 2))
    w0 = quat_to_euler_xyz(f0.rotations[:, JOINT_INDEX["R_Wrist"]])
    w1 = quat_to_euler_xyz(f1.rotations[:, JOINT_INDEX["R_Wrist"]])
    assert torch.allclose(w1[:, 1] - w0[:, 1], torch.full((2,), 0.05), atol=1e-4)


def test_racket_head_matches_the_mujoco_model(embedding):
    """The kinematic racket head (centre, face normal) is where MuJoCo puts the racket_head site."""
    ch = KinematicCharacter(embedding, 1, CharacterConfig(constraints=NO_CONSTRAINTS))
    frame = _step(ch, 1, torch.tensor([[0.3, -0.4, 0.6]]))
    model = build_model(ch.humanoid)
    data = mujoco.MjData(model)
    root_quat, angles = rotations_to_joint_angles(frame.rotations.double())
    layout = HumanoidLayout.from_model(model, "")
    data.qpos[layout.root_qpos_adr : layout.root_qpos_adr + 3] = frame.root_pos[0].double().numpy()
    data.qpos[layout.root_qpos_adr + 3 : layout.root_qpos_adr + 7] = root_quat[0].numpy()
    data.qpos[layout.hinge_qpos_adr] = angles[0].reshape(-1).numpy()
    mujoco.mj_kinematics(model, data)
    site = model.site("racket_head").id
    assert np.allclose(data.site_xpos[site], frame.racket_centre[0].numpy(), atol=1e-4)
    normal = data.site_xmat[site].reshape(3, 3)[:, 2]
    ours = quat_to_matrix(frame.racket_quat.double())[0, :, 2].numpy()
    assert np.allclose(normal, ours, atol=1e-4)


def test_look_at_turns_the_face_to_the_ball(embedding):
    ch = KinematicCharacter(embedding, 3, CharacterConfig(constraints=ConstraintConfig(two_hand_grip=False, max_look_deg=90)))
    ball = torch.tensor([[0.5, -8.0, 1.6], [-1.0, -9.0, 2.0], [float("nan")] * 3])
    frame = _step(ch, 3, ball=ball)
    head = JOINT_INDEX["Head"]
    face = quat_apply(frame.world_rotations[:, head], torch.tensor([0.0, 1.0, 0.0]).expand(3, 3))
    to_ball = ball - frame.positions[:, head]
    cos = (face * to_ball).sum(-1) / to_ball.norm(dim=-1)
    assert (cos[:2] > math.cos(math.radians(1.0))).all()
    free = KinematicCharacter(embedding, 3, CharacterConfig(constraints=NO_CONSTRAINTS))
    untouched = _step(free, 3)
    assert torch.allclose(untouched.rotations[2], frame.rotations[2], atol=1e-6), "no ball: the head is left alone"


def test_two_bone_ik_reaches_reachable_targets(embedding):
    ch = KinematicCharacter(embedding, 5, CharacterConfig(constraints=NO_CONSTRAINTS))
    frame = _step(ch, 5)
    arm = ch.free_arm
    shoulder, wrist = frame.positions[:, arm[0]], frame.positions[:, arm[2]]
    # Reachable whatever the decoded pose: the shoulder-to-wrist line turned about z and shortened.
    angle = torch.deg2rad(torch.tensor([10.0, -15.0, 20.0, 5.0, 0.0]))
    shorter = torch.tensor([0.9, 0.8, 0.95, 0.85, 1.0])[:, None]
    reach = wrist - shoulder
    turned = torch.stack([reach[:, 0] * angle.cos() - reach[:, 1] * angle.sin(), reach[:, 0] * angle.sin() + reach[:, 1] * angle.cos(), reach[:, 2]], -1)
    target = shoulder + shorter * turned
    assert ((target - wrist).norm(dim=-1)[:4] > 0.03).all(), "the targets move the wrist"
    rotations = two_bone_ik(frame.rotations, frame.positions, frame.world_rotations, target, arm)
    positions, _ = forward_kinematics(frame.root_pos, rotations, ch.offsets)
    assert (positions[:, arm[2]] - target).norm(dim=-1).max() < 2e-3
    others = [j for j in range(24) if j not in (arm[0], arm[1], arm[2], arm[2] + 2)]
    assert torch.allclose(positions[:, others], frame.positions[:, others], atol=1e-5), "only the arm moves"


def test_two_handed_grip_puts_the_free_hand_on_the_handle(embedding):
    ch = KinematicCharacter(embedding, 64, CharacterConfig(constraints=ConstraintConfig(look_at_ball=False, grip_reach_m=10.0)))
    frame = _step(ch, 64)
    handle = frame.positions[:, ch.wrist] + quat_apply(frame.world_rotations[:, ch.wrist], ch.second_grip_in_wrist.expand(64, 3))
    gap = (frame.positions[:, ch.free_arm[2]] - handle).norm(dim=-1)
    reach = (handle - frame.positions[:, ch.free_arm[0]]).norm(dim=-1)
    arm_length = (ch.offsets[ch.free_arm[1]].norm() + ch.offsets[ch.free_arm[2]].norm())
    # The hand gets onto the handle, or as close as the straightened arm allows.
    assert (gap <= (reach - arm_length).clamp_min(0.0) + 2e-3).all()
    before = KinematicCharacter(embedding, 64, CharacterConfig(constraints=NO_CONSTRAINTS))
    free = _step(before, 64)
    handle0 = free.positions[:, ch.wrist] + quat_apply(free.world_rotations[:, ch.wrist], ch.second_grip_in_wrist.expand(64, 3))
    assert gap.mean() < 0.5 * (free.positions[:, ch.free_arm[2]] - handle0).norm(dim=-1).mean()


@pytest.mark.parametrize("clip", [4.0])
def test_latents_far_outside_the_prior_are_clamped(embedding, clip):
    a = KinematicCharacter(embedding, 1, CharacterConfig(latent_clip=clip, constraints=NO_CONSTRAINTS))
    b = KinematicCharacter(embedding, 1, CharacterConfig(latent_clip=clip, constraints=NO_CONSTRAINTS))
    z = torch.full((1, embedding.latent_dim), 50.0)
    fa = a.step(z, torch.zeros(1, 3))
    fb = b.step(torch.full((1, embedding.latent_dim), clip), torch.zeros(1, 3))
    assert torch.allclose(fa.root_pos, fb.root_pos)


def test_racket_turn_turns_the_racket_about_its_head_centre(embedding):
    """With racket_turn the three extra actions turn the racket by that rotation vector in its own
    frame, the head centre staying put (the arm follows by IK), and no other joint moves."""
    from tennislab.kinematics.rotations import axis_angle_to_quat, quat_geodesic, quat_multiply

    n = 6
    plain = KinematicCharacter(embedding, n, CharacterConfig(constraints=NO_CONSTRAINTS))
    turned = KinematicCharacter(embedding, n, CharacterConfig(racket_turn=True, racket_turn_scale=0.5, constraints=NO_CONSTRAINTS))
    corrections = torch.tensor([[0.1, -0.2, 0.3]] * n)
    turn = torch.tensor([[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.2], [0.1, -0.2, 0.15], [0.0, 0.0, 0.0], [-0.3, 0.1, 0.0]])
    f0 = _step(plain, n, corrections)
    f1 = _step(turned, n, torch.cat([corrections, turn / 0.5], 1))
    assert (f1.racket_centre - f0.racket_centre).norm(dim=-1).max() < 1e-3, "the head centre stays"
    want = quat_multiply(f0.racket_quat, axis_angle_to_quat(turn))
    assert quat_geodesic(f1.racket_quat, want).max() < 1e-3
    assert quat_geodesic(f1.racket_quat[:4], f0.racket_quat[:4]).min() > 0.19, "the face turned"
    assert torch.equal(f1.rotations[4], f0.rotations[4]), "no turn: the pose as decoded"
    arm = [plain.swing_arm[0], plain.swing_arm[1], plain.wrist]
    others = [j for j in range(24) if j not in arm]
    assert torch.equal(f1.rotations[:, others], f0.rotations[:, others]), "only the swing arm moves"
    assert turned.cfg.num_corrections == 6 and plain.cfg.num_corrections == 3
    with pytest.raises(ValueError, match="6 corrections"):
        _step(turned, n, corrections)


def test_turning_the_stepped_racket_replaces_the_frame_and_can_be_taken_back(embedding):
    """The face aim tries turns on a frame already stepped: each try starts from the step's own
    pose (a zero turn gives the step's frame back exactly), keeps the head centre, and its pose
    features are against the frame before the step, as the step's were."""
    from tennislab.kinematics.rotations import axis_angle_to_quat, quat_geodesic, quat_multiply

    n = 4
    character = KinematicCharacter(embedding, n, CharacterConfig(constraints=ConstraintConfig(look_at_ball=True, two_hand_grip=False)))
    ball = torch.tensor([[0.0, -5.0, 1.0]] * n)
    _step(character, n, ball=ball, seed=1)
    stepped = _step(character, n, ball=ball, seed=2)
    turn = torch.tensor([[0.3, 0.0, 0.0], [0.0, -0.4, 0.0], [0.0, 0.0, 0.0], [0.2, 0.2, 0.0]])
    turned = character.turn_stepped_racket(turn)
    assert character.frame is turned
    assert (turned.racket_centre - stepped.racket_centre).norm(dim=-1).max() < 1e-3
    assert quat_geodesic(turned.racket_quat, quat_multiply(stepped.racket_quat, axis_angle_to_quat(turn))).max() < 1e-3
    assert torch.equal(turned.rotations[2], stepped.rotations[2])
    # Features: the swing arm's joints moved, and their velocities are against the previous frame.
    assert not torch.allclose(turned.features[0], stepped.features[0])
    wrist = character.wrist
    prev = character.previous.positions[0, wrist]
    speed = turned.features[0, JOINT_VEL].reshape(-1, 3)[wrist - 1]  # body joints: all but the root
    assert torch.allclose(speed, (turned.positions[0, wrist] - prev) * character.fps, atol=1e-3)
    back = character.turn_stepped_racket(torch.zeros(n, 3))
    for name in ("rotations", "racket_centre", "racket_quat", "features"):
        assert torch.allclose(getattr(back, name), getattr(stepped, name), atol=1e-6), name
