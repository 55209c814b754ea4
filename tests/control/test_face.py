import numpy as np
import torch
from scipy.spatial.transform import Rotation

from tennislab.control.balls import CONTACT_KEYS, BallRound, spin_sign, swept_heads
from tennislab.control.face import FaceAim, aim_faces, return_shot, returned_balls, solve_turns, sweep_ahead
from tennislab.humanoid.racket import RacketConfig
from tennislab.physics.forecast import forecast_shot
from tennislab.physics.surface import sphere_impact
from tennislab.sim.world import ball_flight

FLIGHT = ball_flight("hard", 120)
HEAD = RacketConfig().contact_head(FLIGHT.params)


def contacts(face_down_deg):
    """Forehand-like contacts: a ball rising toward the near baseline met by a head moving forward
    and up, its face tilted down by `face_down_deg` (the return goes into the net or the near half)."""
    m = len(face_down_deg)
    rot = []
    for down in face_down_deg:
        normal = np.array([0.0, np.cos(np.radians(down)), -np.sin(np.radians(down))])
        r, _ = Rotation.align_vectors([normal], [[0.0, 0.0, 1.0]])
        rot.append(Rotation.from_euler("z", 25, degrees=True) * r if down > 50 else r)
    quat = np.array([np.roll(r.as_quat(), 1) for r in rot])  # wxyz
    return {"ball_pos": np.tile([0.5, -11.5, 0.9], (m, 1)), "ball_vel": np.tile([0.5, -18.0, 2.0], (m, 1)),
            "ball_spin": np.tile([-60.0, 0.0, 0.0], (m, 1)), "normal": np.array([r.apply([0.0, 0.0, 1.0]) for r in rot]),
            "head_vel": np.tile([0.0, 14.0, 3.0], (m, 1)), "head_quat": quat}


def bounce(contact, normal):
    vel, spin, _ = sphere_impact(contact["ball_vel"], contact["ball_spin"], normal, contact["head_vel"], HEAD.restitution, HEAD.friction,
                                 0.0, FLIGHT.params, HEAD.effective_mass_kg)
    return forecast_shot(contact["ball_pos"], vel, spin, FLIGHT, target_side=np.ones(len(normal), int), horizon_s=3.0, chunk_s=0.1)


def test_the_solved_turn_of_the_racket_sends_the_return_onto_its_target():
    contact = contacts([20.0, 28.0, 10.0, 60.0])
    target = np.array([[0.0, 9.0], [2.0, 10.0], [-2.5, 8.0], [0.0, 9.0]])
    assert not bounce(contact, contact["normal"]).lands_in[:3].any(), "as they are, the returns land out"
    solved = solve_turns(contact, target, np.ones(4, int), HEAD, FLIGHT)
    assert solved.lands_in[:3].all() and (solved.error_m[:3] < 1.0).all()
    assert not solved.lands_in[3], "60 degrees down is beyond the 40-degree turn the solve allows"
    # The turn is in the head's frame: applied to the racket it carries the face onto the solved one.
    racket = [Rotation.from_quat(np.roll(q, -1)) for q in contact["head_quat"]]
    turned = np.array([(r * Rotation.from_rotvec(t)).apply([0.0, 0.0, 1.0]) for r, t in zip(racket, solved.turn)])
    shot = bounce(contact, turned)
    assert shot.lands_in[:3].all()
    assert np.allclose(np.linalg.norm(shot.bounce_pos[:3, :2] - target[:3], axis=1), solved.error_m[:3], atol=1e-6)
    assert np.abs(solved.turn[:, 2]).max() < 1e-9, "no roll about the face normal: it would not change the face"
    assert (np.degrees(np.linalg.norm(solved.turn, axis=1)) <= 40.0 + 1e-6).all()


def test_a_head_rising_through_the_ball_returns_topspin_and_one_falling_through_it_backspin():
    contact = contacts([10.0, 10.0])
    contact["head_vel"] = np.array([[0.0, 14.0, 8.0], [0.0, 14.0, -8.0]])
    vel, spin = returned_balls(contact, contact["normal"], HEAD, FLIGHT)
    assert (vel[:, 1] > 10.0).all(), "both go back toward the far court"
    assert spin_sign(vel, spin).tolist() == [1.0, -1.0]
    assert np.allclose(return_shot(contact, contact["normal"], np.ones(2, int), HEAD, FLIGHT).bounce_pos,
                       bounce(contact, contact["normal"]).bounce_pos, equal_nan=True), "return_shot flies what returned_balls sends"


