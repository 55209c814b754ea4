"""Contact annotations (JSON, CSV) and automatically proposed contacts."""

import json

import numpy as np
import pytest

from tennislab.errors import UserError
from tennislab.humanoid.skeleton import JOINT_INDEX, NUM_JOINTS
from tennislab.video.contacts import guess_handedness, load_annotations, propose_contacts, wrist_speeds


def test_json_annotations(tmp_path):
    path = tmp_path / "labels.json"
    path.write_text(json.dumps({"clips": {"rally1": {"player": "Sonego", "handedness": "Right", "backhand": "one",
                                                     "contacts": [{"frame": 12, "stroke": "serve"}, {"frame": 40, "own": False}]}}}))
    labels = load_annotations(path)["rally1"]
    assert (labels.player, labels.handedness, labels.backhand) == ("Sonego", "right", "one")
    assert [(c.frame, c.own, c.stroke) for c in labels.contacts] == [(12, True, "serve"), (40, False, None)]


def test_csv_annotations(tmp_path):
    path = tmp_path / "labels.csv"
    path.write_text("video,frame,own,stroke,player,handedness\n"
                    "clips/rally1.mp4,,,,Paire,right\n"
                    "rally1.mp4,30,yes,forehand,,\n"
                    "rally1.mp4,55,no,,,\n"
                    "other.mp4,7,,backhand,,\n")
    labels = load_annotations(path)
    assert labels["rally1"].player == "Paire" and labels["rally1"].handedness == "right"
    assert [(c.frame, c.own) for c in labels["rally1"].contacts] == [(30, True), (55, False)]
    assert labels["other"].contacts[0].stroke == "backhand" and labels["other"].player is None


@pytest.mark.parametrize("text, suffix, message", [
    ("video,frame,stroke\nr.mp4,3,lob\n", ".csv", "unknown stroke"),
    ("video,frame\nr.mp4,three\n", ".csv", "whole number"),
    ('{"clips": {"r": {"handedness": "both"}}}', ".json", "handedness"),
    ("{not json", ".json", "not valid JSON"),
    ("frame\n3\n", ".csv", "video,frame"),
    ("x", ".txt", ".json or .csv"),
])
def test_bad_annotations_are_user_errors(tmp_path, text, suffix, message):
    path = tmp_path / f"labels{suffix}"
    path.write_text(text)
    with pytest.raises(UserError, match=message):
        load_annotations(path)


def test_missing_annotation_file(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_annotations(tmp_path / "nope.json")


def _swinging_joints(T: int, fps: float, swing_frames: list[int], arm: str) -> np.ndarray:
    """Joints standing still except one wrist that whips through a fast arc at each swing frame."""
    pos = np.zeros((T, NUM_JOINTS, 3))
    pos[:, JOINT_INDEX["Head"], 2] = 1.7
    pos[:, :, 2] += 1.0
    wrist = JOINT_INDEX[f"{arm}_Wrist"]
    t = np.arange(T)
    x = sum(1.2 * np.tanh((t - f) / 2.0) for f in swing_frames)  # ~18 m/s peaks at 30 fps
    pos[:, wrist, 0] = x
    pos[:, wrist, 2] = 1.0
    pos[:, JOINT_INDEX["L_Wrist" if arm == "R" else "R_Wrist"], 0] = 0.02 * np.sin(t)
    return pos


def test_contacts_proposed_at_wrist_speed_peaks_and_handedness():
    fps, T = 30.0, 150
    pos = _swinging_joints(T, fps, [30, 75, 120], "R")
    valid = np.ones(T, dtype=bool)
    assert guess_handedness(wrist_speeds(pos, fps), valid) == ("right", True)
    contacts = propose_contacts(pos, np.broadcast_to(np.eye(3), (T, 3, 3)), valid, fps, "right")
    assert [c.frame for c in contacts] == pytest.approx([30, 75, 120], abs=1)
    assert all(c.own and c.stroke in ("forehand", "backhand") for c in contacts)
    # invalid frames propose nothing
    valid[60:90] = False
    assert [c.frame for c in propose_contacts(pos, np.broadcast_to(np.eye(3), (T, 3, 3)), valid, fps, "right")] == pytest.approx([30, 120], abs=1)
    left = _swinging_joints(T, fps, [50], "L")
    assert guess_handedness(wrist_speeds(left, fps), valid) == ("left", True)
    still = np.zeros((T, NUM_JOINTS, 3))
    assert guess_handedness(wrist_speeds(still, fps), valid) == ("right", False)
