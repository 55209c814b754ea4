import numpy as np
import pytest
import torch

pytest.importorskip("pybullet_data")

from tennislab.errors import UserError  # noqa: E402
from tennislab.humanoid.skeleton import JOINT_INDEX  # noqa: E402
from tennislab.motion import deepmimic as dm  # noqa: E402
from tennislab.motion.metrics import foot_sliding, sole_points  # noqa: E402
from tennislab.motion.retarget import lowest_body_height, retarget, tree_forward_kinematics  # noqa: E402


def _clip(name: str, **kw):
    return dm.load_deepmimic(dm.motions_dir() / f"humanoid3d_{name}.txt", **kw)


def test_the_wheel_ships_the_expected_clips():
    assert {"walk", "run", "jump", "kick", "spin", "backflip"} <= set(dm.available_motions())


def test_retargeted_bones_point_where_the_source_bones_point():
    skeleton, axes = dm.load_skeleton(dm.humanoid_urdf())
    frames, _ = dm._parse_frames(dm.motions_dir() / "humanoid3d_kick.txt")
    root, rot = dm._poses(frames, skeleton, axes)
    src, _ = tree_forward_kinematics(torch.as_tensor(root), torch.as_tensor(rot), torch.as_tensor(skeleton.offsets), skeleton.parents)
    ours = retarget(skeleton, root, rot, dm.JOINT_MAP, 30.0, spine_chains=dm.SPINE_CHAINS).joint_positions()
    for a, b in [("R_Hip", "R_Knee"), ("R_Knee", "R_Ankle"), ("L_Shoulder", "L_Elbow"), ("R_Elbow", "R_Wrist"), ("Pelvis", "Neck")]:
        u = ours[:, JOINT_INDEX[b]] - ours[:, JOINT_INDEX[a]]
        v = (src[:, skeleton.index(dm.JOINT_MAP[b])] - src[:, skeleton.index(dm.JOINT_MAP[a])]).numpy()
        cos = (u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
        assert cos.min() > (0.99 if a == "Pelvis" else 1 - 1e-9), (a, b)


@pytest.mark.parametrize("name, grounded_share", [("walk", 0.99), ("run", 0.25), ("jump", 0.4)])
def test_retargeted_mocap_keeps_the_feet_on_the_ground(name, grounded_share):
    clip = _clip(name)
    lowest = lowest_body_height(clip)
    assert lowest.min() > -1e-6  # nothing sinks into the court
    soles = sole_points(clip.joint_positions(), clip.shape)[..., 2].min(-1)
    assert (soles < 0.02).mean() >= grounded_share  # no floating: feet touch down as often as they should
    assert foot_sliding(clip.joint_positions(), clip.shape) < 1.5
    assert clip.source == "mocap" and clip.fps == 30.0


def test_cycles_continue_the_walk_forward():
    one, three = _clip("walk"), _clip("walk", cycles=3)
    n = one.num_frames  # walk keyframes are 30 fps: a cycle is n frames
    assert abs(three.num_frames - 3 * n) <= 2
    per_cycle = three.root_pos[n : 2 * n, :2] - three.root_pos[:n, :2]
    np.testing.assert_allclose(per_cycle, per_cycle[:1].repeat(n, 0), atol=1e-3)  # periodic, shifted
    assert per_cycle[0, 1] > 1.0  # walking forward (+y), over a metre per cycle
    # (the seam frame itself shows the source's own small mismatch between its last and first keyframes)
    np.testing.assert_allclose(three.rotations[n + 1 : 2 * n], three.rotations[1:n], atol=1e-3)
    step = np.linalg.norm(np.diff(three.root_pos, axis=0), axis=-1)
    assert step.max() < 2 * np.median(step)  # no jump at the seams
    with pytest.raises(UserError, match="does not loop"):
        _clip("kick", cycles=2)


def test_every_shipped_clip_imports_onto_the_court():
    for name in dm.available_motions():
        clip = _clip(name)
        lowest = lowest_body_height(clip)
        assert np.isfinite(clip.rotations).all() and np.isfinite(clip.root_pos).all(), name
        assert -1e-6 < lowest.min() < 0.01, name  # touches the court, never sinks into it
        head = clip.joint_positions()[:, 15, 2]
        assert head.max() > (0.3 if name == "crawl" else 1.4), name  # standing up at some point (the crawl crawls)
        np.testing.assert_allclose(clip.root_pos[0, :2], dm.DEFAULT_START_XY, atol=1e-9)
