"""Play-time swing planning: the best of K imagined replays of each incoming ball.

Beyond the paper. The policy's swings are mistimed by a frame or two (docs/RESULTS.md, sessions 24-25),
and cloning cannot reproduce the precision a return needs (`control refine` finds the better
swings but its fit loses most of them). Both worlds are deterministic, so a player can
instead try its swing before it plays it, in the spirit of sampling-based character control
(SAMCON and its successors): when a ball is launched at it, the ball's approach is replayed K
times from the state it was launched in (`search.play_branches`: branch 0 as the policy plays,
every other with one held offset of the action mean), the replays are ranked as `control refine`
ranks them (`Branches.score`: by default where the return goes), and the best offset is added to
the policy's actions until that ball is met or gone. With `rounds` above 1 the search goes on
around its best offset (the cross-entropy method's narrowing, with one elite): each later round
replays K offsets drawn about the best so far, with the noise narrowed, and keeps what beats it;
for the balls none of whose replays has yet landed in within `settle_m` of the target (by default:
landed in at all).

The replays start where play was (`search.PlayState`: the observation, the MVAE rollout's state,
the aims', what the eyes followed and, in the physics world, the simulated body's whole state,
`physics.BodySnapshot`). In `eval` (`play_planned`) that is just after the step that launched the
ball, which the player learns of only then: the ball is sent as the replay starts and the offsets
apply from its first step. A replay from before the launch step would miss what that step did: on
slices 85 of 120 balls came while the last one, missed, was still coming, and the aims worked on
it in that step. The rally plans from before the step that handed the ball on, the offsets a step
into each replay (`offset_from=1`). The replay is not the play itself (its frame is rebuilt from
the pose features, to float error), so a planned outcome is a forecast: the planner counts what it
forecast beside what happened.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np
import torch

from tennislab.control.balls import INCOMING
from tennislab.control.env import TaskConfig, TennisEnv
from tennislab.control.policy import Controller
from tennislab.control.search import AimWeights, Launches, ScoreKind, branch_noise, new_launches, play_branches, play_state
from tennislab.errors import UserError


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    branches: int = 0
    """imagined replays of each incoming ball (branch 0: the policy as it plays); 0 plays the policy alone"""
    latent_noise: float = 0.5
    """std of a replay's offset of the latent (the MVAE's prior has std 1)"""
    correction_noise: float = 0.1
    """std of a replay's offset of the three swing-arm corrections, in radians"""
    turn_noise: float = 0.2
    """std of the racket-turn offset (policies with racket-turn actions), applied near the hitting point only"""
    rounds: int = 1
    """rounds of replays a ball (cross-entropy style): each round after the first replays
    `branches` offsets drawn around the best so far (its branch 0), with the noise narrowed"""
    narrowing: float = 0.5
    """each later round's noise as a fraction of the round's before"""
    settle_m: Optional[float] = None
    """later rounds replay each ball until its best replay lands in within this distance of the
    target (0: every round replays every ball, for a nearer bounce or the asked spin); unset, until
    it lands in at all, so a round costs little where most land"""
    score: ScoreKind = "aim"
    """how the replays rank (`search.Branches.score`): aim by in/out, distance to the target and
    spin; hit by eq. 9's bounce reward"""
    aim_weights: AimWeights = AimWeights()
    """the aim score's weights of the asked spin and of nearness to the target"""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.branches < 0 or self.branches == 1:
            raise UserError(f"plan branches must be 0 (off) or at least 2, got {self.branches}")
        if min(self.latent_noise, self.correction_noise, self.turn_noise) < 0:
            raise UserError("plan noise levels must be zero or more")
        if self.rounds < 1 or not 0.0 < self.narrowing <= 1.0:
            raise UserError(f"plan rounds must be 1 or more and narrowing in (0, 1], got {self.rounds} and {self.narrowing}")
        if self.settle_m is not None and not self.settle_m >= 0:
            raise UserError(f"plan settle_m must be zero or more, got {self.settle_m}")

    @property
    def on(self) -> bool:
        return self.branches > 1


