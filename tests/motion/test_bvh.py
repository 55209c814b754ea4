import dataclasses

import numpy as np
import pytest

from tennislab.errors import UserError
from tennislab.humanoid.skeleton import BodyShape
from tennislab.motion.bvh import BvhFile, clip_to_bvh, export_bvh, format_bvh, import_bvh, parse_bvh


def _same_rotations(a: np.ndarray, b: np.ndarray) -> float:
    """Largest quaternion difference up to sign."""
    return float(np.minimum(np.abs(a - b), np.abs(a + b)).max())


def test_own_export_round_trips_exactly(tmp_path, make_clip):
    shape = BodyShape(height_m=1.68, leg_scale=1.05, arm_scale=0.95, torso_scale=1.02, shoulder_width_scale=1.1)
    clip = make_clip(frames=30, shape=shape)
    export_bvh(tmp_path / "a.bvh", clip)
    back = import_bvh(tmp_path / "a.bvh")
    assert back.fps == clip.fps and back.num_frames == clip.num_frames
    assert np.abs(back.root_pos - clip.root_pos).max() < 1e-6
    assert _same_rotations(back.rotations, clip.rotations) < 1e-6
    for field in ("height_m", "leg_scale", "arm_scale", "torso_scale", "shoulder_width_scale", "hip_width_scale"):
        assert getattr(back.shape, field) == pytest.approx(getattr(shape, field), abs=1e-6)
    assert np.abs(back.joint_positions() - clip.joint_positions()).max() < 1e-6
    text = (tmp_path / "a.bvh").read_text()
    assert text.startswith("HIERARCHY\nROOT Pelvis") and "End Site" in text


def test_lost_frames_are_exported_as_held_poses(tmp_path, make_clip):
    clip = make_clip(frames=6)
    clip.valid[2] = False
    clip.rotations[2] = np.nan
    export_bvh(tmp_path / "h.bvh", clip)
    assert "nan" not in (tmp_path / "h.bvh").read_text()
    assert _same_rotations(import_bvh(tmp_path / "h.bvh").rotations[2], clip.rotations[1]) < 1e-6


def test_gimbal_lock_poses_round_trip(tmp_path, make_clip):
    clip = make_clip(frames=4)
    half = np.sqrt(0.5)
    clip.rotations[:, 5] = [half, half, 0.0, 0.0]  # 90 degrees about x: the middle angle of Z-X-Y locks
    clip.rotations[:, 6] = [half, 0.0, half, 0.0]
    export_bvh(tmp_path / "g.bvh", clip)
    assert _same_rotations(import_bvh(tmp_path / "g.bvh").rotations, clip.rotations) < 1e-6


MIXAMO = {
    "Pelvis": "Hips", "L_Hip": "LeftUpLeg", "R_Hip": "RightUpLeg", "Torso": "Spine", "L_Knee": "LeftLeg",
    "R_Knee": "RightLeg", "Spine": "Spine1", "L_Ankle": "LeftFoot", "R_Ankle": "RightFoot", "Chest": "Spine2",
    "L_Toe": "LeftToeBase", "R_Toe": "RightToeBase", "Neck": "Neck", "L_Thorax": "LeftShoulder",
    "R_Thorax": "RightShoulder", "Head": "Head", "L_Shoulder": "LeftArm", "R_Shoulder": "RightArm",
    "L_Elbow": "LeftForeArm", "R_Elbow": "RightForeArm", "L_Wrist": "LeftHand", "R_Wrist": "RightHand",
    "L_Hand": "LeftHandIndex1", "R_Hand": "RightHandIndex1",
}


def _under_reference_root(bvh: BvhFile) -> BvhFile:
    """The same motion below an extra static root joint that has no channels."""
    return BvhFile(
        names=["Reference"] + bvh.names,
        parents=[-1] + [p + 1 for p in bvh.parents],
        offsets=np.vstack([np.zeros(3), bvh.offsets]),
        channels=[[]] + bvh.channels,
        frame_time=bvh.frame_time,
        motion=bvh.motion,
        end_sites={j + 1: v for j, v in bvh.end_sites.items()},
    )


@pytest.mark.parametrize("reference_root", [False, True])
def test_foreign_names_channel_order_and_units_are_retargeted(tmp_path, make_clip, reference_root):
    clip = make_clip(frames=20)
    clip.rotations[:] = clip.rotations[:1]  # a held random pose at a fixed height: grounding shifts all frames alike
    clip.root_pos[:, 2] = 1.0
    bvh = clip_to_bvh(clip, order="XYZ")
    bvh.names = [MIXAMO[n] for n in bvh.names]
    bvh.offsets *= 100.0  # centimetres
    bvh.motion[:, :3] *= 100.0
    bvh.end_sites = {}
    if reference_root:
        bvh = _under_reference_root(bvh)
    (tmp_path / "m.bvh").write_text(format_bvh(bvh))
    back = import_bvh(tmp_path / "m.bvh")
    assert back.meta["joint_map"]["L_Shoulder"] == "LeftArm" and back.meta["joint_map"]["L_Thorax"] == "LeftShoulder"
    assert back.meta["joint_map"]["Pelvis"] == "Hips"
    ours, theirs = back.joint_positions(), clip.joint_positions()
    shift = ours - theirs
    assert np.abs(shift[..., :2]).max() < 1e-6  # same motion, same proportions...
    assert np.ptp(shift[..., 2]) < 1e-6  # ...only lifted onto the ground
    assert back.joint_positions()[..., 2].min() > -0.1


