import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tennislab.physics.ball import BallParams, HermitePath, acceleration, rk4_step
from tennislab.physics.surface import SURFACES, bounce
from tennislab.physics.world import BOUNCE, BallFlight

P = BallParams()


def eq10_reference(v, w, p=P):
    """Paper eq. 10 written out for one ball, independently of the batched code."""
    speed = math.sqrt(v @ v)
    area = math.pi * p.radius_m**2
    drag = -0.5 * p.air_density * area * p.drag_coefficient * speed * v
    spin_speed = math.sqrt(w @ w) * p.radius_m
    force = drag
    if spin_speed > 0:
        c_l = 1.0 / (2.0 + speed / spin_speed)
        axis = np.cross(w, v)
        force = force + 0.5 * p.air_density * area * c_l * speed**2 * axis / math.sqrt(axis @ axis)
    return force / p.mass_kg + np.array([0.0, 0.0, -p.gravity])


def test_acceleration_matches_eq10_for_random_balls():
    rng = np.random.default_rng(0)
    vel = rng.normal(size=(64, 3)) * 20
    spin = rng.normal(size=(64, 3)) * 200
    spin[:8] = 0.0  # no spin: no Magnus
    got = acceleration(vel, spin, P)
    want = np.array([eq10_reference(v, w) for v, w in zip(vel, spin)])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_topspin_pushes_down_backspin_up_and_spin_along_the_flight_does_nothing():
    vel = np.array([[0.0, 30.0, 0.0]] * 3)
    spin = np.array([[-300.0, 0, 0], [300.0, 0, 0], [0, 300.0, 0]])  # top, back, gyro (axis along v)
    acc = acceleration(vel, spin, P)
    g = -P.gravity
    assert acc[0, 2] < g - 5 and acc[1, 2] > g + 5
    assert np.isclose(acc[2, 2], g)
    # C_L = 1/(2 + v/v_spin): here v_spin = 10.05 m/s, v = 30 m/s
    c_l = 1 / (2 + 30 / (300 * P.radius_m))
    assert np.isclose(acc[1, 2] - g, P.aero_factor * c_l * 900)


def _reference_bounce(p0, v0, w):
    """solve_ivp (DOP853, tight tolerance) to the first contact of the ball with the court."""
    def rhs(_, y):
        return np.concatenate([y[3:], eq10_reference(y[3:], w)])

    def ground(_, y):
        return y[2] - P.radius_m
    ground.terminal, ground.direction = True, -1
    sol = solve_ivp(rhs, (0, 10), np.concatenate([p0, v0]), method="DOP853", rtol=1e-12, atol=1e-12, events=ground)
    return sol.t_events[0][0], sol.y_events[0][0]


@pytest.mark.parametrize("spin", [(0.0, 0.0, 0.0), (-250.0, 0.0, 40.0), (300.0, 20.0, 0.0)])
def test_flight_and_bounces_match_solve_ivp_within_1_cm(spin):
    p0, v0, w = np.array([1.0, 11.5, 1.2]), np.array([-2.0, -28.0, 4.0]), np.array(spin)
    flight = BallFlight(surface=SURFACES["hard"])
    pos, vel, sp = p0[None], v0[None], w[None]
    bounces, t = [], 0.0
    while len(bounces) < 2 and t < 6:
        pos, vel, sp, ev = flight.step(pos, vel, sp, 1 / 120)
        bounces += [(t + ev.t[i], ev.pos[i]) for i in range(len(ev.t)) if ev.kind[i] == BOUNCE]
        t += 1 / 120
    # First bounce from the launch, second from the reference's own post-bounce state.
    t1, y1 = _reference_bounce(p0, v0, w)
    assert abs(bounces[0][0] - t1) < 1e-4
    assert np.linalg.norm(bounces[0][1] - y1[:3]) < 0.01
    v_after, w_after, _ = bounce(y1[None, 3:], w[None], flight.surface, P)
    t2, y2 = _reference_bounce(y1[:3] + [0, 0, 1e-12], v_after[0], w_after[0])
    assert np.linalg.norm(bounces[1][1] - y2[:3]) < 0.01
    assert abs(bounces[1][0] - (t1 + t2)) < 1e-3


def test_rk4_is_fourth_order():
    p0, v0, w = np.array([[0.0, 0.0, 2.0]]), np.array([[5.0, 30.0, 6.0]]), np.array([[-200.0, 50.0, 0.0]])

    def fly(n):
        p, v = p0, v0
        for _ in range(n):
            p, v = rk4_step(p, v, w, 0.4 / n, P)
        return p
    exact = fly(640)
    e1, e2 = np.linalg.norm(fly(10) - exact), np.linalg.norm(fly(20) - exact)
    assert 12 < e1 / e2 < 20  # halving h divides the error by ~16


def test_hermite_path_interpolates_the_step_ends_and_bounds_its_speed():
    rng = np.random.default_rng(1)
    p0, v0, p1, v1 = (rng.normal(size=(5, 3)) for _ in range(4))
    path = HermitePath.between(p0, v0, p1, v1, 0.01)
    np.testing.assert_allclose(path.at(np.zeros(5)), p0)
    np.testing.assert_allclose(path.at(np.ones(5)), p1, atol=1e-12)
    np.testing.assert_allclose(path.velocity(np.zeros(5)), v0, atol=1e-9)
    np.testing.assert_allclose(path.velocity(np.ones(5)), v1, atol=1e-9)
    s = np.linspace(0, 1, 101)
    dense = path.at(np.broadcast_to(s, (5, 101)))
    speed = np.linalg.norm(np.diff(dense, axis=1), axis=2) / 0.01
    assert np.all(speed.max(axis=1) <= path.speed_bound() + 1e-9)


def test_topspin_dips_and_backspin_floats_in_flight():
    from tennislab.physics.forecast import forecast_shot

    pos = np.tile([0.0, -11.0, 1.0], (3, 1))
    vel = np.tile([0.0, 25.0, 5.0], (3, 1))
    spin = np.array([[-300.0, 0, 0], [0.0, 0, 0], [300.0, 0, 0]])  # moving +y: -x is topspin
    shot = forecast_shot(pos, vel, spin, BallFlight())
    top, flat, back = shot.bounce_pos[:, 1]
    assert top < flat - 2.0 and back > flat + 2.0
    assert shot.bounce_time[0] < shot.bounce_time[1] < shot.bounce_time[2]
