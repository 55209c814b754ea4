import dataclasses

import numpy as np
import pytest

from tennislab.court.geometry import SERVICE_LINE_Y
from tennislab.physics.forecast import forecast_shot
from tennislab.physics.launcher import LAUNCHERS, Launch, LaunchConfig, draw_candidates, sample_launches, screen
from tennislab.physics.world import BOUNCE, BallFlight

CFG = LaunchConfig()


@pytest.fixture(scope="module")
def launch():
    return sample_launches(6, seed=11)


def test_launches_follow_the_paper_ranges(launch):
    speed = np.linalg.norm(launch.vel, axis=1)
    assert np.all((speed >= 25) & (speed <= 35))
    spin_rps = np.linalg.norm(launch.spin, axis=1) / (2 * np.pi)
    assert np.all(spin_rps <= 50)
    for axis, bounds in zip(range(3), (CFG.origin_x, CFG.origin_y, CFG.origin_z)):
        assert np.all((launch.pos[:, axis] >= bounds[0]) & (launch.pos[:, axis] <= bounds[1]))
    assert np.all((launch.interval >= 2.0) & (launch.interval <= 2.5))
    # Topspin: omega x v points down.
    assert np.all(np.cross(launch.spin, launch.vel)[:, 2] <= 0)


def test_accepted_balls_really_clear_the_net_bounce_in_the_region_and_rise_above_1_m(launch):
    flight = BallFlight()
    shot = forecast_shot(launch.pos, launch.vel, launch.spin, flight, target_side=-1, chunk_s=CFG.physics_dt)
    assert shot.bounced.all() and shot.clears_net.all()
    np.testing.assert_allclose(shot.bounce_pos, launch.bounce_pos, atol=1e-9)
    bx, by = shot.bounce_pos[:, 0], shot.bounce_pos[:, 1]
    assert np.all((bx >= -3) & (bx <= 3) & (by >= -11.885) & (by <= -6.40))
    # Fly on past the bounce: each one rises above 1 m.
    p, v, w = launch.pos, launch.vel, launch.spin
    top, bounced = np.full(len(p), -np.inf), np.zeros(len(p), bool)
    for _ in range(int(3.0 / CFG.physics_dt)):
        p, v, w, ev = flight.step(p, v, w, CFG.physics_dt)
        bounced |= ev.happened(BOUNCE, len(p))
        top = np.where(bounced, np.maximum(top, p[:, 2]), top)
    assert np.all(top > 1.0)


def test_same_seed_same_balls_mirrored_to_the_far_player(launch):
    far = sample_launches(6, seed=11, cfg=dataclasses.replace(CFG, toward=1))
    np.testing.assert_allclose(far.pos, launch.pos * [-1, -1, 1])  # the same draw, turned about z
    np.testing.assert_allclose(far.spin, launch.spin * [-1, -1, 1])
    assert np.all(far.bounce_pos[:, 1] > 6.4)


def test_screen_rejects_net_balls_long_balls_and_low_bouncers():
    pos = np.tile([0.0, 12.0, 1.2], (3, 1))
    vel = np.array([[0.0, -30.0, -1.0], [0.0, -34.0, 8.0], [0.0, -30.0, 3.0]])  # net, long, keeper?
    ok, bounce_pos, _ = screen(pos, vel, np.zeros((3, 3)), BallFlight(), CFG)
    assert not ok[0] and not ok[1]
    assert bounce_pos[0, 1] > 0  # the net ball dropped on the launcher's side


def test_backspin_from_this_distribution_never_rises_above_1_m():
    """Why the default launches topspin only: eq. 10's lift keeps 25-35 m/s slices low."""
    cfg = dataclasses.replace(CFG, topspin_fraction=0.0, spin_rps=(10.0, 50.0))
    pos, vel, spin = draw_candidates(np.random.default_rng(0), 10, cfg, BallFlight())
    ok, bounce_pos, _ = screen(pos, vel, spin, BallFlight(), cfg)
    landed = (bounce_pos[:, 1] > -11.885) & (bounce_pos[:, 1] < -6.4)
    assert landed.sum() >= 3 and not ok.any()


def test_the_rally_launcher_sends_the_slow_backspin_and_short_balls_rallies_hand_over():
    cfg = LAUNCHERS["rally"]
    balls = sample_launches(64, seed=3, cfg=cfg)
    speed = np.linalg.norm(balls.vel, axis=1)
    backspin = np.cross(balls.spin, balls.vel)[:, 2] > 0
    assert (speed >= 15).all() and (speed <= 35).all() and (speed < 25).sum() >= 16
    assert backspin.sum() >= 8, "rally returns come with backspin"
    assert ((balls.bounce_pos[:, 1] >= -11.885) & (balls.bounce_pos[:, 1] <= -4.0)).all()
    assert (balls.bounce_pos[:, 1] > -SERVICE_LINE_Y).sum() >= 4, "some land short of the service line"
    assert LAUNCHERS["paper"] == LaunchConfig()


def test_the_slice_launcher_sends_backspin_only_at_the_main_jobs_speeds():
    balls = sample_launches(32, seed=4, cfg=LAUNCHERS["slice"])
    speed = np.linalg.norm(balls.vel, axis=1)
    backspin = np.cross(balls.spin, balls.vel)[:, 2] > 0
    rps = np.linalg.norm(balls.spin, axis=1) / (2 * np.pi)
    assert backspin.all() and (rps >= 30 - 1e-9).all() and (rps <= 75 + 1e-9).all()
    assert (speed >= 16).all() and (speed <= 26).all()
    assert ((balls.bounce_pos[:, 1] >= -11.885) & (balls.bounce_pos[:, 1] <= -4.0)).all()


def test_a_ball_in_flight_as_a_launch_bounces_where_the_launcher_found_it_would(launch):
    """`Launch.in_flight` (a rally's returns handed on as launches): its bounce, found from where
    the ball is, is the launcher's own, later for a ball caught a moment into its flight."""
    flight = BallFlight()  # the launcher's
    again = Launch.in_flight(launch.pos, launch.vel, launch.spin, flight)
    assert np.allclose(again.bounce_pos, launch.bounce_pos, atol=2e-3) and np.allclose(again.bounce_time, launch.bounce_time, atol=1e-3)
    pos, vel, spin, _ = flight.step(launch.pos, launch.vel, launch.spin, 0.1)
    later = Launch.in_flight(pos, vel, spin, flight)
    assert np.allclose(later.bounce_time, launch.bounce_time - 0.1, atol=1e-3)
    assert (later.interval == 0).all()
    up = Launch.in_flight(np.array([[0.0, -10.0, 1.0]]), np.array([[0.0, 0.0, 40.0]]), np.zeros((1, 3)), flight, horizon_s=1.0)
    assert np.isnan(up.bounce_pos).all() and np.isnan(up.bounce_time).all(), "no bounce within the horizon"
