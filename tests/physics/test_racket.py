import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tennislab.physics.ball import BallParams, HermitePath
from tennislab.physics.racket import RacketHead, swept_racket_hit
from tennislab.physics.world import BallFlight

HEAD = RacketHead()
STILL_AIR = BallParams(air_density=0.0, gravity=1e-12)  # straight lines, for exact expectations
RB = STILL_AIR.radius_m
FACING_Y = Rotation.from_euler("x", -90, degrees=True)  # local z (string normal) along +y


def wxyz(rot: Rotation) -> np.ndarray:
    q = rot.as_quat()  # scipy: xyzw
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def straight(p0, v0, dt):
    p0, v0 = np.atleast_2d(p0).astype(float), np.atleast_2d(v0).astype(float)
    return p0, v0, p0 + v0 * dt, v0.copy()


def hit_still_head(p0, v0, dt, rot=FACING_Y, head=HEAD, centre=(0.0, 0.0, 0.0)):
    p0, v0, p1, v1 = straight(p0, v0, dt)
    n = len(p0)
    c = np.tile(centre, (n, 1)).astype(float)
    q = np.tile(wxyz(rot), (n, 1))
    return swept_racket_hit(p0, v0, p1, v1, np.zeros((n, 3)), c, q, c, q, dt, head, STILL_AIR)


@pytest.mark.parametrize("dt", [1 / 30, 1 / 120])
def test_head_on_hit_time_and_restitution(dt):
    start = 0.5
    res = hit_still_head([0.0, start, 0.0], [0.0, -80.0, 0.0], dt)
    assert res.hit[0]
    expected_s = (start - HEAD.thickness_m / 2 - RB) / (80.0 * dt)
    assert abs(res.time_fraction[0] - expected_s) * 80 * dt < 2e-4  # contact within 0.2 mm
    np.testing.assert_allclose(res.vel[0], [0.0, 0.9 * 80.0, 0.0], atol=1e-6)
    # Momentum: the ball's change is the impulse; the racket takes the opposite.
    np.testing.assert_allclose(res.impulse[0], STILL_AIR.mass_kg * (res.vel[0] - [0, -80, 0]), atol=1e-9)
    np.testing.assert_allclose(res.reaction, -res.impulse)
    assert np.isclose(res.contact_point[0, 1], HEAD.thickness_m / 2)


def test_both_faces_are_hit():
    res = hit_still_head([[0.05, 1.0, 0.0], [0.05, -1.0, 0.0]], [[0.0, -60.0, 0.0], [0.0, 60.0, 0.0]], 1 / 30)
    assert res.hit.all()
    assert res.vel[0, 1] > 50 and res.vel[1, 1] < -50


def test_moving_head_launches_a_ball_at_rest():
    dt = 1 / 120
    c0 = np.array([[0.0, -0.2, 0.0]])
    c1 = c0 + [0.0, 30.0 * dt, 0.0]
    q = wxyz(FACING_Y)[None]
    p = np.array([[0.0, 0.0, 0.0]])
    res = swept_racket_hit(p, np.zeros((1, 3)), p, np.zeros((1, 3)), np.zeros((1, 3)), c0, q, c1, q, dt,
                           HEAD, STILL_AIR)
    assert res.hit[0]
    np.testing.assert_allclose(res.vel[0], [0.0, 1.9 * 30.0, 0.0], atol=1e-6)  # (1 + e) v_head
    assert res.pos[0, 1] > c1[0, 1] + HEAD.thickness_m / 2 + RB  # in front of the head at the end


@pytest.mark.parametrize("dt", [1 / 30, 1 / 120])
def test_rim_grazes_are_hit_and_near_misses_are_not(dt):
    reach = HEAD.radius_m + RB
    xs = np.array([reach - 0.002, reach - 0.0005, reach + 0.0005, reach + 0.002])
    n = len(xs)
    # Across the face just beside the rim, and edge-on in the head's plane.
    across = hit_still_head(np.stack([xs, np.full(n, 0.5), np.zeros(n)], 1), np.tile([0, -80.0, 0], (n, 1)), dt)
    np.testing.assert_array_equal(across.hit, [True, True, False, False])
    edge_z = HEAD.thickness_m / 2 + RB
    zs = np.array([edge_z - 0.002, edge_z - 0.0005, edge_z + 0.0005, edge_z + 0.002])
    edge_on = hit_still_head(np.stack([np.full(n, -0.5), np.zeros(n), np.zeros(n)], 1),
                             np.tile([80.0, 0, 0], (n, 1)), dt, rot=Rotation.identity())
    assert edge_on.hit.all()
    assert np.all(edge_on.vel[:, 0] < 0)  # bounced back off the rim
    skim = hit_still_head(np.stack([np.full(n, -0.5), np.zeros(n), zs], 1), np.tile([80.0, 0, 0], (n, 1)), dt,
                          rot=Rotation.identity())
    np.testing.assert_array_equal(skim.hit, [True, True, False, False])


