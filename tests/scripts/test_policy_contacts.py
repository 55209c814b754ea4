import numpy as np

from tennislab.control.policy import Controller
from tennislab.eval.protocol import run_sessions
from tests.conftest import REPO
from tests.scripts import load_script


def test_every_contact_of_the_protocol_sessions_is_kept_with_its_head_and_face():
    script = load_script("policy_contacts")
    controller = Controller.load(REPO / "models/control/rh1/policy.pt")
    kept, _ = script.contacts(controller, "kinematic", sessions=16, seed=11, balls=2)
    shots, _ = run_sessions(controller, 16, 2, batch=16, seed=11, keep=0, progress=False)
    assert len(kept["normal"]) == int(shots["hit"].sum()) >= 3, "one row per hit of the same sessions"
    assert np.allclose(np.linalg.norm(kept["normal"], axis=1), 1.0, atol=1e-5)
    assert np.allclose(np.einsum("ij,ij->i", kept["normal"], kept["shaft"]), 0.0, atol=1e-5), "the face normal is across the shaft"
    assert (kept["ball_vel"][:, 1] < 0).all(), "the ball was coming toward the near player before its contact"
    assert np.isfinite(kept["head_vel"]).all() and (np.linalg.norm(kept["head_vel"], axis=1) < 60).all()
    # each contact's own face solved on the environment's exact contact state, within the solve's 40 degrees
    assert len(kept["needed_turn_deg"]) == len(kept["solved_in"]) == len(kept["normal"])
    assert ((kept["needed_turn_deg"] >= 0) & (kept["needed_turn_deg"] <= 40.0 + 1e-6)).all()
    # the spin each contact's ball was asked for, as the shot table keeps it
    assert kept["asked_topspin"].dtype == bool and len(kept["asked_topspin"]) == len(kept["normal"])
    assert kept["asked_topspin"].sum() == int((shots["target_topspin"] & shots["hit"]).sum())


def test_a_rotation_keeps_lengths_and_turns_by_its_angle():
    script = load_script("policy_contacts")
    v, axis = np.array([[0.0, 1.0, 0.0]]), np.array([[1.0, 0.0, 0.0]])
    turned = script._rotate(v, axis, np.pi / 2)
    assert np.allclose(turned, [[0.0, 0.0, 1.0]])


def test_the_face_aim_saw_every_contact_in_its_own_frame_and_most_a_frame_ahead():
    script = load_script("policy_contacts")
    controller = Controller.load(REPO / "models/control/rh1/policy.pt").with_constraints(True, True)
    kept, _ = script.contacts(controller, "kinematic", sessions=4, seed=11, balls=2)
    assert len(kept["aim_when"]) == len(kept["normal"]) >= 3
    # the aim's last probe is the frame played: a contact it did not see would be a probe that is not play
    assert ((kept["aim_when"] >= 0) & (kept["aim_when"] < 1)).all()
    foreseen = np.nan_to_num(kept["aim_when_before"], nan=-1.0)
    assert ((foreseen < 0) | ((foreseen >= 1) & (foreseen < 2))).all(), "a frame ahead is the look-ahead's second frame"
    assert (foreseen >= 1).mean() > 0.5
