"""Where does a controller's racket meet the ball, and could another face have sent the return in?
(issue 9's measurement of why the returns land out)

Plays protocol sessions (tennislab.eval.protocol: 15 launcher balls, stage 3 targets) with a
high-level checkpoint and, at every contact, keeps the ball's state just before the frame, the
head's velocity over the frame and its face at the end of it (the side toward the ball). Reports
the head speed and velocity, the face normal's elevation and azimuth (0: facing straight down the
court), the angle between the face normal and the ball's velocity relative to the head, and how
many of the returns the environment's bounce estimate put in. Then, with the same impact
(surface.sphere_impact, the head's restitution, friction and effective mass) and flight forecast
the environment scores returns with, it counts the contacts that some face within 40 degrees of
the one they had would have landed in (a 5-degree grid of tilts), and those that a roll of the
face about the shaft alone would have; and, of those, the contacts that such a face would have
landed in with the asked spin (topspin or backspin, `balls.spin_sign` of the return), which eq. 9
pays for. The head's vertical velocity at contact says why few can: topspin needs the head's path
to rise above the face normal, and a face closed far enough for that on a head moving down
through the ball sends the return into the net.

It also solves each contact's own face (`face.solve_turns` on the exact contact state the
environment keeps, `BallRound.contact`) and reports the turn still needed there: with the face aim
on (`--aim-face True`), how far the racket that played was from the face the aim looks for.

With the face aim on it reports what the aim saw of each contact (`face.aim_faces`, watched here):
whether the frame before foresaw it a frame ahead (where a turn set at that frame's end is whole at
the contact), and how far into its own frame the contact came (a contact early in its frame takes
only that share of a turn set in the frame itself, so there the aim can do little).

Usage: .venv/bin/python scripts/policy_contacts.py CHECKPOINT [--world kinematic|physics] [--sessions 32] [--seed 2023] [--launcher paper|rally|slice] [--aim-face True|False] [--reach-ball True|False]
Prints one JSON object. About two minutes on one core for 32 kinematic sessions.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from tennislab.control import face
from tennislab.control.balls import forecast_returns, spin_sign
from tennislab.control.env import TennisEnv
from tennislab.control.face import returned_balls, solve_turns
from tennislab.control.policy import Controller
from tennislab.eval.protocol import protocol_task
from tennislab.kinematics.rotations import axis_angle_to_quat, quat_apply, quat_to_matrix
from tennislab.physics.launcher import LAUNCHERS, LauncherName


def _quantiles(x: np.ndarray) -> dict:
    return {"p10": float(np.percentile(x, 10)), "median": float(np.median(x)), "p90": float(np.percentile(x, 90))}


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Vectors v (M, 3) turned by `angle` about unit axes (M, 3)."""
    turn = axis_angle_to_quat(torch.as_tensor(axis * angle, dtype=torch.float64))
    return quat_apply(turn, torch.as_tensor(v, dtype=torch.float64)).numpy()


class AimWatch:
    """When in its look-ahead (fractions of a frame, NaN: no contact) the face aim's last call put each
    player's contact, after its passes and search (`face.aim_faces` hands these to its compass search)."""

    def __init__(self, n: int) -> None:
        self.n, self.when = n, np.full(n, np.nan)
        self._search = face._compass_search

    def __enter__(self) -> "AimWatch":
        def watched(balls, sweep, dt, turn, score, when, applied, cfg):
            applied = self._search(balls, sweep, dt, turn, score, when, applied, cfg)
            self.when = np.where(np.isfinite(score), when * cfg.frames, np.nan)
            return applied

        face._compass_search = watched
        return self

    def __exit__(self, *exc) -> None:
        face._compass_search = self._search

    def take(self) -> np.ndarray:
        """The contacts' times the aim saw before the frame just played (then forgotten)."""
        when, self.when = self.when, np.full(self.n, np.nan)
        return when


