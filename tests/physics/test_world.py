import numpy as np
import pytest

from tennislab.court.geometry import net_height
from tennislab.physics.ball import BallParams
from tennislab.physics.world import BOUNCE, NET, BallFlight, StepEvents, net_gap

P = BallParams()
R = P.radius_m


def fly(pos, vel, spin=None, seconds=2.0, dt=1 / 120, flight=BallFlight()):
    pos, vel = np.atleast_2d(np.asarray(pos, float)), np.atleast_2d(np.asarray(vel, float))
    spin = np.zeros_like(pos) if spin is None else np.atleast_2d(np.asarray(spin, float))
    events, path = [], [pos]
    for k in range(int(round(seconds / dt))):
        pos, vel, spin, ev = flight.step(pos, vel, spin, dt)
        ev.t = ev.t + k * dt
        events.append(ev)
        path.append(pos)
    return pos, vel, spin, StepEvents.concatenate(events), np.stack(path, 1)


def test_ball_into_the_net_stops_on_its_side_and_drops():
    pos, vel, _, ev, path = fly([0.0, -3.0, 0.5], [0.0, 30.0, 0.0], seconds=1.5)
    assert NET in ev.kind
    first_net = np.nonzero(ev.kind == NET)[0][0]
    assert np.isclose(ev.pos[first_net, 1], -R, atol=1e-4)  # touches with its surface, not its centre
    assert np.all(path[0, :, 1] < 0)                        # never crosses
    assert pos[0, 2] < 0.2 and abs(vel[0, 1]) < 3.0        # fallen at the foot of the net
    assert ev.vel_after[first_net, 1] < 0 and abs(ev.vel_after[first_net, 1]) < 0.2 * 30


@pytest.mark.parametrize(
    "speed, dt, substep_hz",
    [(80.0, 1 / 30, 1000.0), (80.0, 1 / 120, 1000.0), (20.0, 1 / 120, 1000.0), (80.0, 1 / 30, 30.0)],
)
def test_no_tunnelling_through_the_net_at_any_speed_or_step(speed, dt, substep_hz):
    x = np.linspace(-6.0, 6.0, 13)
    n = len(x)
    pos = np.stack([x, np.linspace(-1.40, -1.55, n), np.full(n, 0.6)], 1)  # varied sample alignment
    vel = np.tile([0.0, speed, 0.0], (n, 1))
    _, _, _, ev, path = fly(pos, vel, seconds=0.5, dt=dt, flight=BallFlight(substep_hz=substep_hz))
    assert ev.happened(NET, n).all()
    assert np.all(path[:, :, 1] < 0)


def test_cord_ball_either_rolls_over_or_drops_back_and_high_balls_never_touch():
    top = net_height(0.0)
    heights = np.array([top + 0.5 * R, top + 0.95 * R, top + 1.5 * R, top + 0.5])
    pos = np.stack([np.zeros(4), np.full(4, -2.0), heights], 1)
    vel = np.tile([0.0, 25.0, 0.0], (4, 1))
    # Hold gravity off so that each ball meets the net at its launch height.
    flight = BallFlight(params=BallParams(gravity=1e-9))
    pos, _, _, ev, path = fly(pos, vel, seconds=0.3, flight=flight)
    touched = ev.happened(NET, 4)
    np.testing.assert_array_equal(touched, [True, True, False, False])
    assert pos[1, 1] > 0  # a thin cord touch still goes over
    i = np.nonzero((ev.kind == NET) & (ev.ball == 0))[0][0]
    assert ev.vel_after[i, 2] > 0 and np.linalg.norm(ev.vel_after[i]) < 25  # deflected up, slowed


def test_net_gap_counts_the_cord_and_is_open_beyond_the_posts():
    assert np.isclose(net_gap(np.array([0.0, 0.1, 0.5]), R), 0.1 - R)
    assert np.isclose(net_gap(np.array([0.0, 0.0, net_height(0.0) + 0.1]), R), 0.1 - R)
    assert net_gap(np.array([7.0, 0.0, 0.5]), R) == np.inf


def test_events_report_each_bounce_and_a_dead_ball_comes_to_rest():
    pos, vel, spin, ev, path = fly([0.0, -5.0, 1.0], [0.0, 0.0, 0.0], seconds=5.0, dt=1 / 60)
    b = ev.kind == BOUNCE
    assert b.sum() >= 5 and np.all(np.diff(ev.t[b]) > 0)
    assert np.allclose(ev.pos[b, 2], R, atol=1e-6)
    assert np.all(ev.vel_before[b, 2] < 0) and np.all(ev.vel_after[b, 2] > 0)
    assert abs(pos[0, 2] - R) < 1e-3 and np.linalg.norm(vel) < 1e-2  # resting, not sinking
    assert np.all(path[0, :, 2] >= R - 1e-6)


def test_step_is_batched_and_independent_per_ball():
    rng = np.random.default_rng(3)
    pos = np.stack([rng.uniform(-3, 3, 6), rng.uniform(5, 11, 6), rng.uniform(0.5, 2, 6)], 1)
    vel = rng.normal(size=(6, 3)) * 10
    spin = rng.normal(size=(6, 3)) * 100
    together = fly(pos, vel, spin, seconds=0.6)[3]
    for i in range(6):
        alone = fly(pos[i], vel[i], spin[i], seconds=0.6)[3]
        mine = together.ball == i
        np.testing.assert_allclose(alone.t, together.t[mine])
        np.testing.assert_allclose(alone.pos, together.pos[mine])
    t, p = together.first(BOUNCE, 6)
    for i in range(6):
        rows = np.nonzero((together.ball == i) & (together.kind == BOUNCE))[0]
        assert (np.isnan(t[i]) and not len(rows)) or t[i] == together.t[rows[0]]


def test_a_non_finite_ball_stays_in_its_row():
    pos = np.array([[0.0, -5.0, 1.0], [np.nan, 0.0, 1.0], [0.0, -3.0, 0.5]])
    vel = np.array([[0.0, 5.0, -5.0], [0.0, 1.0, 0.0], [0.0, 30.0, 0.0]])
    clean = fly(pos[[0, 2]], vel[[0, 2]], seconds=0.5)
    mixed = fly(pos, vel, seconds=0.5)
    np.testing.assert_array_equal(mixed[0][[0, 2]], clean[0])
    assert np.isnan(mixed[0][1, 0])
