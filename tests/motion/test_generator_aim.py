"""Aimed swings (tennislab.motion.generator.aim): the face and the head's path at contact send a
typical ball deep into the far court, as the tennis environment plays the contact."""

from __future__ import annotations

import numpy as np
import pytest

from tennislab.motion.generator import GRIPS, generate_clips
from tennislab.motion.generator.aim import (
    NOMINAL_INCOMING, choose_faces, face_and_path, meet_midstep, racket_track, returns, steer_tangents,
)
from tennislab.physics.forecast import forecast_shot
from tennislab.sim.world import ball_flight

MINUTES = 0.3


def _returns(style: str, swings: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per groundstroke contact: the head's chord midpoint miss of the planned contact (m), whether
    the nominal ball met at mid-step lands in the far court, and the head's speed over the step."""
    miss, landed, speed = [], [], []
    flight = ball_flight("hard", 120)
    for clip in generate_clips(style, MINUTES, seed=5, swings=swings):
        centre, quat = racket_track(clip, GRIPS[style])
        for c in clip.contacts:
            if not c.own or c.stroke == "serve" or c.frame < 1:
                continue
            k = c.frame
            hit = meet_midstep(centre[k - 1:k], quat[k - 1:k], centre[k:k + 1], quat[k:k + 1], NOMINAL_INCOMING[None], 1.0 / clip.fps)
            shot = forecast_shot(hit.pos, hit.vel, hit.spin, flight, target_side=1)
            miss.append(np.linalg.norm(0.5 * (centre[k - 1] + centre[k]) - np.array(c.position)))
            landed.append(bool(hit.hit[0] and shot.lands_in[0]))
            speed.append(np.linalg.norm(centre[k] - centre[k - 1]) * clip.fps)
    return np.array(miss), np.array(landed), np.array(speed)


@pytest.mark.parametrize("style", ["rh1", "lh2"])
def test_aimed_swings_return_the_typical_ball_into_the_court_where_keyed_ones_do_not(style):
    miss, landed, speed = _returns(style, "aimed")
    assert len(landed) >= 5
    # the contact is where the environment meets the ball: halfway through the step that ends on its frame
    assert miss.max() < 1e-6
    assert landed.mean() >= 0.8, f"only {landed.mean():.2f} of aimed returns land in"
    assert speed.max() < 24.5  # the head is slowed to a realistic pace through contact
    _, keyed_landed, _ = _returns(style, "keyed")
    assert keyed_landed.mean() <= 0.3


def test_keyed_swings_are_the_default_and_carry_no_aim_marker():
    default = list(generate_clips("rh1", 0.1, seed=2))
    keyed = list(generate_clips("rh1", 0.1, seed=2, swings="keyed"))
    aimed = list(generate_clips("rh1", 0.1, seed=2, swings="aimed"))
    assert all(np.array_equal(a.rotations, b.rotations) for a, b in zip(default, keyed))
    assert "swings" not in default[0].meta and aimed[0].meta["swings"] == "aimed"
    # aiming changes the swings, not the plan: the same points, contacts and footwork timing
    assert [c.frame for c in aimed[0].contacts] == [c.frame for c in keyed[0].contacts]
    assert not np.allclose(aimed[0].rotations, keyed[0].rotations)


def test_the_face_search_lands_returns_near_their_targets():
    contact = np.array([[0.5, -12.0, 0.9], [-1.0, -11.5, 1.0], [2.0, -12.5, 0.8]])
    target = np.array([[2.0, 9.0], [-2.5, 8.0], [0.0, 10.0]])
    speed = np.array([24.0, 24.0, 18.0])  # HEAD_SPEED_MAX: a faster slice floats long
    normal, path, landing = choose_faces(contact, speed, np.array([25.0, 25.0, -15.0]), target)
    assert np.linalg.norm(landing - target, axis=1).max() < 0.5
    # the path is the face normal lifted by the stroke's angle in its vertical plane
    lift = np.degrees(np.arcsin(path[:, 2]) - np.arcsin(normal[:, 2]))
    assert np.allclose(lift, [25.0, 25.0, -15.0], atol=1e-6)
    again = returns(contact, normal, speed[:, None] * path)
    assert again.lands_in.all() and again.clears_net.all()


def test_face_and_path_are_unit_vectors_toward_the_far_court():
    normal, path = face_and_path(np.array([0.0, 0.3]), np.array([0.1, -0.2]), np.array([25.0, 0.0]))
    assert np.allclose(np.linalg.norm(normal, axis=1), 1.0) and np.allclose(np.linalg.norm(path, axis=1), 1.0)
    assert (normal[:, 1] > 0).all() and np.allclose(path[1], normal[1])


def test_steering_makes_up_the_asked_velocity_through_the_jacobian():
    rng = np.random.default_rng(0)
    n = 4
    tangent = rng.normal(size=(n, 75))
    jac_c = rng.normal(size=(n, 3, 75))
    jac_n = 1e-3 * rng.normal(size=(n, 3, 75))
    miss = rng.normal(size=(n, 3))
    steered = steer_tangents(tangent, jac_n, [(jac_c, miss, 1.0)])
    made_up = np.einsum("nij,nj->ni", jac_c, steered - tangent)
    assert np.abs(made_up - miss).max() < 0.05
    # only the steered joints move; and no miss, (almost) no change
    from tennislab.motion.generator.aim import steered_dofs

    assert np.array_equal(steered[:, ~steered_dofs()], tangent[:, ~steered_dofs()])
    still = steer_tangents(tangent, jac_n, [(jac_c, np.zeros((n, 3)), 1.0)])
    assert np.abs(still - tangent).max() < 1e-2