def contacts(controller: Controller, world: str, sessions: int, seed: int, balls: int = 15,
             launcher: LauncherName = "paper") -> tuple[dict[str, np.ndarray], TennisEnv]:
    """Every contact of `sessions` protocol sessions: the ball before its frame, the head's velocity over it, its axes after,
    and where the face aim (if on) put it before this frame and before the one ahead (`AimWatch.take`)."""
    env = TennisEnv(controller.embedding, protocol_task(controller, sessions, balls, seed, world, launch=LAUNCHERS[launcher]))
    keep: dict[str, list] = {k: [] for k in ("ball_pos", "ball_vel", "ball_spin", "head_vel", "normal", "shaft", "target", "estimated_in",
                                             "needed_turn_deg", "solved_in", "aim_when", "aim_when_before", "asked_topspin")}
    obs = env.observe()
    seen_before = np.full(env.num_envs, np.nan)
    with AimWatch(env.num_envs) as watch:
        for _ in range(env.max_episode_length):
            pos, vel, spin, returned = env.balls.pos.copy(), env.balls.vel.copy(), env.balls.spin.copy(), env.balls.returned.copy()
            head_before = env.player_frame.racket_centre.clone()
            obs, *_ = env.step(controller.act(obs))
            seen = watch.take()
            new = np.flatnonzero(env.balls.returned & ~returned)
            if len(new):
                frame, rows = env.player_frame, torch.as_tensor(new)
                axes = quat_to_matrix(frame.racket_quat[rows]).double().numpy()
                for name, value in (("ball_pos", pos[new]), ("ball_vel", vel[new]), ("ball_spin", spin[new]),
                                    ("head_vel", (frame.racket_centre[rows] - head_before[rows]).double().numpy() * env.fps),
                                    ("normal", axes[:, :, 2]), ("shaft", axes[:, :, 0]), ("target", env.target[new]),
                                    ("estimated_in", env.balls.estimated_in[new]), ("asked_topspin", env.balls.shots["target_topspin"][new]),
                                    ("aim_when", seen[new]),
                                    ("aim_when_before", seen_before[new])):
                    keep[name].append(value)
                at = {key: value[new] for key, value in env.balls.contact.items()}
                solved = solve_turns(at, env.balls.shots["target"][new], -env.balls.side[new], env.balls.head, env.balls.estimate_flight)
                keep["needed_turn_deg"].append(np.degrees(np.linalg.norm(solved.turn, axis=1)))
                keep["solved_in"].append(solved.lands_in)
            seen_before = seen
    return {k: np.concatenate(v) if v else np.zeros((0, 3)) for k, v in keep.items()}, env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--world", choices=("kinematic", "physics"), default="kinematic")
    parser.add_argument("--sessions", type=int, default=32)
    parser.add_argument("--seed", type=int, default=2023)
    parser.add_argument("--launcher", choices=tuple(LAUNCHERS), default="paper", help="the balls (physics.launcher.LAUNCHERS)")
    parser.add_argument("--aim-face", choices=("True", "False"), default=None, help="unset: as the controller was trained")
    parser.add_argument("--reach-ball", choices=("True", "False"), default=None, help="unset: as the controller was trained")
    args = parser.parse_args()
    torch.set_num_threads(1)
    aim, reach = (None if flag is None else flag == "True" for flag in (args.aim_face, args.reach_ball))
    c, env = contacts(Controller.load(args.checkpoint).with_constraints(aim, reach), args.world, args.sessions, args.seed,
                      launcher=args.launcher)
    m = len(c["normal"])
    if m == 0:
        print(json.dumps({"checkpoint": str(args.checkpoint), "world": args.world, "hits": 0}))
        return
    rel = c["ball_vel"] - c["head_vel"]
    normal = np.where((np.einsum("ij,ij->i", c["normal"], rel) < 0.0)[:, None], c["normal"], -c["normal"])
    head, flight = env.balls.head, env.balls.estimate_flight

    def lands_in(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Whether each return off face `normals` lands in, and whether it lands in with the asked spin."""
        vel, spin = returned_balls(c, normals, head, flight)
        lands = forecast_returns(c["ball_pos"], vel, spin, flight, np.ones(m, int)).lands_in
        return lands, lands & ((spin_sign(vel, spin) > 0) == c["asked_topspin"])

    shaft = c["shaft"] / np.linalg.norm(c["shaft"], axis=1, keepdims=True)
    across = np.cross(normal, shaft)
    across /= np.linalg.norm(across, axis=1, keepdims=True)
    tilts = np.radians(np.arange(-40, 41, 5))
    by_roll, by_face, with_spin = np.zeros(m, bool), np.zeros(m, bool), np.zeros(m, bool)
    for a in tilts:
        rolled = _rotate(normal, shaft, a)
        by_roll |= lands_in(rolled)[0]
        for b in tilts:
            lands, asked = lands_in(_rotate(rolled, across, b))
            by_face |= lands
            with_spin |= asked
    cos_rel = -np.einsum("ij,ij->i", normal, rel) / np.linalg.norm(rel, axis=1)
    print(json.dumps({
        "checkpoint": str(args.checkpoint), "world": args.world, "launcher": args.launcher, "sessions": args.sessions, "seed": args.seed,
        "aim_face": env.cfg.character.constraints.aim_face, "reach_ball": env.cfg.character.constraints.reach_ball, "hits": m,
        "head_speed_m_s": _quantiles(np.linalg.norm(c["head_vel"], axis=1)),
        "head_velocity_median_m_s": np.median(c["head_vel"], 0).round(2).tolist(),
        "face_elevation_deg": _quantiles(np.degrees(np.arcsin(np.clip(normal[:, 2], -1, 1)))),
        "face_azimuth_deg": _quantiles(np.degrees(np.arctan2(normal[:, 0], normal[:, 1]))),
        "face_to_relative_velocity_deg": _quantiles(np.degrees(np.arccos(np.clip(cos_rel, -1, 1)))),
        "estimated_in": int(c["estimated_in"].sum()),
        "in_with_a_face_within_40_deg": int(by_face.sum()),
        "in_with_a_roll_about_the_shaft_within_40_deg": int(by_roll.sum()),
        "asked_topspin": int(c["asked_topspin"].sum()),
        "in_with_the_asked_spin_with_a_face_within_40_deg": int(with_spin.sum()),
        "head_vertical_velocity_m_s": _quantiles(c["head_vel"][:, 2]),
        "solved_at_contact_in": int(c["solved_in"].sum()),
        "turn_still_needed_deg": _quantiles(c["needed_turn_deg"]),
        "turn_still_needed_where_solved_in_deg": _quantiles(c["needed_turn_deg"][c["solved_in"]]) if c["solved_in"].any() else None,
        **(_aim_sight(c) if env.cfg.character.constraints.aim_face else {}),
    }, indent=1))


def _aim_sight(c: dict[str, np.ndarray]) -> dict:
    """What the face aim saw of the contacts: foreseen a frame ahead, seen in their own frame, and how far into it."""
    foreseen = np.nan_to_num(c["aim_when_before"], nan=-1.0) >= 1.0
    in_frame = np.nan_to_num(c["aim_when"], nan=9.0) < 1.0
    return {"aim_foresaw_a_frame_ahead": int(foreseen.sum()), "aim_foresaw_and_estimated_in": int((foreseen & c["estimated_in"]).sum()),
            "aim_saw_in_its_frame": int(in_frame.sum()),
            "aim_saw_in_the_first_fifth_of_its_frame": int((in_frame & (c["aim_when"] < 0.2)).sum()),
            "contact_time_in_its_frame": _quantiles(c["aim_when"][in_frame]) if in_frame.any() else None}


if __name__ == "__main__":
    main()
