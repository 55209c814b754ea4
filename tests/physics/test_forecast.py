import numpy as np

from tennislab.court.geometry import net_height
from tennislab.physics.ball import BallParams
from tennislab.physics.forecast import RollingForecast, forecast_positions, forecast_shot
from tennislab.physics.world import BOUNCE, BallFlight

FLIGHT = BallFlight()
R = BallParams().radius_m


def incoming(n, seed=0):
    rng = np.random.default_rng(seed)
    pos = np.stack([rng.uniform(-3, 3, n), rng.uniform(11, 12.5, n), rng.uniform(1, 1.5, n)], 1)
    vel = np.stack([rng.uniform(-2, 2, n), rng.uniform(-32, -24, n), rng.uniform(2, 6, n)], 1)
    spin = np.stack([rng.uniform(0, 300, n), np.zeros(n), np.zeros(n)], 1)
    return pos, vel, spin


def test_positions_are_the_simulation_at_the_control_rate_current_first():
    pos, vel, spin = incoming(8)
    got = forecast_positions(pos, vel, spin, FLIGHT, frames=10, rate_hz=30.0)
    assert got.shape == (8, 10, 3)
    np.testing.assert_array_equal(got[:, 0], pos)
    p, v, w = pos, vel, spin
    for k in range(1, 10):  # the physics stepping the simulation does at 120 Hz, 4 steps a frame
        for _ in range(4):
            p, v, w, _ = FLIGHT.step(p, v, w, 1 / 120)
        np.testing.assert_allclose(got[:, k], p, atol=1e-6)


def test_shot_forecast_finds_the_bounce_the_flight_makes():
    pos, vel, spin = incoming(6, seed=1)
    shot = forecast_shot(pos, vel, spin, FLIGHT)
    assert shot.bounced.all()
    p, v, w, t, first = pos, vel, spin, 0.0, np.full(6, np.nan)
    first_pos = np.full((6, 3), np.nan)
    while np.isnan(first).any():
        p, v, w, ev = FLIGHT.step(p, v, w, 1 / 120)
        tb, pb = ev.first(BOUNCE, 6)
        new = np.isnan(first) & ~np.isnan(tb)
        first[new], first_pos[new] = t + tb[new], pb[new]
        t += 1 / 120
    np.testing.assert_allclose(shot.bounce_time, first, atol=1e-6)
    np.testing.assert_allclose(shot.bounce_pos, first_pos, atol=1e-5)
    assert np.allclose(shot.bounce_pos[:, 2], R, atol=1e-6)


def test_in_out_and_net_clearance():
    # From the near baseline toward the far half: deep in, long, wide, into the net, a high loop.
    pos = np.tile([0.0, -11.0, 1.0], (5, 1))
    vel = np.array([[0.0, 22.0, 5.0], [0.0, 40.0, 6.0], [9.0, 20.0, 5.0], [0.0, 25.0, 1.5], [0.0, 12.0, 9.0]])
    shot = forecast_shot(pos, vel, np.zeros((5, 3)), FLIGHT)
    np.testing.assert_array_equal(shot.bounced, [True] * 5)
    np.testing.assert_array_equal(shot.lands_in, [True, False, False, False, True])
    np.testing.assert_array_equal(shot.hit_net, [False, False, False, True, False])
    np.testing.assert_array_equal(shot.clears_net, [True, True, True, False, True])
    assert np.all(shot.net_clearance[[0, 1, 2, 4]] > 0)
    assert np.isnan(shot.net_clearance[3])  # never crossed
    assert shot.bounce_pos[3, 1] < 0  # dropped on its own side
    # Clearance is the ball's bottom over the cord at the crossing: check one by hand.
    p, v, w = pos[:1], vel[:1], np.zeros((1, 3))
    while p[0, 1] < 0:
        prev = p
        p, v, w, _ = BallFlight().step(p, v, w, 1 / 2000)
    z_cross = prev[0, 2] + (p[0, 2] - prev[0, 2]) * (-prev[0, 1]) / (p[0, 1] - prev[0, 1])
    assert abs(shot.net_clearance[0] - (z_cross - R - net_height(0.0))) < 2e-3


def test_target_side_can_be_given():
    pos = np.array([[0.0, -11.0, 1.0]])
    vel = np.array([[0.0, 22.0, 5.0]])
    assert forecast_shot(pos, vel, np.zeros((1, 3)), FLIGHT, target_side=1).lands_in[0]
    assert not forecast_shot(pos, vel, np.zeros((1, 3)), FLIGHT, target_side=-1).lands_in[0]


def test_rolling_forecast_matches_a_fresh_one_and_resets_rows():
    pos, vel, spin = incoming(5, seed=2)
    rolling = RollingForecast(FLIGHT, 5)
    rolling.reset(np.ones(5, bool), pos, vel, spin)
    p, v, w = pos, vel, spin
    for _ in range(12):  # through the bounce
        got = rolling.advance()
        p, v, w, _ = FLIGHT.step(p, v, w, 1 / 30)
        np.testing.assert_allclose(got, forecast_positions(p, v, w, FLIGHT), atol=1e-6)
    hit = np.array([True, False, False, False, False])
    v2 = v.copy()
    v2[0] = [0.0, 30.0, 5.0]  # a racket sent ball 0 back
    got = rolling.reset(hit, p[hit], v2[hit], w[hit])
    np.testing.assert_allclose(got, forecast_positions(p, v2, w, FLIGHT), atol=1e-6)
