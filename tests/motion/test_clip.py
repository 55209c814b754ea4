import json
import zipfile

import numpy as np
import pytest

from tennislab.errors import UserError
from tennislab.humanoid.skeleton import BodyShape
from tennislab.motion.clip import Contact, MotionClip, load_clip, save_clip


def test_save_load_round_trip_keeps_everything(tmp_path, make_clip):
    clip = make_clip(frames=30, shape=BodyShape(height_m=1.7, arm_scale=1.1), player="fed", handedness="right", backhand="one",
                     source="video", meta={"video": "x.mp4", "frames": [10, 40]})
    clip.valid[3] = False
    clip.rotations[3] = np.nan  # invalid frames may hold anything
    clip.keypoints2d = np.random.default_rng(1).normal(size=(30, 17, 3))
    clip.camera = np.random.default_rng(2).normal(size=(30, 3, 4))
    save_clip(tmp_path / "c.npz", clip)
    back = load_clip(tmp_path / "c.npz")
    for name in ("root_pos", "rotations", "valid", "keypoints2d", "camera"):
        np.testing.assert_array_equal(getattr(back, name), getattr(clip, name))
    assert back.contacts == clip.contacts and isinstance(back.contacts[0].position, tuple)
    for name in ("fps", "shape", "player", "handedness", "backhand", "source", "meta"):
        assert getattr(back, name) == getattr(clip, name)


def test_joint_positions_put_the_rest_pose_soles_on_the_ground():
    clip = MotionClip(fps=30, root_pos=np.zeros((2, 3)), rotations=np.tile([1.0, 0, 0, 0], (2, 24, 1)))
    pos = clip.joint_positions()
    assert pos.shape == (2, 24, 3) and pos[0, 0] == pytest.approx([0, 0, 0])
    assert pos[0, 15, 2] > 0.5 and pos[0, 7, 2] < -0.7  # head above, ankles below the pelvis


def _rewrite_header(path, **changes):
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["header"]))
    header.update(changes)
    arrays["header"] = np.array(json.dumps(header))
    np.savez(path, **arrays)


def test_bad_files_are_user_errors(tmp_path, make_clip):
    save_clip(tmp_path / "c.npz", make_clip())
    _rewrite_header(tmp_path / "c.npz", format_version=7)
    with pytest.raises(UserError, match="version 7"):
        load_clip(tmp_path / "c.npz")
    save_clip(tmp_path / "d.npz", make_clip())
    _rewrite_header(tmp_path / "d.npz", contacts=[{"frame": 999}])
    with pytest.raises(UserError, match="damaged"):
        load_clip(tmp_path / "d.npz")
    (tmp_path / "e.npz").write_bytes(b"not a zip")
    with pytest.raises(UserError, match="not a readable"):
        load_clip(tmp_path / "e.npz")
    with zipfile.ZipFile(tmp_path / "f.npz", "w") as z:
        z.writestr("root_pos.npy", b"garbage")
    with pytest.raises(UserError):
        load_clip(tmp_path / "f.npz")
    (tmp_path / "g.npz").write_bytes(b"")
    with pytest.raises(UserError, match="not a readable"):
        load_clip(tmp_path / "g.npz")
    with pytest.raises(UserError, match="not found"):
        load_clip(tmp_path / "none.npz")


def test_invalid_clips_are_refused():
    with pytest.raises(ValueError, match="non-finite"):
        MotionClip(fps=30, root_pos=np.full((2, 3), np.nan), rotations=np.tile([1.0, 0, 0, 0], (2, 24, 1)))
    with pytest.raises(ValueError, match="unknown stroke"):
        MotionClip(fps=30, root_pos=np.zeros((2, 3)), rotations=np.tile([1.0, 0, 0, 0], (2, 24, 1)), contacts=[Contact(0, stroke="lob")])


def test_invalid_frames_hold_the_last_valid_pose(make_clip):
    clip = make_clip(frames=5)
    clip.valid[:] = [False, True, False, False, True]
    clip.rotations[~clip.valid] = np.nan
    held = clip.held_invalid()
    np.testing.assert_array_equal(held.rotations, clip.rotations[[1, 1, 1, 1, 4]])
    np.testing.assert_array_equal(held.valid, clip.valid)
