import mujoco
import numpy as np
import pytest

from tennislab.humanoid.builder import HumanoidConfig
from tennislab.sim.core import SimConfig
from tennislab.errors import UserError
from tennislab.sim.world import BALL_MARKER, WorldOptions, ball_flight, build_world, make_sim


@pytest.fixture(scope="module")
def two_player_world():
    players = [HumanoidConfig(), HumanoidConfig(handedness="left")]
    return players, build_world(players, physics_hz=360, options=WorldOptions(surface="clay", foot_friction=0.8))


def test_players_face_each_other_across_the_net(two_player_world):
    _, (model, layouts) = two_player_world
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    near, far = layouts
    near_pelvis, far_pelvis = data.xpos[near.body_ids[0]], data.xpos[far.body_ids[0]]
    assert near_pelvis[1] < -11.885 and far_pelvis[1] > 11.885
    # Body y axes (the facing direction in the rest pose) point at the net from both sides.
    assert data.xmat[near.body_ids[0]].reshape(3, 3)[1, 1] == pytest.approx(1.0)
    assert data.xmat[far.body_ids[0]].reshape(3, 3)[1, 1] == pytest.approx(-1.0)
    # Right-hander near, left-hander far: both rackets are on the same side of the court (+x).
    assert data.site_xpos[near.racket_head_site_id][0] > 0 and data.site_xpos[far.racket_head_site_id][0] > 0
    assert near.root_qpos_adr != far.root_qpos_adr and len(set(near.hinge_qpos_adr) & set(far.hinge_qpos_adr)) == 0


def test_world_options_reach_the_model(two_player_world):
    _, (model, _) = two_player_world
    assert model.opt.timestep == pytest.approx(1 / 360)
    assert model.geom("ground").friction[0] == pytest.approx(0.8)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "court_net") >= 0
    ball = model.body(BALL_MARKER)
    assert ball.mocapid[0] >= 0, "the shown ball is a mocap body, not simulated"
    ball_geoms = model.geom_bodyid == ball.id
    assert (model.geom_contype[ball_geoms] == 0).all() and (model.geom_conaffinity[ball_geoms] == 0).all()
    # No free body for a ball: only the two players' roots are free joints.
    assert (model.jnt_type == mujoco.mjtJoint.mjJNT_FREE).sum() == 2


def test_ball_fired_at_the_far_racket_face_is_hit_and_pushes_that_racket():
    """Two players' rackets in the loop: a ball thrown at the far player's face bounces off it, and
    that racket, in that world only, feels the impact."""
    cfg = SimConfig(num_worlds=2, physics_hz=360, nthread=2)
    sim, layouts = make_sim([HumanoidConfig(), HumanoidConfig()], cfg)
    with sim:
        data = mujoco.MjData(sim.model)
        mujoco.mj_forward(sim.model, data)
        site = layouts[1].racket_head_site_id
        centre, normal = data.site_xpos[site].copy(), data.site_xmat[site].reshape(3, 3)[:, 2].copy()
        sim.launch_ball(np.array([True, False]), centre + 0.4 * normal, -20.0 * normal, np.zeros(3))
        hold = np.zeros((2, sim.model.nu))
        for layout in layouts:
            hold[:, layout.pd_actuator_ids] = sim.model.qpos0[layout.hinge_qpos_adr]
        info = sim.step(hold)
        state = sim.get_state()
    assert info.racket_hit.tolist() == [[False, True], [False, False]]
    assert state.ball_vel[0] @ normal > 5.0, "the ball must come back off the face"
    # The reaction pushes world 0's far racket back along -normal relative to the ball-free world 1.
    pushed = (state.racket_pos[0, 1] - state.racket_pos[1, 1]) @ normal
    assert pushed < -1e-5
    np.testing.assert_allclose(state.racket_pos[0, 0], state.racket_pos[1, 0], atol=1e-12)


def test_each_court_surface_has_ball_physics_and_others_are_user_errors():
    """`rally`/`eval --surface` take the scene's surfaces (indoor is a hard court for the ball)."""
    assert ball_flight("indoor", 120).surface == ball_flight("hard", 120).surface
    assert {ball_flight(name, 120).surface.name for name in ("hard", "clay", "grass")} == {"hard", "clay", "grass"}
    with pytest.raises(UserError, match="unknown court surface 'lava'.*indoor"):
        ball_flight("lava", 120)