FPS, SUBSTEPS = 30.0, 4
DT = 1.0 / (FPS * SUBSTEPS)


def _swing(face_down_deg, n=3):
    """A racket head moving forward and up through one frame, its face tilted down, and a ball
    launched so that it meets the head mid-frame; (balls, head ends (c0, q0, c1), target)."""
    contact = contacts([face_down_deg] * n)
    c0 = np.tile([0.5, -11.6, 0.95], (n, 1)) + np.linspace(-0.2, 0.2, n)[:, None] * [1.0, 0.0, 0.0]
    head_vel = contact["head_vel"]
    meet = c0 + head_vel * 0.5 / FPS
    ball_vel = contact["ball_vel"]
    balls = BallRound(n, FLIGHT, HEAD)
    target = np.tile([0.0, 9.0], (n, 1))
    balls.launch(np.ones(n, bool), meet - ball_vel * 0.5 / FPS, ball_vel, contact["ball_spin"], target, np.ones(n, bool),
                 np.tile([0.5, -12.5], (n, 1)), np.arange(n))
    return balls, (c0, contact["head_quat"], c0 + head_vel / FPS), target


def _turned(q, turn):
    return np.array([np.roll((Rotation.from_quat(np.roll(a, -1)) * Rotation.from_rotvec(t)).as_quat(), 1) for a, t in zip(q, turn)])


def test_probe_finds_the_contacts_the_frame_will_have_and_changes_nothing():
    balls, (c0, q, c1), _ = _swing(20.0)
    before = (balls.pos.copy(), balls.vel.copy(), balls.state.copy())
    centres, quats = swept_heads(c0, q, c1, q, SUBSTEPS)
    will_hit, contact, when = balls.probe(centres, quats, DT)
    assert will_hit.all() and ((0.3 < when) & (when < 0.7)).all(), "the ball meets the head about mid-frame"
    assert np.array_equal(balls.pos, before[0]) and np.array_equal(balls.vel, before[1]) and np.array_equal(balls.state, before[2])
    hit = balls.fly_frame(centres, quats, DT, np.tile([0.5, -12.5], (3, 1)), np.full(3, "forehand"))
    assert hit.all()
    for key in CONTACT_KEYS:
        assert np.allclose(contact[key], balls.contact[key]), key


def test_the_face_aim_turns_the_racket_so_the_return_lands_nearer_its_target():
    balls, (c0, q, c1), target = _swing(20.0)
    applied = []

    def sweep(turn):
        applied.append(turn.copy())
        return sweep_ahead(c0, q, c1, _turned(q, turn), SUBSTEPS)

    plain = balls.probe(*sweep(np.zeros((3, 3))), DT)[1]
    as_is = return_shot(plain, plain["normal"], np.ones(3, int), HEAD, balls.estimate_flight)
    assert not as_is.lands_in.any(), "the face as it is sends the returns out"
    turn = aim_faces(balls, sweep, DT, np.zeros((3, 3)))
    assert np.array_equal(applied[-1], turn), "the last sweep applied the turns returned"
    assert (np.degrees(np.linalg.norm(turn, axis=1)) <= FaceAim().max_turn_deg + 1e-6).all()
    centres, quats = sweep(turn)
    hit = balls.fly_frame(centres[: SUBSTEPS + 1], quats[: SUBSTEPS + 1], DT, np.tile([0.5, -12.5], (3, 1)), np.full(3, "forehand"))
    balls.estimate_returns(hit)
    assert hit.all() and balls.estimated_in.all()
    assert (np.linalg.norm(balls.estimated_bounce - target, axis=1) < 1.5).all()


def test_the_face_aim_turns_a_racket_back_when_no_ball_is_met():
    balls, (c0, q, c1), _ = _swing(20.0)
    far = c0 + [0.0, 0.0, 2.0]  # the head passes 2 m above the ball
    held = np.array([[0.2, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -0.1, 0.0]])
    applied = []

    def sweep(turn):
        applied.append(turn.copy())
        return sweep_ahead(far, q, far + (c1 - c0), _turned(q, turn), SUBSTEPS)

    turn = aim_faces(balls, sweep, DT, held)
    assert np.allclose(applied[0], held), "the contact is looked for with the turn the racket has"
    assert np.allclose(turn, held * FaceAim().release) and np.array_equal(applied[-1], turn)
    for _ in range(20):
        turn = aim_faces(balls, sweep, DT, turn)
    assert not turn.any(), "a turn going back ends"


