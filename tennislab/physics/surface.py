"""Impacts of the ball with rigid surfaces (court, racket strings, net), and the court presets.

One impulse model serves every contact: normal restitution plus Coulomb friction at the contact
point, after Brody and Cross. The tangential impulse is the one that would make the contact point
reverse its slip by a factor `tangential_restitution` (0: the ball leaves rolling, >0: it grips
and overspins, as tennis balls do on slow courts); if friction cannot supply it, the ball slides
throughout and gets mu times the normal impulse. The same impulse spins the ball. With both
restitutions <= 1 no impact can add kinetic energy.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tennislab.physics.ball import BallParams

ITF_PACE_SPEED = 30.0
ITF_PACE_ANGLE_DEG = 16.0


@dataclasses.dataclass(frozen=True)
class Surface:
    """A court surface: how a ball bounces on it."""

    name: str
    restitution: float
    """normal coefficient of restitution, |v_out_z| / |v_in_z|"""
    friction: float
    """Coulomb coefficient between ball and surface"""
    tangential_restitution: float = 0.0
    """slip reversal of the contact point when the ball grips (Cross's horizontal COR)"""


# Normal restitution tuned so the ITF drop test (2.54 m) rebounds inside 1.35-1.47 m with eq. 10
# drag; friction so that the ITF Court Pace Rating lands in each surface's usual category.
SURFACES: dict[str, Surface] = {
    "hard": Surface("hard", restitution=0.775, friction=0.67, tangential_restitution=0.0),
    "clay": Surface("clay", restitution=0.781, friction=0.90, tangential_restitution=0.15),
    "grass": Surface("grass", restitution=0.767, friction=0.50, tangential_restitution=0.0),
}


def get_surface(name: str) -> Surface:
    try:
        return SURFACES[name]
    except KeyError:
        raise ValueError(f"unknown surface '{name}' (known: {', '.join(SURFACES)})") from None


def sphere_impact(
    vel: np.ndarray,
    spin: np.ndarray,
    normal: np.ndarray,
    surface_vel: np.ndarray | float,
    restitution,
    friction,
    tangential_restitution,
    params: BallParams,
    other_mass: np.ndarray | float = np.inf,
):
    """Impulsive contact of balls with a surface whose outward unit normal is `normal` (N, 3).

    `surface_vel` is the velocity of the surface at the contact point; `other_mass` is the
    effective mass of what the ball hits (inf for the court). Returns (vel, spin, impulse on the
    ball); balls already separating get no impulse.
    """
    m, r_ball = params.mass_kg, params.radius_m
    lever = -r_ball * normal  # ball centre -> contact point
    rel = vel + np.cross(spin, lever) - surface_vel
    rel_n = np.einsum("ij,ij->i", rel, normal)
    approaching = rel_n < 0.0
    inv_other = 1.0 / np.asarray(other_mass, dtype=float)
    mass_n = 1.0 / (1.0 / m + inv_other)
    mass_t = 1.0 / (1.0 / m + r_ball**2 / params.inertia + inv_other)
    j_n = np.where(approaching, -(1.0 + np.asarray(restitution)) * rel_n * mass_n, 0.0)
    slip = rel - rel_n[:, None] * normal
    slip_speed = np.sqrt(np.einsum("ij,ij->i", slip, slip))
    j_grip = (1.0 + np.asarray(tangential_restitution)) * mass_t * slip_speed
    j_t = np.minimum(j_grip, np.asarray(friction) * j_n)
    slip_dir = np.divide(slip, slip_speed[:, None], out=np.zeros_like(slip), where=slip_speed[:, None] > 0.0)
    impulse_t = -j_t[:, None] * slip_dir
    impulse = j_n[:, None] * normal + impulse_t
    new_vel = vel + impulse / m
    new_spin = spin + np.cross(lever, impulse_t) / params.inertia
    return new_vel, new_spin, impulse


def bounce(vel: np.ndarray, spin: np.ndarray, surface: Surface, params: BallParams):
    """Ball-court impact on the flat ground (normal +z); returns (vel, spin, impulse)."""
    normal = np.zeros_like(vel)
    normal[:, 2] = 1.0
    return sphere_impact(
        vel, spin, normal, 0.0, surface.restitution, surface.friction, surface.tangential_restitution, params
    )


def court_pace_rating(surface: Surface, params: BallParams = BallParams()) -> dict[str, float]:
    """The ITF CS 01/02 Court Pace Rating of a surface under this bounce model.

    A spinless ball arrives at 30 m/s, 16 degrees below horizontal; e and mu are measured from the
    velocities just before and after the impact as the ITF defines them.
    """
    angle = np.radians(ITF_PACE_ANGLE_DEG)
    vel_in = np.array([[0.0, ITF_PACE_SPEED * np.cos(angle), -ITF_PACE_SPEED * np.sin(angle)]])
    vel_out, _, _ = bounce(vel_in, np.zeros((1, 3)), surface, params)
    e = -vel_out[0, 2] / vel_in[0, 2]
    mu = (vel_in[0, 1] - vel_out[0, 1]) / ((1.0 + e) * -vel_in[0, 2])
    return {"e": float(e), "mu": float(mu), "cpr": float(100.0 * (1.0 - mu) + 150.0 * (0.81 - e))}
