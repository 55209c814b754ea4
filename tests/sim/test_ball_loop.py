import numpy as np

from tennislab.physics.world import BallFlight
from tennislab.sim.core import BatchedSim, RacketSite, SimConfig

from .conftest import RACKET_SITE


def test_balls_fly_in_the_loop_as_the_flight_model_says(chain_model):
    """Balls far from any racket follow BallFlight exactly, one physics step per substep, and bounce."""
    flight = BallFlight(substep_hz=120)
    cfg = SimConfig(num_worlds=3, physics_hz=120, nthread=2)
    pos = np.array([[0.0, 12.0, 1.2], [-1.0, 12.0, 1.0], [0.0, 0.0, 0.0]])  # both pass far from the racket
    vel = np.array([[0.0, -28.0, 3.0], [0.0, -25.0, 2.0], [0.0, 0.0, 0.0]])
    spin = np.array([[-100.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    in_play = np.array([True, True, False])
    with BatchedSim(chain_model, cfg, rackets=[RacketSite(RACKET_SITE)], flight=flight) as sim:
        sim.launch_ball(in_play, pos[in_play], vel[in_play], spin[in_play])
        bounced_any = np.zeros(3, dtype=bool)
        for _ in range(36):  # 1.2 s: both balls bounce on the near side
            info = sim.step(np.zeros((3, chain_model.nu)))
            bounced_any |= info.bounced
        state = sim.get_state()
    p, v, w = pos[:2].copy(), vel[:2].copy(), spin[:2].copy()
    bounces = 0
    for _ in range(36 * cfg.substeps):
        p, v, w, events = flight.step(p, v, w, cfg.dt)
        bounces += len(events.ball)
    np.testing.assert_array_equal(state.ball_pos[:2], p)
    np.testing.assert_array_equal(state.ball_vel[:2], v)
    assert bounces >= 1 and bounced_any[:2].any() and not bounced_any[2]
    np.testing.assert_array_equal(state.ball_pos[2], 0.0)
    assert state.ball_in_play.tolist() == [True, True, False]


def test_racket_swinging_into_a_ball_hits_it_and_takes_the_reaction(chain_model):
    """World 0 has a ball rising under the racket as the arm swings down; world 1, same controls, none."""
    cfg = SimConfig(num_worlds=2, physics_hz=120, nthread=2)
    with BatchedSim(chain_model, cfg, rackets=[RacketSite(RACKET_SITE)], flight=BallFlight(substep_hz=120)) as sim:
        head = sim.get_state().racket_pos[0, 0]
        sim.launch_ball(np.array([True, False]), head + [-0.05, 0.0, -0.5], [0.0, 0.0, 5.0], [0.0, 0.0, 0.0])
        ctrl = np.zeros((2, chain_model.nu))
        ctrl[:, 1] = 1.5  # pitch the arm down: the head's face (its z axis) sweeps toward the ball
        hits = []
        for _ in range(6):
            before = sim.get_state()
            info = sim.step(ctrl)
            hits.append(info.racket_hit[:, 0].copy())
            if info.racket_hit[0, 0]:
                break
        after = sim.get_state()
    assert hits[-1].tolist() == [True, False] and not np.any(hits[:-1])
    assert before.ball_vel[0, 2] > 3.0 and after.ball_vel[0, 2] < -3.0, "the ball must leave downward"
    np.testing.assert_array_equal(before.qpos[0], before.qpos[1])  # identical until the contact
    # The ball pushed the racket up: world 0's head ends above world 1's.
    assert after.racket_pos[0, 0, 2] > after.racket_pos[1, 0, 2] + 1e-3