def test_the_face_aim_aims_a_racket_that_meets_its_ball_once_its_held_turn_is_let_go():
    """A held turn whose racket misses goes back by `release`; the racket that then plays may meet
    the ball (in the physics world a turn moves the simulated head), and it is aimed like any other."""
    balls, (c0, q, c1), target = _swing(20.0)
    held = np.tile([0.0, 0.0, 1.2], (3, 1))  # a roll about the face normal: the face itself is as it was
    applied = []

    def sweep(turn):
        applied.append(turn.copy())
        away = (np.abs(turn[:, 2]) > 0.9)[:, None] * np.array([0.0, 0.0, 2.0])  # a big roll carries the head over the ball
        return sweep_ahead(c0 + away, q, c1 + away, _turned(q, turn), SUBSTEPS)

    turn = aim_faces(balls, sweep, DT, held)
    assert np.allclose(applied[0], held) and np.allclose(applied[1], held * FaceAim().release)
    assert np.array_equal(applied[-1], turn)
    centres, quats = sweep(turn)
    hit = balls.fly_frame(centres[: SUBSTEPS + 1], quats[: SUBSTEPS + 1], DT, np.tile([0.5, -12.5], (3, 1)), np.full(3, "forehand"))
    balls.estimate_returns(hit)
    assert hit.all() and balls.estimated_in.all(), "the let-go racket was aimed, not left face down"
    assert (np.linalg.norm(balls.estimated_bounce - target, axis=1) < 1.5).all()


def test_the_sweep_ahead_extrapolates_steady_motion_over_any_number_of_frames():
    """The frames looked over after this one continue its motion: a head moving and spinning at a
    steady rate is where it would really be at the end of each extrapolated frame."""
    rng = np.random.default_rng(4)
    step = Rotation.from_rotvec([0.0, 0.2, 0.1])
    start = Rotation.from_rotvec(rng.normal(size=3) * 0.5)

    def wxyz(r):
        x, y, z, w = r.as_quat()
        return np.array([[w, x, y, z]])

    c0, v = np.array([[0.0, -11.0, 1.0]]), np.array([[0.3, 0.1, -0.05]])
    centres, quats = sweep_ahead(c0, wxyz(start), c0 + v, wxyz(step * start), SUBSTEPS, frames=3)
    assert centres.shape == (3 * SUBSTEPS + 1, 1, 3) and quats.shape == (3 * SUBSTEPS + 1, 1, 4)
    for f in (1, 2, 3):
        assert np.allclose(centres[f * SUBSTEPS], c0 + f * v)
        assert abs(float((quats[f * SUBSTEPS] * wxyz(step ** f * start)).sum())) > 1 - 1e-9
    two = sweep_ahead(c0, wxyz(start), c0 + v, wxyz(step * start), SUBSTEPS)
    assert np.allclose(two[0], centres[: 2 * SUBSTEPS + 1]) and np.allclose(two[1], quats[: 2 * SUBSTEPS + 1])


def test_the_compass_search_alone_improves_the_return_on_the_probe_and_applies_what_it_keeps():
    """With no solve passes, the search tilts the face on the probe itself: the returns it keeps
    land in and nearer their targets than the face as it was, each within the turn limit, and the
    last sweep applied them; with no search steps the racket keeps the turn it had."""
    balls, (c0, q, c1), target = _swing(20.0)
    applied = []

    def sweep(turn):
        applied.append(turn.copy())
        return sweep_ahead(c0, q, c1, _turned(q, turn), SUBSTEPS)

    def landing(turn):
        contact = balls.probe(*sweep(turn), DT)[1]
        shot = return_shot(contact, contact["normal"], np.ones(3, int), HEAD, balls.estimate_flight)
        return shot.lands_in, np.linalg.norm(shot.bounce_xy - target, axis=1)

    lands_before, miss_before = landing(np.zeros((3, 3)))
    assert not lands_before.any()
    searched = aim_faces(balls, sweep, DT, np.zeros((3, 3)), FaceAim(passes=0))
    assert np.array_equal(applied[-1], searched) and searched.any(axis=1).all()
    assert (np.degrees(np.linalg.norm(searched, axis=1)) <= FaceAim().max_turn_deg + 1e-6).all()
    lands_after, miss_after = landing(searched)
    assert lands_after.all() and (miss_after < miss_before).all()
    assert not aim_faces(balls, sweep, DT, np.zeros((3, 3)), FaceAim(passes=0, search_deg=())).any()