@dataclasses.dataclass
class PlanTally:
    """What the planner forecast for the balls it planned (to set beside what happened)."""

    planned: int = 0
    forecast_hits: int = 0
    forecast_in: int = 0

    def summary(self, cfg: PlanConfig) -> dict:
        rate = (lambda count: count / self.planned) if self.planned else (lambda count: None)
        return {"branches": cfg.branches, "rounds": cfg.rounds, "settle_m": cfg.settle_m, "score": cfg.score, "planned_balls": self.planned,
                "forecast_hit_rate": rate(self.forecast_hits), "forecast_in_rate": rate(self.forecast_in)}


TURN_WINDOW = (4, 2)
"""frames before and after the hitting point in which a racket turn's offset applies (as `control refine`'s default)"""


class SwingPlanner:
    """A controller whose action mean is offset, ball by ball, by the best of its imagined replays."""

    def __init__(self, controller: Controller, task: TaskConfig, cfg: PlanConfig, tally: PlanTally | None = None) -> None:
        self.controller, self.task, self.cfg = controller, task, cfg
        self.std, self.windowed = branch_noise(controller.task, controller.embedding.latent_dim,
                                               cfg.latent_noise, cfg.correction_noise, cfg.turn_noise)
        self.held = torch.zeros(task.num_envs, len(self.std))
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.tally = PlanTally() if tally is None else tally

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.controller.act(obs) + self.held

    def plan(self, envs: np.ndarray, launches: Launches, launched: bool = False) -> None:
        """Choose the held offsets of `envs` (E,), which have just been sent `launches` (E balls),
        their states play's before the launch step or, `launched`, after it (`search.play_branches`)."""
        if not len(envs):
            return
        g, k = len(envs), self.cfg.branches
        best, best_score = torch.zeros(g, self.held.shape[1]), np.full(g, -np.inf)
        best_hit, best_in, best_error = np.zeros(g, bool), np.zeros(g, bool), np.full(g, np.inf)
        for round_ in range(self.cfg.rounds):
            settled = best_in & (best_error < self.cfg.settle_m) if self.cfg.settle_m is not None else best_in
            rows = np.flatnonzero(~settled) if round_ else np.arange(g)
            if not len(rows):
                break
            result = play_branches(self.controller.actor, self.controller.embedding, self.task, launches.take(rows) if round_ else launches, k,
                                   self.std * self.cfg.narrowing ** round_, self.generator, windowed=self.windowed,
                                   window=TURN_WINDOW, offset_from=0 if launched else 1, centre=best[torch.as_tensor(rows)] if round_ else None,
                                   launched=launched)
            score = result.score(self.cfg.score, self.cfg.aim_weights).reshape(len(rows), k)
            top = score.argmax(1)  # ties go to the lower branch: the policy first, then the best so far
            chosen, top_score = np.arange(len(rows)) * k + top, score[np.arange(len(rows)), top]
            better = top_score > best_score[rows]
            won, chosen = rows[better], chosen[better]
            best[torch.as_tensor(won)] = result.offsets[torch.as_tensor(chosen)]
            best_score[won], best_hit[won], best_in[won] = top_score[better], result.hit[chosen], result.landed_in[chosen]
            best_error[won] = result.bounce_error_m[chosen]
        self.held[torch.as_tensor(envs)] = best
        self.tally.planned += g
        self.tally.forecast_hits += int(best_hit.sum())
        self.tally.forecast_in += int(best_in.sum())

    def release(self, done: np.ndarray) -> None:
        """Drop the offsets of the players whose ball is no longer coming (met, missed or gone)."""
        self.held[torch.as_tensor(done)] = 0.0


def play_planned(env: TennisEnv, planner: SwingPlanner) -> None:
    """One session batch of `env` to its end, `planner` choosing each launched ball's offset."""
    obs = env.observe()
    for _ in range(env.max_episode_length):
        launched_before = env.balls_launched.copy()
        obs, *_ = env.step(planner.act(obs))
        planner.release(env.balls.state != INCOMING)
        if (env.balls_launched > launched_before).any():
            planner.plan(*new_launches(env, play_state(env, obs), launched_before), launched=True)

