import numpy as np
import pytest

from tennislab.control.balls import HIT, IDLE, INCOMING, MISSED, BallRound, BallRules, forecast_returns, spin_rps, spin_sign
from tennislab.physics.forecast import ESTIMATE_HZ
from tennislab.physics.launcher import sample_launches
from tennislab.physics.racket import RacketHead
from tennislab.physics.world import BallFlight
from tennislab.sim.world import ball_flight

DT = 1.0 / 360.0
FACE_TO_NET = np.array([[np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0]])
"""a head frame whose face normal (z) points along +y, toward the net"""


def _round(n=1):
    return BallRound(n, BallFlight(substep_hz=360.0), RacketHead(radius_m=0.143, thickness_m=0.02), BallRules(linger_s=0.2))


def _fly(balls, frames, head_pos, root=(0.0, -12.5), quat=FACE_TO_NET):
    n = balls.n
    head = (np.tile(head_pos, (n, 1)), np.tile(quat, (n, 1)))
    hits = np.zeros(n, bool)
    for _ in range(frames):
        hits |= balls.step(head, head, DT, np.tile(root, (n, 1)), np.full(n, "forehand"))
    return hits


def test_a_ball_into_a_still_racket_is_returned_and_lands_where_recorded():
    balls = _round()
    target = np.array([[0.0, 9.0]])
    # Straight at a racket face 1 m up, fast and flat toward the near side.
    balls.launch(np.array([True]), np.array([[0.0, -8.0, 1.0]]), np.array([[0.0, -25.0, 0.0]]), np.zeros((1, 3)), target, np.array([True]), np.array([[0.0, -12.5]]), np.array([7]))
    hits = _fly(balls, 360 * 3, np.array([0.0, -11.0, 1.0]))
    s = balls.shots
    assert hits[0] and s["hit"][0] and balls.state[0] in (HIT, IDLE)
    assert 0.0 < s["out_speed"][0] < 25.0 * 1.01
    assert s["hit_frame"][0] == 0 and s["stroke"][0] == "forehand"
    # The return flies back over the net; its first bounce is recorded with its error to the target.
    assert np.isfinite(s["bounce"][0]).all()
    assert s["bounce_in"][0] == (abs(s["bounce"][0, 0]) <= 4.115 and 0 < s["bounce"][0, 1] <= 11.885)
    if s["bounce_in"][0]:
        assert s["bounce_error"][0] == pytest.approx(np.linalg.norm(s["bounce"][0] - target[0]))
    balls.finish(np.array([True]))
    table = balls.take_finished()
    assert len(table) == 1 and table["session"][0] == 7


def test_a_ball_past_the_player_is_missed_and_then_out_of_play():
    balls = _round()
    balls.launch(np.array([True]), np.array([[3.0, -8.0, 1.0]]), np.array([[0.0, -25.0, 0.0]]), np.zeros((1, 3)),
                 np.array([[0.0, 9.0]]), np.array([True]), np.array([[0.0, -12.5]]), np.array([0]))
    _fly(balls, 150, np.array([0.0, -11.0, 1.0]))
    assert balls.state[0] == MISSED and not balls.shots["hit"][0]
    _fly(balls, 360, np.array([0.0, -11.0, 1.0]))
    assert balls.state[0] == IDLE and not balls.in_play[0]


def test_incoming_bounce_and_spin_of_launcher_balls():
    launch = sample_launches(16, 3)
    balls = _round(16)
    every = np.ones(16, bool)
    balls.launch(every, launch.pos, launch.vel, launch.spin, np.zeros((16, 2)), every, np.zeros((16, 2)), np.arange(16))
    assert (spin_sign(launch.vel, launch.spin) > 0).all(), "the launcher sends topspin"
    assert np.allclose(np.abs(balls.shots["incoming_spin_rps"]), np.linalg.norm(launch.spin, axis=1) / (2 * np.pi))
    _fly(balls, int(2.0 * 360), np.array([0.0, -30.0, 1.0]))
    assert np.allclose(balls.shots["incoming_bounce"], launch.bounce_pos[:, :2], atol=0.02)


