import numpy as np
import torch
from scipy.spatial.transform import Rotation

from tennislab.control.face import solve_turns
from tennislab.humanoid.racket import RacketConfig
from tennislab.physics.forecast import forecast_shot
from tennislab.physics.surface import sphere_impact
from tennislab.sim.world import ball_flight

FLIGHT = ball_flight("hard", 120)
HEAD = RacketConfig().contact_head(FLIGHT.params)


def contacts(face_down_deg):
    """Forehand-like contacts: a ball rising toward the near baseline met by a head moving forward
    and up, its face tilted down by `face_down_deg` (the return goes into the net or the near half)."""
    m = len(face_down_deg)
    rot = []
    for down in face_down_deg:
        normal = np.array([0.0, np.cos(np.radians(down)), -np.sin(np.radians(down))])
        r, _ = Rotation.align_vectors([normal], [[0.0, 0.0, 1.0]])
        rot.append(Rotation.from_euler("z", 25, degrees=True) * r if down > 50 else r)
    quat = np.array([np.roll(r.as_quat(), 1) for r in rot])  # wxyz
    return {"ball_pos": np.tile([0.5, -11.5, 0.9], (m, 1)), "ball_vel": np.tile([0.5, -18.0, 2.0], (m, 1)),
            "ball_spin": np.tile([-60.0, 0.0, 0.0], (m, 1)), "normal": np.array([r.apply([0.0, 0.0, 1.0]) for r in rot]),
            "head_vel": np.tile([0.0, 14.0, 3.0], (m, 1)), "head_quat": quat}


def bounce(contact, normal):
    vel, spin, _ = sphere_impact(contact["ball_vel"], contact["ball_spin"], normal, contact["head_vel"], HEAD.restitution, HEAD.friction,
                                 0.0, FLIGHT.params, HEAD.effective_mass_kg)
    return forecast_shot(contact["ball_pos"], vel, spin, FLIGHT, target_side=np.ones(len(normal), int), horizon_s=3.0, chunk_s=0.1)


def test_the_solved_turn_of_the_racket_sends_the_return_onto_its_target():
    contact = contacts([20.0, 28.0, 10.0, 60.0])
    target = np.array([[0.0, 9.0], [2.0, 10.0], [-2.5, 8.0], [0.0, 9.0]])
    assert not bounce(contact, contact["normal"]).lands_in[:3].any(), "as they are, the returns land out"
    solved = solve_turns(contact, target, np.ones(4, int), HEAD, FLIGHT)
    assert solved.lands_in[:3].all() and (solved.error_m[:3] < 1.0).all()
    assert not solved.lands_in[3], "60 degrees down is beyond the 40-degree turn the solve allows"
    # The turn is in the head's frame: applied to the racket it carries the face onto the solved one.
    racket = [Rotation.from_quat(np.roll(q, -1)) for q in contact["head_quat"]]
    turned = np.array([(r * Rotation.from_rotvec(t)).apply([0.0, 0.0, 1.0]) for r, t in zip(racket, solved.turn)])
    shot = bounce(contact, turned)
    assert shot.lands_in[:3].all()
    assert np.allclose(np.linalg.norm(shot.bounce_pos[:3, :2] - target[:3], axis=1), solved.error_m[:3], atol=1e-6)
    assert np.abs(solved.turn[:, 2]).max() < 1e-9, "no roll about the face normal: it would not change the face"
    assert (np.degrees(np.linalg.norm(solved.turn, axis=1)) <= 40.0 + 1e-6).all()