def test_oblique_hit_spins_the_ball_within_the_friction_cone():
    res = hit_still_head([0.0, 0.5, 0.5], [0.0, -30.0, -30.0], 1 / 60)
    assert res.hit[0]
    j = res.impulse[0]
    assert j[1] > 0 and abs(j[2]) <= 0.8 * j[1] + 1e-12
    assert res.spin[0, 0] < -50  # friction (+z) at the contact (-y side of the ball) spins it about -x


def test_head_size_is_configurable():
    big = RacketHead(radius_m=0.25)
    p = [0.22, 0.3, 0.0]
    assert not hit_still_head(p, [0, -50.0, 0], 1 / 120).hit[0]
    assert hit_still_head(p, [0, -50.0, 0], 1 / 120, head=big).hit[0]


def _brute_force_first_touch(path, c0, c1, rot0, rotvec, head, samples=2001):
    """Dense sampling with scipy rotations: the sphere-disc gap at every sampled fraction."""
    s = np.linspace(0.0, 1.0, samples)
    n = len(c0)
    pos = path.at(np.broadcast_to(s, (n, samples)))  # (n, S, 3)
    centre = c0[:, None] + s[None, :, None] * (c1 - c0)[:, None]
    turns = Rotation.from_rotvec((s[None, :, None] * rotvec[:, None, :]).reshape(-1, 3))
    rots = turns * Rotation.from_quat(np.repeat(rot0.as_quat(), samples, axis=0))
    local = rots.inv().apply((pos - centre).reshape(-1, 3))
    radial = np.hypot(local[:, 0], local[:, 1]) - head.radius_m
    axial = np.abs(local[:, 2]) - head.thickness_m / 2
    outside = np.hypot(np.maximum(radial, 0), np.maximum(axial, 0))
    gaps = outside + np.minimum(np.maximum(radial, axial), 0) - BallParams().radius_m
    return s, gaps.reshape(n, samples)


@pytest.mark.parametrize("dt", [1 / 30, 1 / 120])
def test_never_misses_a_hit_against_moving_rotating_heads(dt):
    check_never_misses(dt, n=400, seed=7 if dt > 0.01 else 8)


@pytest.mark.slow
@pytest.mark.parametrize("dt", [1 / 30, 1 / 120, 1 / 360])
def test_never_misses_a_hit_over_many_random_swings(dt):
    for seed in range(5):
        check_never_misses(dt, n=1000, seed=100 + seed)