def test_handoff_keeps_the_hitters_row_until_its_bounce():
    balls = _round()
    one = np.array([True])
    balls.launch(one, np.array([[0.0, -8.0, 1.0]]), np.array([[0.0, -25.0, 0.0]]), np.zeros((1, 3)),
                 np.array([[0.0, 9.0]]), one, np.array([[0.0, -12.5]]), np.array([0]))
    for _ in range(360):
        if _fly(balls, 1, np.array([0.0, -11.0, 1.0]))[0]:
            break
    assert balls.shots["hit"][0]
    balls.handoff(one, np.array([[1.0, -9.0]]), one, np.array([[0.0, 13.0]]), np.array([1]))
    assert balls.side[0] == 1 and balls.state[0] == INCOMING and balls.shots["hitter"][0] == 1
    assert balls.pending["hit"][0], "the hitter's row waits for its bounce"
    _fly(balls, 360 * 2, np.array([0.0, 30.0, 1.0]), root=(0.0, 13.0))
    done = balls.take_finished()
    assert len(done) == 1 and done["hitter"][0] == 0 and np.isfinite(done["bounce"][0]).all()
    assert np.allclose(balls.shots["incoming_bounce"][0], done["bounce"][0]), "one bounce, seen by both rows"


def test_spin_rps_sign_follows_the_flight_direction():
    vel = np.array([[0.0, 20.0, 0.0], [0.0, -20.0, 0.0]])
    top = np.array([[-2 * np.pi * 10, 0.0, 0.0], [2 * np.pi * 10, 0.0, 0.0]])
    assert np.allclose(spin_rps(vel, top), [10.0, 10.0])
    assert np.allclose(spin_rps(vel, -top), [-10.0, -10.0])


def test_a_return_still_in_the_air_at_the_next_launch_is_scored_where_it_lands():
    """A new launch (or the episode's end) closes the shot: a return that has not bounced yet is
    flown on to its first bounce, exactly where it would have come down."""
    launch = (np.array([True]), np.array([[0.0, -8.0, 1.0]]), np.array([[0.0, -25.0, 0.0]]), np.zeros((1, 3)), np.array([[0.0, 9.0]]),
              np.array([True]), np.array([[0.0, -12.5]]), np.array([0]))
    full, cut = _round(), _round()
    for balls in (full, cut):
        balls.launch(*launch)
    _fly(full, 360 * 3, np.array([0.0, -11.0, 1.0]))
    _fly(cut, 90, np.array([0.0, -11.0, 1.0]))
    assert cut.shots["hit"][0] and np.isnan(cut.shots["bounce"][0]).all(), "a quarter second on, the return is still flying"
    cut.launch(*launch)
    full.finish(np.array([True]))
    landed, flown = full.take_finished(), cut.take_finished()
    assert len(flown) == 1 and np.isfinite(flown["bounce"][0]).all()
    assert np.allclose(flown["bounce"][0], landed["bounce"][0], atol=0.05), "where the return came down when it flew on"
    assert flown["bounce_in"][0] == landed["bounce_in"][0]


def test_the_bounce_estimate_rate_lands_returns_where_the_simulations_flight_does():
    """ESTIMATE_HZ trades substeps for accuracy: the returns it judges must bounce where the 1 kHz
    flight puts them (well under the 1 cm a target's error is read to) and on the same side of
    every line; a rate too coarse for fast, heavily spun returns fails this."""
    rng = np.random.default_rng(7)
    n = 600
    speed, elev, az = rng.uniform(8, 45, n), np.radians(rng.uniform(-8, 35, n)), np.radians(rng.uniform(-20, 20, n))
    vel = np.stack([speed * np.cos(elev) * np.sin(az), speed * np.cos(elev) * np.cos(az), speed * np.sin(elev)], 1)
    pos = np.stack([rng.uniform(-5, 5, n), rng.uniform(-14, -6, n), rng.uniform(0.2, 2.8, n)], 1)
    axis = rng.normal(size=(n, 3))
    spin = axis / np.linalg.norm(axis, axis=1, keepdims=True) * rng.uniform(0, 2 * np.pi * 100, n)[:, None]
    fine = ball_flight("hard", 1000.0)
    balls = BallRound(n, fine, RacketHead())
    side = np.ones(n, int)
    exact = forecast_returns(pos, vel, spin, fine, side)
    estimate = forecast_returns(pos, vel, spin, balls.estimate_flight, side)
    assert balls.estimate_flight.substep_hz == ESTIMATE_HZ
    np.testing.assert_array_equal(estimate.bounced, exact.bounced)
    np.testing.assert_array_equal(estimate.lands_in, exact.lands_in)
    np.testing.assert_array_equal(estimate.hit_net, exact.hit_net)
    clean = exact.bounced & ~exact.hit_net
    assert clean.sum() > n // 2
    error = np.linalg.norm(estimate.bounce_pos[clean] - exact.bounce_pos[clean], axis=1)
    assert np.median(error) < 1e-5 and error.max() < 0.01
    np.testing.assert_allclose(estimate.net_clearance[clean], exact.net_clearance[clean], atol=1e-3)
