"""The racket turn that would have sent a return onto its target, solved at the contact it had.

Beyond the paper, for our budget. At the shipped rh1's contacts the face is a median 36 degrees
off the ball's velocity relative to the head, and a face within 40 degrees of the one each contact
had would have landed 59 of 104 returns in where 3 did (`scripts/policy_contacts.py`, README); the
faces that land a contact in form a cone about 15 degrees wide. A racket turned about its head
centre (`CharacterConfig.racket_turn`) keeps the head's path, so the contact stays where it was
and only the face changes: a turn solved at a recorded contact is a label the policy can be cloned
on (`tennislab control refine --labels face`).

The solve tilts the contact normal by two small angles and takes Newton steps on the return's
estimated bounce point, each bounce estimated with the same impact (`surface.sphere_impact`: the
head's restitution, friction and effective mass, the head's velocity at the contact point) and
flight forecast (`balls.forecast_returns`) the tennis environment scores returns with.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from tennislab.control.balls import forecast_returns
from tennislab.kinematics.rotations import quat_apply, quat_conjugate
from tennislab.physics.forecast import ShotForecast
from tennislab.physics.racket import RacketHead
from tennislab.physics.surface import sphere_impact
from tennislab.physics.world import BallFlight


@dataclasses.dataclass(frozen=True)
class FaceSolve:
    max_turn_deg: float = 40.0
    """the largest turn of the face considered"""
    newton_steps: int = 6
    probe_rad: float = 0.02
    """tilt of the finite-difference probes of the bounce point"""
    max_step_rad: float = 0.15
    """the largest tilt of one Newton step: the bounce point is far from linear in the face"""


@dataclasses.dataclass
class SolvedTurns:
    turn: np.ndarray      # (M, 3) rotation vectors in the head's frame (x the shaft, z the face normal)
    lands_in: np.ndarray  # (M,) the turned face's return lands in the court
    error_m: np.ndarray   # (M,) its estimated bounce from the target (inf: it does not bounce)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def return_shot(contact: dict[str, np.ndarray], normals: np.ndarray, side: np.ndarray, head: RacketHead, flight: BallFlight) -> ShotForecast:
    """Where the returns of M contacts go if the ball meets face `normals` (M, 3) instead: the
    swept test's impact and the environment's bounce estimate, in half `side` (M,; +1 far)."""
    vel, spin, _ = sphere_impact(contact["ball_vel"], contact["ball_spin"], normals, contact["head_vel"], head.restitution, head.friction,
                                 0.0, flight.params, head.effective_mass_kg)
    return forecast_returns(contact["ball_pos"], vel, spin, flight, side)


def solve_turns(contact: dict[str, np.ndarray], target: np.ndarray, side: np.ndarray, head: RacketHead, flight: BallFlight,
                cfg: FaceSolve = FaceSolve()) -> SolvedTurns:
    """For M contacts (`BallRound.contact` rows: the ball just before the impact, the contact
    normal, the head's velocity and orientation), the turn of the racket that sends each return
    nearest its target (M, 2) in half `side` (M,; +1 far)."""
    normal = _unit(np.asarray(contact["normal"], float))
    m = len(normal)
    helper = np.where(np.abs(normal[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = _unit(np.cross(normal, helper))
    e2 = np.cross(normal, e1)
    limit = math.tan(math.radians(cfg.max_turn_deg))

    def faces(ab: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return _unit(normal[rows] + ab[:, :1] * e1[rows] + ab[:, 1:] * e2[rows])

    def bounce(ab: np.ndarray, reps: int) -> tuple[np.ndarray, np.ndarray]:
        rows = np.tile(np.arange(m), reps)
        shot = return_shot({k: v[rows] for k, v in contact.items()}, faces(ab, rows), side[rows], head, flight)
        where = np.where(shot.bounced[:, None], shot.bounce_pos[:, :2], np.nan)
        return where.reshape(reps, m, 2), shot.lands_in.reshape(reps, m)

    ab = np.zeros((m, 2))
    probes = np.array([[0.0, 0.0], [cfg.probe_rad, 0.0], [0.0, cfg.probe_rad]])
    for _ in range(cfg.newton_steps):
        points, _ = bounce(np.concatenate([ab + p for p in probes]), len(probes))
        jac = np.stack([points[1] - points[0], points[2] - points[0]], axis=2) / cfg.probe_rad  # (M, 2, 2)
        ok = np.isfinite(jac).all((1, 2)) & np.isfinite(points[0]).all(1)
        ok[ok] &= np.abs(np.linalg.det(jac[ok])) > 1e-6
        step = np.zeros((m, 2))
        if ok.any():
            step[ok] = np.linalg.solve(jac[ok], (target[ok] - points[0][ok])[..., None])[..., 0]
        step *= np.minimum(1.0, cfg.max_step_rad / np.maximum(np.linalg.norm(step, axis=1), 1e-12))[:, None]
        ab = ab + step
        ab *= np.minimum(1.0, limit / np.maximum(np.linalg.norm(ab, axis=1), 1e-12))[:, None]
    where, lands = bounce(ab, 1)
    error = np.linalg.norm(where[0] - target, axis=1)
    aimed = faces(ab, np.arange(m))
    # The shortest turn taking the normal onto the aimed one, from the world into the head's frame.
    axis = np.cross(normal, aimed)
    angle = np.arctan2(np.linalg.norm(axis, axis=1), np.einsum("ij,ij->i", normal, aimed))
    world = _unit(axis) * angle[:, None]
    to_head = quat_conjugate(torch.as_tensor(contact["head_quat"], dtype=torch.float64))
    turn = quat_apply(to_head, torch.as_tensor(world, dtype=torch.float64)).numpy()
    return SolvedTurns(turn=turn, lands_in=lands[0], error_m=np.where(np.isfinite(error), error, np.inf))