def check_never_misses(dt: float, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    params = BallParams()
    # Heads anywhere in orientation, moving up to 40 m/s and turning up to 40 rad/s.
    rot0 = Rotation.random(n, random_state=rng)
    rotvec = rng.normal(size=(n, 3))
    rotvec *= (rng.uniform(0, 40, n) * dt / np.linalg.norm(rotvec, axis=1))[:, None]
    head_vel = rng.normal(size=(n, 3))
    head_vel *= (rng.uniform(0, 40, n) / np.linalg.norm(head_vel, axis=1))[:, None]
    c_mid = rng.uniform(-0.5, 0.5, (n, 3)) + [0, 0, 1.0]
    c0, c1 = c_mid - 0.5 * dt * head_vel, c_mid + 0.5 * dt * head_vel
    # Balls aimed to pass within ~0.25 m of the head's centre at mid-step, up to 80 m/s relative.
    rel = rng.normal(size=(n, 3))
    rel *= (rng.uniform(5, 80, n) / np.linalg.norm(rel, axis=1))[:, None]
    ball_vel = head_vel + rel
    p_mid = c_mid + rng.uniform(-0.25, 0.25, (n, 3))
    p0 = p_mid - 0.5 * dt * ball_vel
    spin = rng.normal(size=(n, 3)) * 200
    p1, v1, _, _ = BallFlight(params=params).step(p0, ball_vel, spin, dt)
    q0 = wxyz(rot0)
    q1 = wxyz(Rotation.from_rotvec(rotvec) * rot0)
    res = swept_racket_hit(p0, ball_vel, p1, v1, spin, c0, q0, c1, q1, dt, HEAD, params)

    path = HermitePath.between(p0, ball_vel, p1, v1, dt)
    s, gaps = _brute_force_first_touch(path, c0, c1, rot0, rotvec, HEAD)
    clear_start = gaps[:, 0] > 0.0  # (a ball overlapping at the start was the previous step's hit)
    overlaps = gaps < -1e-4
    truly_hit = overlaps.any(axis=1) & clear_start
    assert 0.05 * n < truly_hit.sum() < 0.8 * clear_start.sum()  # a mix of hits, grazes and misses
    # Every overlap that dense sampling finds is a hit, no later than the first sampled overlap.
    assert np.all(res.hit[truly_hit]), np.nonzero(truly_hit & ~res.hit)
    first = s[np.argmax(overlaps, axis=1)]
    assert np.all(res.time_fraction[truly_hit] <= first[truly_hit] + 1e-9)
    # No hit is reported where the sphere never came within the tolerance (plus sampling) of the disc.
    assert np.all(gaps[res.hit & clear_start].min(axis=1) < HEAD.contact_tolerance_m + 1e-3)
    # The reported contact is a touch: the gap there is ~0, not a deep overlap.
    rows = np.nonzero(res.hit & clear_start)[0]
    at = np.clip(np.round(res.time_fraction[rows] * (len(s) - 1)).astype(int), 0, len(s) - 1)
    assert np.all(gaps[rows, at] > -3e-3)  # within one sample's travel (< 2 mm) of zero


def test_a_ball_overlapping_the_head_at_the_start_is_hit_only_if_approaching():
    # Centres 3 cm apart across the face: overlapping by ~2.5 cm; one ball comes in, one goes out.
    res = hit_still_head([[0.0, 0.03, 0.0], [0.0, 0.03, 0.0], [0.5, 2.0, 0.0]],
                         [[0.0, -10.0, 0.0], [0.0, 10.0, 0.0], [0.0, -1.0, 0.0]], 1 / 120)
    np.testing.assert_array_equal(res.hit, [True, False, False])
    assert res.time_fraction[0] == 0.0 and res.vel[0, 1] > 0


def test_the_contact_state_is_reported_and_replays_the_impact():
    """The hit reports the ball's state just before the impact, the contact normal, the head's point
    velocity and its orientation then: sphere_impact on them gives the ball's outgoing velocity."""
    from tennislab.physics.surface import sphere_impact

    dt = 1 / 30
    q0, q1 = FACING_Y, Rotation.from_euler("z", 40, degrees=True) * FACING_Y
    c0, c1 = np.array([[0.0, -0.3, 0.0]]), np.array([[0.2, 0.3, 0.0]])
    p0 = np.array([[0.1, 0.9, 0.0]])
    v0 = np.array([[0.0, -25.0, 0.0]])
    res = swept_racket_hit(p0, v0, p0 + v0 * dt, v0, np.zeros((1, 3)), c0, wxyz(q0)[None], c1, wxyz(q1)[None], dt, HEAD, STILL_AIR)
    assert res.hit[0]
    s = res.time_fraction[0]
    np.testing.assert_allclose(res.ball_pos_in[0], p0[0] + v0[0] * s * dt, atol=1e-6)
    np.testing.assert_allclose(res.ball_vel_in[0], v0[0], atol=1e-6)
    want = Rotation.from_rotvec(s * (q1 * q0.inv()).as_rotvec()) * q0
    got = Rotation.from_quat(np.concatenate([res.head_quat[0, 1:], res.head_quat[0, :1]]))
    assert (got.inv() * want).magnitude() < 1e-6, "orientation at contact: a constant-rate turn from q0 to q1"
    face = want.apply([0.0, 0.0, 1.0])
    assert abs(abs(np.dot(res.normal[0], face)) - 1.0) < 1e-9, "a face hit's normal is the face's"
    vel, _, _ = sphere_impact(res.ball_vel_in, np.zeros((1, 3)), res.normal, res.head_vel, HEAD.restitution, HEAD.friction, 0.0,
                              STILL_AIR, HEAD.effective_mass_kg)
    np.testing.assert_allclose(vel[0], res.vel[0], atol=1e-6)
    assert np.isnan(hit_still_head([[1.0, 1.0, 0.0]], [[0.0, -60.0, 0.0]], dt).normal).all(), "no hit: NaN"


def test_balls_out_of_reach_change_nothing_for_the_others():
    """The broad phase drops the balls that cannot reach their head before any orientation work:
    interleaving such balls into a batch must leave every other ball's result (hit, contact,
    orientation, outgoing state) exactly as when it is tested alone, and give them no hit."""
    rng = np.random.default_rng(3)
    n, dt = 40, 1 / 30
    c0 = rng.uniform(-0.3, 0.3, (n, 3)) + [0.0, 0.0, 1.0]
    c1 = c0 + rng.normal(size=(n, 3)) * 0.05
    q0 = wxyz(Rotation.random(n, random_state=rng))
    q1 = wxyz(Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.5) * Rotation.from_quat(np.roll(q0, -1, axis=1)))
    p0 = c0 + rng.uniform(-0.05, 0.05, (n, 3)) + [0.0, 0.6, 0.0]
    v0 = np.tile([0.0, -30.0, 0.0], (n, 1)) + rng.normal(size=(n, 3))
    spin = rng.normal(size=(n, 3)) * 100
    far = np.arange(n) % 3 == 0
    p0[far] += [0.0, 5.0, 0.0]  # 5 m beyond their head: no 30 m/s ball gets there in a frame
    p1, v1, _, _ = BallFlight().step(p0, v0, spin, dt)
    both = swept_racket_hit(p0, v0, p1, v1, spin, c0, q0, c1, q1, dt)
    near = np.flatnonzero(~far)
    alone = swept_racket_hit(p0[near], v0[near], p1[near], v1[near], spin[near], c0[near], q0[near], c1[near], q1[near], dt)
    assert not both.hit[far].any() and alone.hit.sum() > n // 4
    for name in ("hit", "time_fraction", "pos", "vel", "spin", "contact_point", "normal", "head_vel", "head_quat"):
        np.testing.assert_array_equal(getattr(both, name)[near], getattr(alone, name), err_msg=name)
    np.testing.assert_array_equal(both.pos[far], p1[far])
