import numpy as np
import pytest

from tennislab.physics.ball import BallParams
from tennislab.physics.surface import SURFACES, Surface, bounce, court_pace_rating, get_surface, sphere_impact
from tennislab.physics.world import BOUNCE, BallFlight

P = BallParams()


def kinetic_energy(vel, spin, p=P):
    return 0.5 * p.mass_kg * np.sum(vel**2, axis=-1) + 0.5 * p.inertia * np.sum(spin**2, axis=-1)


def drop_rebound(surface: Surface, drop_m: float = 2.54) -> float:
    """ITF rebound test in the simulator: heights of the ball's bottom, drag included."""
    flight = BallFlight(surface=surface)
    pos, vel, spin = np.array([[0.0, 5.0, drop_m + P.radius_m]]), np.zeros((1, 3)), np.zeros((1, 3))
    bounced, top = False, 0.0
    for _ in range(600):
        pos, vel, spin, ev = flight.step(pos, vel, spin, 1 / 240)
        bounced |= bool(ev.happened(BOUNCE, 1)[0])
        if bounced:
            top = max(top, pos[0, 2])
            if vel[0, 2] < 0:
                break
    return top - P.radius_m


@pytest.mark.parametrize("name", list(SURFACES))
def test_itf_rebound_test_passes_on_every_surface(name):
    assert 1.35 <= drop_rebound(SURFACES[name]) <= 1.47


def test_court_pace_ratings_order_clay_slow_hard_medium_grass_fast():
    cpr = {name: court_pace_rating(s)["cpr"] for name, s in SURFACES.items()}
    assert cpr["clay"] <= 29            # slow
    assert 35 <= cpr["hard"] <= 39      # medium
    assert cpr["grass"] >= 45           # fast
    # The ITF test ball slides throughout on hard and grass, so the measured mu is the friction.
    assert np.isclose(court_pace_rating(SURFACES["hard"])["mu"], SURFACES["hard"].friction)


def test_energy_never_grows_in_any_impact():
    rng = np.random.default_rng(0)
    n = 4000
    vel = rng.normal(size=(n, 3)) * 20
    vel[:, 2] = -np.abs(vel[:, 2]) - 0.1
    spin = rng.normal(size=(n, 3)) * 300
    before = kinetic_energy(vel, spin)
    for surface in SURFACES.values():
        v2, w2, _ = bounce(vel, spin, surface, P)
        assert np.all(kinetic_energy(v2, w2) <= before * (1 + 1e-12))
        assert np.all(v2[:, 2] > 0)
    # Impacts on moving surfaces (a racket) conserve or lose energy in the surface's frame.
    normal = rng.normal(size=(n, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    surface_vel = rng.normal(size=(n, 3)) * 10
    v3, w3, impulse = sphere_impact(vel, spin, normal, surface_vel, 0.9, 0.8, 0.0, P)
    hit = np.einsum("ij,ij->i", impulse, impulse) > 0
    assert hit.any()
    assert np.all(kinetic_energy(v3 - surface_vel, w3) <= kinetic_energy(vel - surface_vel, spin) * (1 + 1e-12))
    np.testing.assert_allclose(P.mass_kg * (v3 - vel), impulse, atol=1e-12)


def _bounce_of(spin_x):
    vel = np.array([[0.0, -20.0, -8.0]])
    spin = np.array([[spin_x, 0.0, 0.0]])
    return bounce(vel, spin, SURFACES["hard"], P)


def test_topspin_kicks_forward_and_backspin_skids_with_lost_speed():
    flat, _, _ = _bounce_of(0.0)
    top, _, j_top = _bounce_of(+300.0)   # +x spin with the ball moving -y: the top moves forward (topspin)
    back, _, j_back = _bounce_of(-300.0)
    assert top[0, 1] < flat[0, 1] < back[0, 1] < 0  # forward (-y) speed after: topspin > flat > backspin
    # Backspin slides throughout: friction at its Coulomb limit, mu * normal impulse.
    assert np.isclose(abs(j_back[0, 1]), SURFACES["hard"].friction * j_back[0, 2])
    assert abs(j_top[0, 1]) < SURFACES["hard"].friction * j_top[0, 2]  # topspin grips


def test_a_ball_that_grips_leaves_rolling_and_friction_sets_the_spin():
    vel, spin = np.array([[0.0, 3.0, -6.0]]), np.zeros((1, 3))  # slow and steep: grips on hard
    v2, w2, _ = bounce(vel, spin, SURFACES["hard"], P)
    contact_speed = v2[0, 1] + (w2[0] @ [1, 0, 0]) * P.radius_m  # v_y + omega_x * R at the bottom
    assert abs(contact_speed) < 1e-9 and w2[0, 0] < 0
    clay = SURFACES["clay"]
    v3, w3, _ = bounce(vel, spin, clay, P)
    assert v3[0, 1] + w3[0, 0] * P.radius_m < 0  # clay's tangential restitution: overspin


def test_unknown_surface_is_named():
    with pytest.raises(ValueError, match="unknown surface 'ice'"):
        get_surface("ice")
