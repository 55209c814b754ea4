"""`tennislab control refine`: best-of-K branch search around the policy's own play, cloned back into it.

Beyond the paper, for our budget. PPO's action noise undid the cloned timing (docs/RESULTS.md), and
own-play relabelling (`pretrain --self-rounds`) only teaches the policy what it already does: a
ball moved to meet each swing says nothing about reaching the ball that came. Both worlds are
deterministic, so the policy's play can be branched instead. Each round:

1. the policy plays `sessions` sessions of the evaluation protocol's kind (15 launcher balls,
   stage 3 targets) in the chosen world, on seeds of its own; the state just before each launch
   is kept with the ball that came, its target and wanted spin;
2. `groups` of those launches are replayed `branches` times each from that state: branch 0 as the
   policy plays, every other with the action mean offset by one draw (latent and corrections),
   held for the whole approach; a racket turn's offset (policies with `racket_turn`) only in a
   few frames around the ball's hitting point. This is a local search around the policy, played exactly in the
   world it is measured in (in the physics world the simulated body starts where play's was);
3. a branch that misses scores minus its closest approach of racket head to ball; one that hits
   scores above every miss (`--score`): hit ranks hits by eq. 9's bounce reward (1 + r_ball),
   aim by where the return goes: in the court above out, nearer the target above farther, the
   asked spin above the other (eq. 9 pays ~0 beyond 4 m of the target, so it cannot tell a
   return that lands at the player's feet from one that just misses the line);
4. labels (`--labels`). gradient (default): branch 0's states, up to the ball's contact or
   hitting point plus `tail_frames`, are labelled with the policy's own actions moved along the
   rank-weighted mean of the group's offsets, a finite-difference step of the kind evolution
   strategies take, in which every group counts, misses by how near they came. best: in every
   group whose best branch hits and beats branch 0, that branch's states are labelled with the
   actions it took, beside an anchor of branch 0's states in the other groups labelled with the
   policy's own means;
5. the actor is fitted to them (`control.demos.clone`, the critic to the branches' returns).

Every round writes `round_<r>.pt` (and `latest.pt`) and its figures into summary.json, so a run
cut short keeps its rounds; a later run starts from any of them.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import torch
from scipy.stats import rankdata
from tqdm import tqdm

from tennislab.config import from_dict, to_dict, write_resolved_config
from tennislab.control.balls import INCOMING
from tennislab.control.character import NUM_CORRECTIONS, NUM_RACKET_TURN, KinematicCharacter
from tennislab.control.demos import NEVER, BallSchedule, DemonstrationEnv, LabelledStates, Played, clone
from tennislab.control.env import TaskConfig, TennisEnv
from tennislab.control.face import SolvedTurns, solve_turns
from tennislab.control.physics import BodySnapshot, SimulatedBody, require_tracker
from tennislab.control.policy import Controller
from tennislab.embedding.rollout import MotionEmbedding
from tennislab.errors import UserError
from tennislab.io import write_json
from tennislab.physics.launcher import LAUNCHERS, Launch, LauncherName
from tennislab.physics.racket import RacketHead
from tennislab.physics.world import BallFlight
from tennislab.rl.ppo import LATEST, PPOConfig, Trainer, read_checkpoint, widen_actions
from tennislab.rl.vecenv import RslVecEnv, policy_observation


ScoreKind = Literal["hit", "aim"]
"""how a branch search ranks hits (Branches.score)"""


@dataclasses.dataclass
class RefineArgs:
    policy: Path
    """the high-level checkpoint to refine (a run's latest.pt or a shipped models/control/STYLE/policy.pt)"""
    out: Path
    """run folder: round_<r>.pt, latest.pt, summary.json, config.json"""
    world: Literal["kinematic", "physics"] = "physics"
    """where the policy plays and its branches are searched (the world it will be measured in)"""
    tracker: Path = Path("models/imitation/policy.pt")
    """the low-level policy of the physics world"""
    rounds: int = 4
    sessions: int = 32
    """protocol sessions the policy plays per round to find the states it meets balls in"""
    session_balls: int = 15
    groups: int = 128
    """launches searched per round"""
    branches: int = 16
    """replays of each launch (branch 0: the policy itself)"""
    latent_noise: float = 0.5
    """std of a branch's offset of the latent (the MVAE's prior has std 1)"""
    correction_noise: float = 0.1
    """std of a branch's offset of the three swing-arm corrections, in radians"""
    racket_turn: bool = False
    """give a policy that lacks them the three racket-turn actions (`CharacterConfig.racket_turn`:
    the racket turned about its head centre), zero at first, so the policy starts as it played"""
    turn_noise: float = 0.2
    """std of a branch's offset of the racket turn, in radians (policies with racket-turn actions)"""
    turn_window: tuple[int, int] = (4, 2)
    """the turn's offset is applied only from this many frames before the ball's hitting point to
    this many after it. Held over the whole approach, a turn changes what the policy sees and
    it plays otherwise: 0.2 rad held cost rh1 a third of its branches' kinematic hits, in this
    window none"""
    aim_face: Optional[bool] = None
    """play (and ship) the policy with the face aim on or off (`tennislab.control.face.aim_faces`:
    the racket turned at contact toward the return's target); unset, as it was trained"""
    reach_ball: Optional[bool] = None
    """play (and ship) the policy with the racket reach on or off (`tennislab.control.reach.reach_balls`:
    the head moved onto a ball it would just miss); unset, as it was trained"""
    launcher: Optional[LauncherName] = None
    """the balls the policy plays and is searched on (`physics.launcher.LAUNCHERS`): the paper's,
    rally-like ones (slower, half of them backspin, some short) for a player that is to return
    the returns of rallies, or the main job's slices (backspin only); unset, those it was trained
    on. The refined policy's task carries them; its evaluation (`eval`) is still the paper's"""
    score: ScoreKind = "hit"
    """how hits rank: hit by eq. 9's bounce reward; aim by in/out, distance to the target and spin"""
    labels: Literal["gradient", "best", "face"] = "gradient"
    """gradient: branch 0's states labelled with the policy's means moved along the branches'
    rank-weighted offsets (a finite-difference step, every group counts); best: the winning
    branch's states labelled with its actions (only groups where some branch hit and beat branch 0);
    face (policies with racket-turn actions): every play that hit labelled with the policy's means,
    its racket turn around the contact moved by the turn solved there (`tennislab.control.face`)
    where that lands the return in, beside branch 0's states as they were"""
    face_weight: int = 10
    """face labels: each turned step counts this many times in the fit (a round turns a few dozen
    steps among thousands of the policy's own)"""
    face_window: tuple[int, int] = (1, 0)
    """face labels: the solved turn labels the steps from this many before the contact step to this
    many after it. (1, 0) are the two poses the contact falls between; a turn from 4 steps before
    changes what the policy sees and it swings otherwise (measured on rh1's kinematic contacts:
    a solved turn replayed over (1, 0) kept 58 of 64 hits and landed 28 in, over (4, 2) 48 and 14).
    In the physics world the tracker needs the lead: over (1, 0) 38 of 38 hits and 6 in, over
    (4, 0) 34 and 14, over (8, 0) 28 and 8"""
    step: float = 1.0
    """gradient labels: how far the means move, as a share of the rank-weighted mean offset"""
    tail_frames: int = 6
    """frames after the contact (or the ball's hitting point) that are labelled too"""
    anchor_ratio: float = 2.0
    """best labels: anchor rows (the policy's own means where no branch did better) per searched row"""
    epochs: int = 20
    lr: float = 1e-4
    batch_size: int = 512
    held_out_fraction: float = 0.1
    """share of each round's groups kept out of the fit (their action error is reported)"""
    seed: int = 0
    torch_threads: int = 1
    progress_bar: bool = True

    def __post_init__(self) -> None:
        if min(self.rounds, self.sessions, self.session_balls, self.groups, self.epochs, self.batch_size) < 1 or self.branches < 2:
            raise UserError("rounds, sessions, session_balls, groups, epochs and batch_size must be positive, branches at least 2")
        if min(self.latent_noise, self.correction_noise, self.turn_noise, self.tail_frames, self.anchor_ratio, *self.turn_window) < 0:
            raise UserError("latent_noise, correction_noise, turn_noise, tail_frames, anchor_ratio and turn_window must be zero or more")
        if min(self.face_window) < 0 or self.face_weight < 1:
            raise UserError("face_window must be zero or more and face_weight positive")
        if not 0.0 <= self.held_out_fraction < 1.0:
            raise UserError(f"held_out_fraction must be in [0, 1), got {self.held_out_fraction}")


@dataclasses.dataclass(frozen=True)
class AimWeights:
    """How the aim score (`Branches.score`) weighs a return that lands in: 1 for landing in, plus
    `spin` with the asked spin, plus `closeness` / (1 + error / `error_scale_m`) for its nearness to
    the target. The defaults put the asked spin before nearness (a return with the asked spin
    outranks one without it wherever each lands); a larger `closeness` or a smaller `error_scale_m`
    trades spin for the bounce error the protocol reports."""

    spin: float = 0.5
    """the bonus of a return in with the asked spin"""
    closeness: float = 0.5
    """the weight of nearness to the target (its term lies in (0, closeness])"""
    error_scale_m: float = 5.0
    """a return at this distance from its target counts half as near as one on it"""

    def __post_init__(self) -> None:
        if min(self.spin, self.closeness) < 0 or not self.error_scale_m > 0:
            raise UserError(f"aim weights must be zero or more and the error scale positive, got {self}")


@dataclasses.dataclass(frozen=True)
class PlayState:
    """What a launch's replay starts from: the play's state before a step (`before_step`), so
    that the replay plays on as the play did. A reset to the frame's features would condition the
    MVAE on the corrected pose and start with no phase, racket speed, last target or aim."""

    features: torch.Tensor  # (L, 288) the kinematic character's pose features
    observation: torch.Tensor  # (L, D) what the policy saw then
    condition: torch.Tensor  # (L, 288) the MVAE's normalised condition then: its last decoded frame, before corrections and constraints
    root: torch.Tensor      # (L, 3) and the root its rollout integrates from
    aims: np.ndarray        # (L, 2, 3) the face aim's turn and the racket reach's shift then (their searches start there)
    gaze: np.ndarray        # (L, 3) what the eyes followed in that step (NaN: nothing): the last ball still in play, in a rally the one just returned
    body: Optional[BodySnapshot] = None
    """the physics world: the simulated body then (None in the kinematic world)"""

    @staticmethod
    def of(character: KinematicCharacter, observation: torch.Tensor, aims: np.ndarray, gaze: np.ndarray,
           body: Optional[SimulatedBody] = None) -> "PlayState":
        """The state of a kinematic `character` (N players) about to play from `observation`, with
        its aims (N, 2, 3) then (the face aim's turn and the racket reach's shift) and its gaze
        target in the step (N, 3), all in its own frame; in the physics world with its simulated `body`."""
        rollout = character.rollout
        return PlayState(character.frame.features.clone(), observation.clone(), rollout.condition.clone(), rollout.root.clone(),
                         np.array(aims, dtype=float), np.array(gaze, dtype=float), None if body is None else body.snapshot())

    def take(self, rows: np.ndarray) -> "PlayState":
        return PlayState(**{f.name: _rows(getattr(self, f.name), rows) for f in dataclasses.fields(self)})

    @staticmethod
    def concatenate(parts: list["PlayState"]) -> "PlayState":
        return PlayState(**{f.name: _join([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(PlayState)})


def _rows(values, rows: np.ndarray):
    if values is None:
        return None
    if isinstance(values, BodySnapshot):
        return values.take(rows)
    return values[torch.as_tensor(rows)] if isinstance(values, torch.Tensor) else values[rows]


def _join(parts: list):
    if parts[0] is None or isinstance(parts[0], BodySnapshot):
        present = [p is not None for p in parts]
        if not all(present):
            if any(present):
                raise ValueError("cannot join play states of the kinematic and the physics world")
            return None
        return BodySnapshot.concatenate(parts)
    return torch.cat(parts) if isinstance(parts[0], torch.Tensor) else np.concatenate(parts)


@dataclasses.dataclass
class Launches:
    """L moments of the policy's play just before a ball was launched at it."""

    state: PlayState        # the play's state then
    ball: Launch            # the L balls that came
    target: np.ndarray      # (L, 2) their asked bounce points
    topspin: np.ndarray     # (L,) and spins

    def __len__(self) -> int:
        return len(self.target)

    def take(self, rows: np.ndarray) -> "Launches":
        return Launches(self.state.take(rows), self.ball.take(rows), self.target[rows], self.topspin[rows])

    @staticmethod
    def concatenate(parts: list["Launches"]) -> "Launches":
        return Launches(PlayState.concatenate([p.state for p in parts]), Launch.concatenate([p.ball for p in parts]),
                        np.concatenate([p.target for p in parts]), np.concatenate([p.topspin for p in parts]))


def play_state(env: TennisEnv, obs: torch.Tensor) -> PlayState:
    """The state of every environment of `env` about to play from observation `obs`."""
    aims = np.stack([env.face_turn, env.ball_shift], 1)
    return PlayState.of(env.character, obs, aims, env.gaze_targets(), env.body)


def before_step(env: TennisEnv, obs: torch.Tensor) -> tuple[PlayState, np.ndarray]:
    """The state of every environment before a step of `env` played from observation `obs`, and
    `env.balls_launched` then (`new_launches` tells the launches of the step by it)."""
    return play_state(env, obs), env.balls_launched.copy()


def own_launches(actor: torch.nn.Module, embedding: MotionEmbedding, task: TaskConfig, progress: bool = False) -> tuple[Launches, float]:
    """The policy's play of `task` (protocol sessions): the state before every launch, and its hit rate."""
    env = TennisEnv(embedding, task)
    actor.eval()
    obs = env.observe()
    found = []
    for _ in tqdm(range(env.max_episode_length), desc="own play", unit="frame", disable=not progress):
        before, launched = before_step(env, obs)
        with torch.no_grad():
            action = actor(policy_observation(obs))
        obs, *_ = env.step(action)
        found.append(new_launches(env, before, launched)[1])
    shots = env.balls.take_finished()
    return Launches.concatenate(found), float(shots["hit"].mean()) if len(shots["hit"]) else 0.0


def new_launches(env: TennisEnv, state: PlayState, launched: np.ndarray) -> tuple[np.ndarray, Launches]:
    """The environments that launched a ball in the step just taken, and those balls with `state`:
    play's before that step (as `before_step` gives it, with `launched`, `env.balls_launched` then)
    or after it (`play_state`)."""
    new = np.nonzero(env.balls_launched > launched)[0]
    return new, Launches(state.take(new), env.pool.take(env.pick[new]), env.target[new], env.target_topspin[new])


def branch_noise(task: TaskConfig, latent_dim: int, latent_noise: float, correction_noise: float,
                 turn_noise: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(A,) std of a branch's action offset for a policy of `task`, and (A,) which actions are
    windowed (the racket turn's, where the character has one)."""
    turns = NUM_RACKET_TURN if task.character.racket_turn else 0
    std = torch.cat([torch.full((latent_dim,), latent_noise), torch.full((NUM_CORRECTIONS,), correction_noise),
                     torch.full((turns,), turn_noise)])
    return std, torch.arange(len(std)) >= latent_dim + NUM_CORRECTIONS


@dataclasses.dataclass
class Branches:
    """G launches replayed K times each: N = G * K plays of T steps, group-major."""

    obs: torch.Tensor       # (N, T, D) before each step
    actions: torch.Tensor   # (N, T, A) taken
    offsets: torch.Tensor   # (N, A) each play's offset of the action mean (0 for branch 0)
    offset_on: torch.Tensor  # (N, T, A) bool: where that offset was applied (all steps, or a window)
    hitting_step: np.ndarray  # (N,) the step at which its ball first reaches hitting height
    reward: torch.Tensor    # (N, T)
    hit: np.ndarray         # (N,) the ball was returned
    hit_step: np.ndarray    # (N,) the step of the contact (-1: none)
    ball_reward: np.ndarray  # (N,) eq. 9 at the contact (0: none, or the wrong spin)
    landed_in: np.ndarray   # (N,) the return's estimated bounce is in
    closest_m: np.ndarray   # (N,) closest approach of racket head to the incoming ball
    bounce_error_m: np.ndarray  # (N,) estimated bounce of the return to its target (inf: no hit or no bounce)
    right_spin: np.ndarray  # (N,) the return has the asked spin
    contact: dict[str, np.ndarray]  # `BallRound.contact` of each play's contact (NaN rows: none)
    target: np.ndarray      # (N, 2) the asked bounce point

    def score(self, kind: ScoreKind = "hit", weights: AimWeights = AimWeights()) -> np.ndarray:
        """(N,) a hit beats any miss and misses rank by how near the racket came. Hits rank by eq. 9
        (kind hit: 1 + r_ball in [1, 2]) or by where they go (aim, with the default `weights`:
        1 + in + 0.5 in and the asked spin + 0.5 / (1 + error / 5 m), in [1, 3])."""
        if kind == "hit":
            hit_score = 1.0 + self.ball_reward
        else:
            closeness = 1.0 / (1.0 + self.bounce_error_m / weights.error_scale_m)
            hit_score = 1.0 + self.landed_in + weights.spin * (self.landed_in & self.right_spin) + weights.closeness * closeness
        return np.where(self.hit, hit_score, -self.closest_m)


def play_branches(actor: torch.nn.Module, embedding: MotionEmbedding, task: TaskConfig, launches: Launches, branches: int,
                  offset_std: torch.Tensor, generator: torch.Generator, extra_frames: int = 8, progress: bool = False,
                  windowed: Optional[torch.Tensor] = None, window: tuple[int, int] = (0, 0), offset_from: int = 0,
                  centre: Optional[torch.Tensor] = None, launched: bool = False) -> Branches:
    """Replay each launch `branches` times from its state with action offsets (branch 0: none,
    or the launch's `centre` (G, A), around which the others are drawn), until every ball has
    passed its hitting point `extra_frames` ago. An offset is held over the whole approach from
    step `offset_from` on, except on the actions `windowed` (A,) bool: those only from window[0]
    steps before the ball's hitting point to window[1] after it.

    The states are play's before the step that launched each ball (`before_step`), whose launch
    ends the replay's step 0, or with `launched` play's just after that step (`play_state`): the
    ball is then sent as the replay starts. Play's launch step can act on the ball before (a miss
    still coming, on which the aims work), which a replay from before it lacks."""
    g, k = len(launches), branches
    n = g * k
    schedule = BallSchedule(frame=np.column_stack([np.full(n, 0 if launched else 1), np.full(n, NEVER)]),
                            ball=np.column_stack([np.repeat(np.arange(g), k), np.zeros(n, int)]),
                            target=np.stack([np.repeat(launches.target, k, 0), np.full((n, 2), np.nan)], 1),
                            topspin=np.column_stack([np.repeat(launches.topspin, k), np.ones(n, bool)]),
                            contact=np.full((n, 2), -1))
    frames = int(np.ceil(task.rules.max_incoming_s * embedding.fps)) + extra_frames + 2
    replay_task = dataclasses.replace(task, num_envs=n, episode_frames=frames + 1, launch_pool=1, max_balls=None,
                                      stagger_episodes=False, terminate_on_fall=False, serve_fraction=0.0)
    start = launches.state
    env = DemonstrationEnv(embedding, replay_task, start.features.repeat_interleave(k, 0), launches.ball, schedule,
                           first_gaze=None if launched else np.repeat(start.gaze, k, 0))
    steps = min(frames, 1 + int(env.hit_frame[:g].max()) + extra_frames)
    offsets = torch.randn(n, offset_std.numel(), generator=generator) * offset_std
    offsets[::k] = 0.0
    if centre is not None:
        offsets += centre.repeat_interleave(k, 0)
    windowed = torch.zeros(offset_std.numel(), dtype=torch.bool) if windowed is None else windowed
    hitting_step = np.repeat(env.hit_frame[:g], k) - int(launched)  # steps after the launch, which ends step 0 or precedes it
    actor.eval()
    obs_all, act_all, rew_all, on_all = [], [], [], []
    hit, hit_step = np.zeros(n, bool), np.full(n, -1)
    ball_reward, landed_in, closest = np.zeros(n), np.zeros(n, bool), np.full(n, np.inf)
    bounce_error, right_spin = np.full(n, np.inf), np.zeros(n, bool)
    contact = {key: np.full_like(value, np.nan) for key, value in env.balls.contact.items()}
    # Play on from where the play was (`PlayState`): the MVAE's own state, the aims' and the observation.
    env.character.rollout.condition[:] = start.condition.repeat_interleave(k, 0)
    env.character.rollout.root[:] = start.root.repeat_interleave(k, 0)
    env.face_turn[:], env.ball_shift[:] = np.repeat(start.aims[:, 0], k, 0), np.repeat(start.aims[:, 1], k, 0)
    if start.body is not None:
        if env.body is None:
            raise UserError("these play states are the physics world's: replay them there")
        env.body.restore(np.ones(n, bool), start.body.repeat(k))
    if launched:
        env.launch_first()
    obs = start.observation.repeat_interleave(k, 0)
    for t in tqdm(range(steps), desc="branches", unit="frame", disable=not progress):
        with torch.no_grad():
            near = torch.as_tensor((t >= hitting_step - window[0]) & (t <= hitting_step + window[1]))
            on = (~windowed[None] | near[:, None]) & (t >= offset_from)
            action = actor(policy_observation(obs)) + offsets * on
        on_all.append(on)
        obs_all.append(obs)
        act_all.append(action)
        obs, reward, _, _, info = env.step(action)
        rew_all.append(reward)
        incoming = env.balls.state == INCOMING
        gap = (env.player_frame.racket_centre.double().numpy() - env.balls.pos)
        closest = np.where(incoming, np.minimum(closest, np.linalg.norm(gap, axis=1)), closest)
        now = env.balls.returned & ~hit
        hit_step[now] = t
        ball_reward[now] = info["terms"]["ball_reward"].numpy()[now]
        landed_in[now] = env.balls.estimated_in[now]
        error = np.linalg.norm(env.balls.estimated_bounce[now] - env.target[now], axis=1)
        bounce_error[now] = np.where(np.isfinite(error), error, np.inf)
        right_spin[now] = env.balls.estimated_topspin[now] == env.target_topspin[now]
        for key, value in env.balls.contact.items():
            contact[key][now] = value[now]
        hit |= now
    return Branches(obs=torch.stack(obs_all, 1), actions=torch.stack(act_all, 1), offsets=offsets,
                    offset_on=torch.stack(on_all, 1), hitting_step=hitting_step,
                    reward=torch.stack(rew_all, 1), hit=hit,
                    hit_step=hit_step, ball_reward=ball_reward, landed_in=landed_in, closest_m=np.where(np.isfinite(closest), closest, 99.0),
                    bounce_error_m=bounce_error, right_spin=right_spin, contact=contact, target=env.target.copy())


@dataclasses.dataclass
class Selection:
    """Which plays of a branch search are labelled: per play (N,) a row mask over its steps."""

    searched: np.ndarray    # (N, T) steps of the winning branches, up to their contact + tail
    anchor: np.ndarray      # (N, T) branch 0's steps in the groups no branch beat
    improved: np.ndarray    # (G,) groups whose best branch hits and beats branch 0
    best_hit: np.ndarray    # (G,) some branch of the group hits


def steps_through(plays: np.ndarray, last: np.ndarray, n: int, steps: int) -> np.ndarray:
    """(n, steps) mask of steps 0..last[i] (cut at the final step) of each play `plays[i]`, nothing elsewhere."""
    mask = np.zeros((n, steps), bool)
    mask[plays] = np.arange(steps)[None] <= np.minimum(last, steps - 1)[:, None]
    return mask


def select(result: Branches, branches: int, tail_frames: int, score_kind: ScoreKind = "hit") -> Selection:
    n, steps = result.hit.shape[0], result.obs.shape[1]
    g = n // branches
    score = result.score(score_kind).reshape(g, branches)
    best = score.argmax(1)
    rows = np.arange(g) * branches + best
    improved = result.hit[rows] & (score[np.arange(g), best] > score[:, 0] + 1e-9)
    searched = steps_through(rows[improved], result.hit_step[rows[improved]] + tail_frames, n, steps)
    anchor = np.zeros((n, steps), bool)
    anchor[np.arange(g)[~improved] * branches] = True
    return Selection(searched=searched, anchor=anchor, improved=improved, best_hit=result.hit.reshape(g, branches).any(1))


def centred_ranks(score: np.ndarray) -> np.ndarray:
    """(G, K) ranks within each row mapped onto [-0.5, 0.5], ties sharing their mean rank."""
    k = score.shape[1]
    return (rankdata(score, axis=1) - 1.0) / (k - 1) - 0.5


def gradient_labels(result: Branches, branches: int, step: float, tail_frames: int,
                    score_kind: ScoreKind = "hit") -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """Branch 0's actions moved by `step` times its group's rank-weighted mean offset
    (sum_k r_k e_k / sum_k |r_k|) where the offsets were applied, on its steps up to the ball's
    contact or hitting point plus `tail_frames`; returns (N, T, A) labels, the (N, T) mask of labelled steps (branch 0 only) and
    the (G, A) moves."""
    n, steps = result.hit.shape[0], result.obs.shape[1]
    g = n // branches
    ranks = torch.as_tensor(centred_ranks(result.score(score_kind).reshape(g, branches)), dtype=torch.float32)
    weights = ranks / ranks.abs().sum(1, keepdim=True).clamp_min(1e-9)
    move = step * torch.einsum("gk,gka->ga", weights, result.offsets.reshape(g, branches, -1))
    labels = result.actions.clone()
    labels[::branches] += move[:, None] * result.offset_on[::branches]
    own = np.arange(g) * branches
    last = np.where(result.hit[own], result.hit_step[own], result.hitting_step[own]) + tail_frames
    return labels, steps_through(own, last, n, steps), move.numpy()


def face_labels(result: Branches, branches: int, window: tuple[int, int], tail_frames: int, head: RacketHead, flight: BallFlight,
                turn_scale: float) -> tuple[torch.Tensor, np.ndarray, torch.Tensor, SolvedTurns]:
    """The policy's own means on every play, with the racket turn of the steps from window[0]
    before each contact to window[1] after it moved by the turn solved at that contact where the
    solve lands the return in (`face.solve_turns`; the returns go to the far half, +y). Labelled:
    those plays up to their contact plus `tail_frames`, and branch 0 of every group up to its
    contact or hitting point plus tail. Returns the (N, T, A) labels, the (N, T) mask, the (N, T)
    steps whose turn was changed, and the solve of every hit."""
    n, steps, _ = result.actions.shape
    own = result.actions - result.offsets[:, None] * result.offset_on
    rows = np.flatnonzero(result.hit)
    solved = solve_turns({k: v[rows] for k, v in result.contact.items()}, result.target[rows], np.ones(len(rows), int), head, flight)
    use = rows[solved.lands_in]
    t = np.arange(steps)[None]
    turned = torch.zeros(n, steps, dtype=torch.bool)
    turned[use] = torch.as_tensor((t >= result.hit_step[use, None] - window[0]) & (t <= result.hit_step[use, None] + window[1]))
    labels = own.clone()
    delta = torch.as_tensor(solved.turn[solved.lands_in] / turn_scale, dtype=labels.dtype)
    labels[use, :, -NUM_RACKET_TURN:] += delta[:, None] * turned[use][..., None]
    first = np.arange(n // branches) * branches
    last = np.where(result.hit[first], result.hit_step[first], result.hitting_step[first]) + tail_frames
    mask = steps_through(use, result.hit_step[use] + tail_frames, n, steps) | steps_through(first, last, n, steps)
    return labels, mask, turned, solved


def median_finite(values: np.ndarray) -> float | None:
    """The median of the finite entries (None if there are none): e.g. the returns' bounce errors."""
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if len(finite) else None


def subsample(mask: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """`mask` with all but `count` of its True entries (drawn at random) turned off."""
    on = np.flatnonzero(mask)
    out = np.zeros_like(mask)
    out.flat[rng.choice(on, size=min(count, len(on)), replace=False)] = True
    return out


def with_anchor(kept: LabelledStates, new_rows: torch.Tensor, played: Played, actions: torch.Tensor, anchor: np.ndarray,
                held: torch.Tensor, ratio: float, gamma: float, rng: np.random.Generator) -> tuple[LabelledStates, torch.Tensor]:
    """What one round fits: every searched state kept so far, plus `ratio` anchor rows per kept
    training row drawn from this round's `anchor` steps; and the mask of this round's rows (the
    normaliser's update). `kept` itself is left as it was."""
    data = dataclasses.replace(kept)
    chosen = subsample(anchor, int(ratio * int((~kept.held_out).sum())), rng)
    added = data.add(played, actions, torch.as_tensor(chosen), held, gamma)
    return data, torch.cat([new_rows, torch.zeros(int(added.sum()), dtype=torch.bool)]) | added


def run(args: RefineArgs) -> dict:
    from tennislab.eval.protocol import protocol_task  # here: the protocol plays through control.plan, which uses this module

    if (args.out / LATEST).exists():
        raise UserError(f"{args.out} already holds a checkpoint; choose a new --out")
    if args.world == "physics":
        require_tracker(args.tracker)
    began = time.perf_counter()
    torch.set_num_threads(args.torch_threads)
    controller = Controller.load(args.policy).with_constraints(args.aim_face, args.reach_ball)
    if args.launcher is not None:
        controller = dataclasses.replace(controller, task=dataclasses.replace(controller.task, launch=LAUNCHERS[args.launcher]))
    embedding = controller.embedding
    state = read_checkpoint(args.policy)
    if args.labels == "face" and not (args.racket_turn or controller.task.character.racket_turn):
        raise UserError("face labels turn the racket: give the policy racket-turn actions (--racket-turn)")
    if args.racket_turn and not controller.task.character.racket_turn:
        state = widen_actions(state, NUM_RACKET_TURN)
        character = dataclasses.replace(controller.task.character, racket_turn=True)
        controller = dataclasses.replace(controller, task=dataclasses.replace(controller.task, character=character))
    ppo = from_dict(PPOConfig, state["ppo"])
    net_task = dataclasses.replace(controller.task, num_envs=2, launch_pool=4, world="kinematic", serve_fraction=0.0)
    meta = {**controller.meta, "embedding": str(controller.embedding_file), "env": to_dict(controller.task),
            "refined": {"from": str(args.policy), "world": args.world, "command": "tennislab control refine"}}
    trainer = Trainer(RslVecEnv(TennisEnv(embedding, net_task)), ppo, args.out, meta=meta, seed=args.seed)
    trainer.load(args.policy, weights_only=True, state=state)
    actor = trainer.alg.actor
    offset_std, windowed = branch_noise(controller.task, embedding.latent_dim, args.latent_noise, args.correction_noise, args.turn_noise)
    rng = np.random.default_rng(args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    kept = LabelledStates()
    rounds = []
    args.out.mkdir(parents=True, exist_ok=True)
    write_resolved_config(args, args.out)
    for r in range(1, args.rounds + 1):
        t0 = time.perf_counter()
        task = protocol_task(controller, args.sessions, args.session_balls, seed=100_000 * (args.seed + 1) + 1000 * r,
                             world=args.world, tracker=args.tracker, launch=controller.task.launch)
        launches, own_hit_rate = own_launches(actor, embedding, task, args.progress_bar)
        if not len(launches):
            raise UserError(f"no ball was launched in {args.sessions} sessions of {args.session_balls} balls")
        picked = launches.take(rng.choice(len(launches), size=min(args.groups, len(launches)), replace=False))
        result = play_branches(actor, embedding, task, picked, args.branches, offset_std, generator, progress=args.progress_bar,
                               windowed=windowed, window=args.turn_window)
        chosen = select(result, args.branches, args.tail_frames, args.score)
        g = len(picked)
        held = torch.as_tensor(np.repeat(rng.random(g) < args.held_out_fraction, args.branches))
        played = Played(obs=result.obs, reward=result.reward, outcome={})
        stats = {"round": r, "own_hit_rate": own_hit_rate, "launches": len(launches), "groups": g,
                 "policy_hit_rate": float(result.hit[:: args.branches].mean()), "best_of_branches_hit_rate": float(chosen.best_hit.mean()),
                 "policy_in_rate": float(result.landed_in[:: args.branches].mean()),
                 "best_in_rate": float(result.landed_in.reshape(g, -1).any(1).mean()),
                 "policy_median_bounce_error_m": median_finite(result.bounce_error_m[:: args.branches]),
                 "improved_groups": int(chosen.improved.sum()), "searched_rows": int(chosen.searched.sum())}
        if args.labels in ("gradient", "face"):
            data = LabelledStates()
            turned = None
            if args.labels == "gradient":
                labels, mask, move = gradient_labels(result, args.branches, args.step, args.tail_frames, args.score)
                stats["mean_move"] = float(np.linalg.norm(move, axis=1).mean())
            else:
                balls = trainer.env.task.balls
                labels, mask, turned, solved = face_labels(result, args.branches, args.face_window, args.tail_frames, balls.head,
                                                           balls.estimate_flight, controller.task.character.racket_turn_scale)
                stats |= {"contacts": int(result.hit.sum()), "solved_in": int(solved.lands_in.sum()),
                          "median_solved_turn_deg": median_finite(np.degrees(np.linalg.norm(solved.turn[solved.lands_in], axis=1)))}
            fresh = data.add(played, labels, torch.as_tensor(mask), held, ppo.gamma)
            for _ in range(args.face_weight - 1 if turned is not None else 0):  # the turned steps count face_weight times
                data.add(played, labels, turned, held, ppo.gamma)
                fresh = torch.cat([fresh, torch.zeros(int(turned.sum()), dtype=torch.bool)])
            stats |= {"labelled_rows": int(mask.sum()), "fitted_rows": len(data.held_out), "fit": clone(trainer, data, args, args.epochs, fresh)}
        else:
            new_rows = kept.add(played, result.actions, torch.as_tensor(chosen.searched), held, ppo.gamma)
            if int(chosen.searched.sum()):
                data, fresh = with_anchor(kept, new_rows, played, result.actions, chosen.anchor, held, args.anchor_ratio, ppo.gamma, rng)
                stats |= {"anchor_rows": int(len(data.held_out) - len(kept.held_out)), "fit": clone(trainer, data, args, args.epochs, fresh)}
        stats["wall_s"] = round(time.perf_counter() - t0, 1)
        rounds.append(stats)
        trainer.progress.wall_s = time.perf_counter() - began
        trainer.progress.samples += int(result.obs.shape[0] * result.obs.shape[1] + task.num_envs * task.episode_frames)
        trainer.save(args.out / f"round_{r}.pt")
        trainer.save(args.out / LATEST)
        summary = {"rounds": rounds, "kept_rows": int(len(kept.held_out)), "wall_s": round(time.perf_counter() - began, 1)}
        write_json(args.out / "summary.json", summary)
        print(f"round {r}: own hit rate {own_hit_rate:.3f}; branches: policy {stats['policy_hit_rate']:.3f}, "
              f"best of {args.branches} {stats['best_of_branches_hit_rate']:.3f}; {stats['improved_groups']} of {g} groups improved")
    return summary
