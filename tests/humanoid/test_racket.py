import numpy as np
import pytest

from tennislab.errors import UserError
from tennislab.humanoid.racket import GRIPS, MIRROR_X, RacketConfig, racket_frame_in_wrist, racket_head_in_wrist


@pytest.mark.parametrize("handedness", ["right", "left"])
@pytest.mark.parametrize("grip", GRIPS)
def test_frame_is_a_proper_rotation_and_the_head_lies_up_the_shaft(handedness, grip):
    cfg = RacketConfig()
    frame = racket_frame_in_wrist(cfg, handedness, grip)
    np.testing.assert_allclose(frame.rotation.T @ frame.rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(frame.rotation) == pytest.approx(1.0)
    # butt-to-head-centre distance along the shaft: handle length plus the head radius
    along = frame.head_centre_in_racket()
    np.testing.assert_allclose(along, [cfg.handle_length_m - cfg.grip_from_butt_m + cfg.head_radius_m, 0, 0], atol=1e-12)
    # the racket leaves the hand away from the elbow (outward along the forearm)
    outward = 1.0 if handedness == "right" else -1.0
    assert outward * frame.shaft[0] > 0.5
    centre, normal, axis = racket_head_in_wrist(cfg, handedness, grip)
    np.testing.assert_allclose(centre, frame.head_centre)
    assert abs(normal @ axis) < 1e-12


def test_left_hand_is_the_mirror_of_the_right():
    for grip in GRIPS:
        right = racket_frame_in_wrist(RacketConfig(), "right", grip)
        left = racket_frame_in_wrist(RacketConfig(), "left", grip)
        np.testing.assert_allclose(left.head_centre, MIRROR_X @ right.head_centre)
        np.testing.assert_allclose(left.second_grip, MIRROR_X @ right.second_grip)
        np.testing.assert_allclose(left.normal, MIRROR_X @ right.normal)
        np.testing.assert_allclose(left.shaft, MIRROR_X @ right.shaft)


def test_semi_western_turns_the_face_45_degrees_about_the_shaft_closing_it():
    eastern = racket_frame_in_wrist(RacketConfig(), "right", "eastern")
    semi = racket_frame_in_wrist(RacketConfig(), "right", "semi_western")
    np.testing.assert_allclose(semi.shaft, eastern.shaft)
    np.testing.assert_allclose(semi.head_centre, eastern.head_centre)
    assert np.degrees(np.arccos(semi.normal @ eastern.normal)) == pytest.approx(45.0)
    # eastern face is parallel to the palm (normal = palm normal, -z); semi-western tilts away from the thumb (+y)
    np.testing.assert_allclose(eastern.normal, [0, 0, -1], atol=1e-12)
    assert semi.normal[1] < 0


def test_mass_split_puts_the_centre_of_mass_at_the_balance_point():
    cfg = RacketConfig(balance_m=0.34)
    f = cfg.head_mass_fraction()
    com = (1 - f) * 0.5 * cfg.handle_length_m + f * (cfg.handle_length_m + cfg.head_radius_m)
    assert com == pytest.approx(0.34)


def test_bad_racket_and_options_are_user_errors():
    with pytest.raises(UserError):
        racket_frame_in_wrist(RacketConfig(length_m=0.3), "right", "eastern")
    with pytest.raises(UserError):
        racket_frame_in_wrist(RacketConfig(balance_m=0.05), "right", "eastern")
    with pytest.raises(UserError):
        racket_frame_in_wrist(RacketConfig(), "right", "western")  # type: ignore[arg-type]
    with pytest.raises(UserError):
        racket_frame_in_wrist(RacketConfig(), "both", "eastern")  # type: ignore[arg-type]


def test_contact_head_returns_the_measured_share_of_the_impact_speed_and_keeps_momentum():
    """A ball fired at the centre of a still head comes back at the apparent restitution (0.41,
    facts.md), not the strings' 0.9; a moving head passes on what momentum conservation allows."""
    from tennislab.physics.ball import BallParams
    from tennislab.physics.racket import swept_racket_hit

    air = BallParams(air_density=0.0, gravity=1e-12)
    racket = RacketConfig()
    head = racket.contact_head(air)
    facing_y = np.array([[np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0.0, 0.0]])  # local z along +y
    dt = 1 / 120

    def fire(ball_speed, head_speed):
        p0, v0 = np.array([[0.0, 0.1, 0.0]]), np.array([[0.0, -ball_speed, 0.0]])
        c0 = np.zeros((1, 3))
        c1 = c0 + [0.0, head_speed * dt, 0.0]
        res = swept_racket_hit(p0, v0, p0 + v0 * dt, v0, np.zeros((1, 3)), c0, facing_y, c1, facing_y, dt, head, air)
        assert res.hit[0]
        return res.vel[0]

    np.testing.assert_allclose(fire(20.0, 0.0), [0.0, 0.41 * 20.0, 0.0], atol=1e-9)
    m, big_m = air.mass_kg, head.effective_mass_kg
    # The head keeps its prescribed speed (a driven racket); the ball gets the impulse of a
    # collision with mass M at restitution 0.9: dv = (1 + e) M / (m + M) * closing speed.
    assert fire(20.0, 25.0)[1] == pytest.approx(-20.0 + 1.9 * big_m / (m + big_m) * 45.0, rel=1e-9)
    with pytest.raises(UserError, match="apparent_restitution"):
        RacketConfig(apparent_restitution=0.95).contact_head()
