import numpy as np

from tennislab.physics.world import BallFlight
from tennislab.sim.core import BatchedSim, SimConfig

from .conftest import RACKET_SITE


def test_balls_fly_in_the_loop_as_the_flight_model_says(chain_model):
    """Balls far from any racket follow BallFlight exactly, one physics step per substep, and bounce."""
    flight = BallFlight(substep_hz=120)
    cfg = SimConfig(num_worlds=3, physics_hz=120, nthread=2)
    pos = np.array([[0.0, 12.0, 1.2], [1.0, 12.0, 1.0], [0.0, 0.0, 0.0]])
    vel = np.array([[0.0, -28.0, 3.0], [0.0, -25.0, 2.0], [0.0, 0.0, 0.0]])
    spin = np.array([[-100.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    in_play = np.array([True, True, False])
    with BatchedSim(chain_model, cfg, racket_sites=[RACKET_SITE], flight=flight) as sim:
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
