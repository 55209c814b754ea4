"""Does a swing planner's replay of a ball forecast what play then does with it? (issue 9)

Plays protocol sessions (tennislab.eval.protocol: 15 launcher balls, stage 3 targets) with a
high-level checkpoint and both aims. At every launch it replays the ball once with no offset
(`search.play_branches`, branch 0: the policy as it plays), from play's state before the launch step
(`--start before`, as the rally and `control refine` replay) or just after it (`--start after`, as
`eval --plan.branches` replays), and sets the replay's hit and estimated bounce-in beside what play
then did with that ball. The balls are split by whether the previous one was still coming when
this one was launched (a miss on its way past, on which the aims act in play's launch step).

Usage: .venv/bin/python scripts/replay_fidelity.py CHECKPOINT [--launcher paper|rally|slice] [--sessions 8] [--start before|after] [--world kinematic|physics]
Prints one JSON object. About 20 minutes on one core for 8 kinematic sessions of slices.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from tennislab.control.balls import INCOMING
from tennislab.control.env import TennisEnv
from tennislab.control.plan import TURN_WINDOW
from tennislab.control.policy import Controller
from tennislab.control.search import branch_noise, new_launches, play_branches, play_state
from tennislab.eval.protocol import protocol_task
from tennislab.physics.launcher import LAUNCHERS


def _tally(rows: np.ndarray) -> dict:
    """rows (n, 4) bool: forecast hit, forecast in, hit, in."""
    return {"balls": len(rows), "forecast_hits": int(rows[:, 0].sum()), "hits": int(rows[:, 2].sum()),
            "hit_mismatches": int((rows[:, 0] != rows[:, 2]).sum()), "forecast_in": int(rows[:, 1].sum()),
            "in": int(rows[:, 3].sum()), "in_mismatches": int((rows[:, 1] != rows[:, 3]).sum())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--launcher", choices=sorted(LAUNCHERS), default="paper")
    parser.add_argument("--sessions", type=int, default=8)
    parser.add_argument("--seed", type=int, default=2023)
    parser.add_argument("--start", choices=("before", "after"), default="after")
    parser.add_argument("--world", choices=("kinematic", "physics"), default="kinematic")
    args = parser.parse_args()
    torch.set_num_threads(1)
    controller = Controller.load(args.checkpoint).with_constraints(True, True)
    task = protocol_task(controller, args.sessions, 15, args.seed, args.world, launch=LAUNCHERS[args.launcher])
    env = TennisEnv(controller.embedding, task)
    std, windowed = branch_noise(controller.task, controller.embedding.latent_dim, 0.0, 0.0, 0.0)
    generator, after = torch.Generator().manual_seed(0), args.start == "after"
    forecasts = []  # (session, ball number in it, previous ball still coming, forecast hit, forecast in)
    obs = env.observe()
    for _ in range(env.max_episode_length):
        coming, launched = env.balls.state == INCOMING, env.balls_launched.copy()
        before = None if after else play_state(env, obs)  # built only where the replays start from it
        obs, *_ = env.step(controller.act(obs))
        envs, launches = new_launches(env, play_state(env, obs) if after else before, launched)
        if not len(envs):
            continue
        replay = play_branches(controller.actor, controller.embedding, env.cfg, launches, 2, std, generator, windowed=windowed,
                               window=TURN_WINDOW, offset_from=0 if after else 1, launched=after)
        for j, e in enumerate(envs):
            forecasts.append((env.session[e], env.balls_launched[e], coming[e], replay.hit[2 * j], replay.landed_in[2 * j]))
    shots = env.balls.take_finished()
    rows, coming = [], []
    for session, number, was_coming, hit, landed in forecasts:
        mine = np.flatnonzero(shots["session"] == session)
        shot = mine[np.argsort(shots["launch_frame"][mine])][number - 1]
        rows.append((hit, landed, shots["hit"][shot], shots["bounce_in"][shot]))
        coming.append(was_coming)
    rows, coming = np.array(rows, bool).reshape(-1, 4), np.array(coming, bool)
    print(json.dumps({"checkpoint": args.checkpoint, "launcher": args.launcher, "world": args.world, "start": args.start,
                      "sessions": args.sessions, "seed": args.seed, "all": _tally(rows),
                      "previous_ball_still_coming": _tally(rows[coming]), "otherwise": _tally(rows[~coming])}, indent=2))


if __name__ == "__main__":
    main()
