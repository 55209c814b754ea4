"""Ball flight per paper eq. 10: gravity, quadratic drag and a Magnus force, integrated with RK4.

Everything is batched over N balls: pos, vel and spin are float64 arrays (N, 3) in the court
frame (z up, metres, m/s, rad/s). The spin stays constant in flight (eq. 10 has no spin decay);
only impacts change it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

MIN_SUBSTEP_HZ = 1000.0


@dataclasses.dataclass(frozen=True)
class BallParams:
    """Physical constants of the ball and the air (paper section 8, ITF ball)."""

    mass_kg: float = 0.057
    """ball mass, kg (ITF: 0.056-0.0594)"""
    radius_m: float = 0.0335
    """ball radius, m (ITF type 2: 0.0327-0.0343)"""
    air_density: float = 1.21
    """kg/m^3"""
    drag_coefficient: float = 0.55
    """C_d of eq. 10"""
    gravity: float = 9.81
    """m/s^2, along -z"""
    inertia_factor: float = 0.55
    """moment of inertia as a fraction of m R^2 (a thick-walled shell; 2/3 for a thin one)"""

    @property
    def aero_factor(self) -> float:
        """rho A / (2 m): multiplies C v^2 to give an acceleration."""
        return self.air_density * math.pi * self.radius_m**2 / (2.0 * self.mass_kg)

    @property
    def inertia(self) -> float:
        return self.inertia_factor * self.mass_kg * self.radius_m**2


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("ij,ij->i", a, a))


def lift_coefficient(speed: np.ndarray, spin_speed: np.ndarray) -> np.ndarray:
    """C_L = 1 / (2 + v / v_spin), written as v_spin / (2 v_spin + v) so that no spin gives 0."""
    denom = 2.0 * spin_speed + speed
    return np.divide(spin_speed, denom, out=np.zeros_like(denom), where=denom > 0.0)


# The hot loop works on component-major arrays (3, N): each component is contiguous, which makes
# the per-component arithmetic about twice as fast as on (N, 3) rows.

def acceleration_t(vel: np.ndarray, spin: np.ndarray, spin_speed: np.ndarray, params: BallParams) -> np.ndarray:
    """Acceleration (3, N) for component-major vel and spin (3, N); spin_speed = |omega| R (N,)."""
    vx, vy, vz = vel
    wx, wy, wz = spin
    speed_sq = vx * vx + vy * vy + vz * vz
    speed = np.sqrt(speed_sq)
    axis = np.empty_like(vel)  # omega x v
    np.subtract(wy * vz, wz * vy, out=axis[0])
    np.subtract(wz * vx, wx * vz, out=axis[1])
    np.subtract(wx * vy, wy * vx, out=axis[2])
    axis_norm = np.sqrt(np.einsum("ij,ij->j", axis, axis))
    k = params.aero_factor
    # |F_M| / m = k C_L v^2 along (omega x v) / |omega x v|, C_L = v_spin / (2 v_spin + v);
    # zero when there is no spin or it is parallel to v.
    denom = (2.0 * spin_speed + speed) * axis_norm
    magnus = np.divide(k * spin_speed * speed_sq, denom, out=np.zeros_like(denom), where=denom > 0.0)
    acc = vel * (-k * params.drag_coefficient * speed)
    axis *= magnus
    acc += axis
    acc[2] -= params.gravity
    return acc


def rk4_step_t(pos: np.ndarray, vel: np.ndarray, spin: np.ndarray, spin_speed: np.ndarray, h, params: BallParams):
    """One classic RK4 step of size h (scalar or (N,)) on component-major (3, N) arrays."""
    a1 = acceleration_t(vel, spin, spin_speed, params)
    v2 = vel + (0.5 * h) * a1
    a2 = acceleration_t(v2, spin, spin_speed, params)
    v3 = vel + (0.5 * h) * a2
    a3 = acceleration_t(v3, spin, spin_speed, params)
    v4 = vel + h * a3
    a4 = acceleration_t(v4, spin, spin_speed, params)
    v2 += v3
    v2 *= 2.0
    v2 += vel
    v2 += v4
    a2 += a3
    a2 *= 2.0
    a2 += a1
    a2 += a4
    return pos + (h / 6.0) * v2, vel + (h / 6.0) * a2


def spin_speed_of(spin_t: np.ndarray, params: BallParams) -> np.ndarray:
    """v_spin = |omega| R for component-major spin (3, N)."""
    return np.sqrt(np.einsum("ij,ij->j", spin_t, spin_t)) * params.radius_m


def acceleration(vel: np.ndarray, spin: np.ndarray, params: BallParams) -> np.ndarray:
    """Acceleration (N, 3) of balls with velocity `vel` and spin `spin` (N, 3): eq. 10 over the mass."""
    spin_t = np.ascontiguousarray(spin.T)
    return acceleration_t(np.ascontiguousarray(vel.T), spin_t, spin_speed_of(spin_t, params), params).T


def rk4_step(pos: np.ndarray, vel: np.ndarray, spin: np.ndarray, h: float | np.ndarray, params: BallParams):
    """One classic RK4 step of size h (a scalar or one per ball, (N,)) on (N, 3) arrays; returns (pos, vel)."""
    spin_t = np.ascontiguousarray(spin.T)
    p, v = rk4_step_t(
        np.ascontiguousarray(pos.T), np.ascontiguousarray(vel.T), spin_t, spin_speed_of(spin_t, params),
        np.asarray(h, dtype=float), params,
    )
    return p.T.copy(), v.T.copy()


def substeps_for(dt: float, substep_hz: float = MIN_SUBSTEP_HZ) -> int:
    """Number of equal RK4 substeps that keeps the rate at or above `substep_hz` over dt."""
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"physics step must be a positive finite time, got {dt}")
    return max(1, math.ceil(dt * substep_hz - 1e-9))


@dataclasses.dataclass
class HermitePath:
    """The cubic through two integrator states (p0, v0) -> (p1, v1) a time h apart, per ball.

    It matches the RK4 path to O(h^4) and is used to find contacts inside a step without
    re-integrating. Positions come back for fractions s in [0, 1] of the step.
    """

    coef: np.ndarray  # (N, 4, 3): p(s) = c0 + c1 s + c2 s^2 + c3 s^3
    h: np.ndarray     # (N,) step length, seconds

    @classmethod
    def between(cls, p0, v0, p1, v1, h) -> "HermitePath":
        h = np.broadcast_to(np.asarray(h, dtype=float), (len(p0),))
        hc = h[:, None]
        coef = np.stack([p0, hc * v0, 3.0 * (p1 - p0) - hc * (2.0 * v0 + v1), 2.0 * (p0 - p1) + hc * (v0 + v1)], axis=1)
        return cls(coef, h)

    def subset(self, idx) -> "HermitePath":
        return HermitePath(self.coef[idx], self.h[idx])

    def at(self, s: np.ndarray) -> np.ndarray:
        """Positions at fractions s (N,) -> (N, 3), or s (N, K) -> (N, K, 3)."""
        c = self.coef if np.ndim(s) == 1 else self.coef[:, None]
        sc = np.asarray(s, dtype=float)[..., None]
        return ((c[..., 3, :] * sc + c[..., 2, :]) * sc + c[..., 1, :]) * sc + c[..., 0, :]

    def velocity(self, s: np.ndarray) -> np.ndarray:
        """Time derivative (N, 3) at fractions s (N,)."""
        c = self.coef
        sc = np.asarray(s, dtype=float)[:, None]
        return ((3.0 * c[:, 3] * sc + 2.0 * c[:, 2]) * sc + c[:, 1]) / self.h[:, None]

    def speed_bound(self) -> np.ndarray:
        """(N,) upper bound of |dp/ds| over s in [0, 1] (metres per unit fraction)."""
        n = np.linalg.norm(self.coef, axis=2)
        return n[:, 1] + 2.0 * n[:, 2] + 3.0 * n[:, 3]