def test_resampling_halves_the_frames(tmp_path, make_clip):
    clip = make_clip(frames=41)
    export_bvh(tmp_path / "a.bvh", dataclasses.replace(clip, fps=60.0))
    back = import_bvh(tmp_path / "a.bvh", fps=30.0)
    assert back.num_frames == 21 and back.fps == 30.0
    assert np.abs(back.root_pos[5] - clip.root_pos[10]).max() < 1e-6


@pytest.mark.parametrize(
    "text, message",
    [("", "end of file"), ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 1 Wrotation\n}", "unknown channels"),
     ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n1 2 3\n", "expected 2 frames"),
     ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 zero 0\n", "expected a number")],
)
def test_malformed_bvh_is_a_user_error(text, message):
    with pytest.raises(UserError, match=message):
        parse_bvh(text)


def test_bvh_without_legs_is_a_user_error(tmp_path):
    (tmp_path / "x.bvh").write_text("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n1 2 3\n")
    with pytest.raises(UserError, match="could not find the joints"):
        import_bvh(tmp_path / "x.bvh")
    with pytest.raises(UserError, match="not found"):
        import_bvh(tmp_path / "nothing.bvh")


CMU_NAMES = {
    "root": "Hips", "chest": "Spine", "neck": "Neck", "right_hip": "RightUpLeg", "right_knee": "RightLeg",
    "right_ankle": "RightFoot", "right_shoulder": "RightArm", "right_elbow": "RightForeArm", "right_wrist": "RightHand",
    "left_hip": "LeftUpLeg", "left_knee": "LeftLeg", "left_ankle": "LeftFoot", "left_shoulder": "LeftArm",
    "left_elbow": "LeftForeArm", "left_wrist": "LeftHand",
}


def test_real_mocap_in_an_i_pose_bvh_matches_the_direct_import(tmp_path):
    """DeepMimic's walk (I-pose rest, its own bone lengths) written as a CMU-named, y-up BVH in
    centimetres must retarget to the same motion as the direct DeepMimic path."""
    pytest.importorskip("pybullet_data")
    from scipy.spatial.transform import Rotation

    from tennislab.motion import deepmimic as dm
    from tennislab.motion.bvh import BVH_TO_OURS, BvhFile, _depth_first
    from tennislab.motion.retarget import retarget

    skeleton, axes = dm.load_skeleton(dm.humanoid_urdf())
    frames, _ = dm._parse_frames(dm.motions_dir() / "humanoid3d_walk.txt")
    root, rot = dm._poses(frames, skeleton, axes)
    listed = _depth_first(skeleton.parents)
    quat_bvh = np.concatenate([rot[..., :1], rot[..., 1:] @ BVH_TO_OURS], axis=-1)[:, listed]
    angles = Rotation.from_quat(quat_bvh.reshape(-1, 4)[:, [1, 2, 3, 0]]).as_euler("ZYX", degrees=True)
    bvh = BvhFile(
        names=[CMU_NAMES[skeleton.names[j]] for j in listed],
        parents=[-1] + [listed.index(skeleton.parents[j]) for j in listed[1:]],
        offsets=100.0 * skeleton.offsets[listed] @ BVH_TO_OURS,
        channels=[["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]] + [["Zrotation", "Yrotation", "Xrotation"]] * (len(listed) - 1),
        frame_time=1.0 / 30.0,
        motion=np.concatenate([100.0 * root @ BVH_TO_OURS, angles.reshape(len(root), -1)], axis=1),
    )
    (tmp_path / "walk.bvh").write_text(format_bvh(bvh))
    via_bvh = import_bvh(tmp_path / "walk.bvh", start_xy=(0.0, -12.0))
    direct = retarget(skeleton, root, rot, dm.JOINT_MAP, 30.0, spine_chains=dm.SPINE_CHAINS, start_xy=(0.0, -12.0))
    assert np.abs(via_bvh.joint_positions() - direct.joint_positions()).max() < 1e-6


def test_placed_imports_start_where_asked_facing_the_net(tmp_path, make_clip):
    clip = make_clip(frames=10)
    clip.rotations[:] = [1.0, 0.0, 0.0, 0.0]
    clip.rotations[:, 0] = [np.cos(-np.pi / 4), 0.0, 0.0, np.sin(-np.pi / 4)]  # turned to face +x
    clip.root_pos[:] = [3.0, 4.0, 1.0] + np.arange(10)[:, None] * [0.05, 0.0, 0.0]  # walking forward (+x)
    bvh = clip_to_bvh(clip)
    bvh.names = [MIXAMO[n] for n in bvh.names]
    (tmp_path / "t.bvh").write_text(format_bvh(bvh))
    back = import_bvh(tmp_path / "t.bvh", start_xy=(1.0, -12.0))
    pos = back.joint_positions()
    right = pos[0, 2] - pos[0, 1]  # R_Hip - L_Hip
    assert right[0] > 0 and abs(right[1]) < 1e-9  # right hand to +x: facing +y
    np.testing.assert_allclose(back.root_pos[0, :2], [1.0, -12.0], atol=1e-9)
    np.testing.assert_allclose(back.root_pos[-1, :2] - back.root_pos[0, :2], [0.0, 0.45], atol=1e-9)  # still walking forward
