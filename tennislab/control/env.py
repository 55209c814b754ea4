"""The tennis task of the high-level policy (paper section 7), batched over N environments.

One environment: the court, a ball machine on the far side and one player in its own frame (the
near half). Each control step (30 Hz):
1. the action (a motion-VAE latent and three swing-arm corrections) gives the next target pose
   through `KinematicCharacter` (MVAE decode, corrections, kinematic constraints);
2. the character follows it: in this kinematic world it *is* the target pose (the racket placed
   by forward kinematics), which is the affordable pre-training world of issue 9;
3. the ball flies `substeps` physics steps (120 Hz in stage 1, 360 Hz later), each swept against
   the racket head between its poses; hits get the eq. 9 bounce estimate at once;
4. balls launch every 2-2.5 s from the launcher's distribution, with a target bounce point and
   a wanted spin drawn per ball (stage 1-2: three fixed targets, stage 3: continuous);
5. reward eq. 8 before contact, eq. 9 after it (stage 1: eq. 8 only).

Observation (paper 7.1, in court axes of the player's frame): the MVAE pose features of the
character (288), the phase (sin, cos), the racket head (centre and its velocity relative to the
root, face normal), the ball's next 10 forecast positions relative to the racket head with an
"incoming" flag and the ball's velocity, and the target bounce point relative to the root with the
wanted spin.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import torch

from tennislab.control.balls import INCOMING, BallRound, BallRules, swept_heads
from tennislab.control.character import CharacterConfig, CharacterFrame, KinematicCharacter
from tennislab.control.face import PHYSICS_FACE_AIM, FaceAim, aim_faces, sweep_ahead, within_reach
from tennislab.control.physics import Lead, SimulatedBody
from tennislab.control.reach import BallReach, reach_balls
from tennislab.control.serve import ServeStarts, serve_starts, serve_targets
from tennislab.embedding.rollout import MotionEmbedding
from tennislab.errors import UserError
from tennislab.eval.record import MatchRecord, PlayerInfo, ShotTable
from tennislab.kinematics.rotations import quat_apply
from tennislab.physics.launcher import Launch, LaunchConfig, sample_launches
from tennislab.sim.world import ball_flight

Range = tuple[float, float]
FIXED_TARGETS = ((-3.0, 10.0), (0.0, 10.0), (3.0, 10.0))
"""stage 1-2 return targets (facts.md)"""


@dataclasses.dataclass
class RewardConfig:
    """Eq. 8: exp(-a_r |racket - ball|^2) exp(-a_theta |theta - pi|^2); eq. 9: exp(-a_b |bounce - target|^2)."""

    racket_scale: float = 2.0
    """alpha_r, 1/m^2"""
    phase_scale: float = 2.0
    """alpha_theta, 1/rad^2"""
    bounce_scale: float = 0.25
    """alpha_b, 1/m^2"""
    position_weight: float = 0.15
    """beyond the paper: a dense term before contact, exp(-a_p |racket_xy - hit_xy|^2), pulling
    the racket toward where the incoming ball will first be at hitting height after its bounce.
    Eq. 8 alone pays only when the racket is near the ball at the contact phase, which random
    latents almost never achieve (measured: mean eq. 8 reward ~1e-5 per step for the first
    65k samples); this term gives the reach stage a gradient from the first ball on. 0: off."""
    position_scale: float = 0.5
    """alpha_p, 1/m^2"""
    ball_weight: float = 0.9
    """weight of eq. 9 against eq. 8 once the ball reward is on (stages 2-3; the paper's 0.9)"""


@dataclasses.dataclass
class TaskConfig:
    """One curriculum stage's task; `stage_task(stage)` gives the paper's three."""

    stage: int = 1
    """1: reach (eq. 8 only); 2: three fixed targets; 3: continuous targets"""
    num_envs: int = 256
    episode_frames: int = 300
    """10 s at 30 Hz: four shots"""
    physics_hz: int = 120
    """ball and racket-contact rate (120 in stage 1, 360 after)"""
    first_launch_s: Range = (0.2, 0.8)
    launch: LaunchConfig = dataclasses.field(default_factory=LaunchConfig)
    launch_pool: int = 2048
    """distinct incoming balls drawn once from the launcher; each launch picks one at random"""
    max_balls: Optional[int] = None
    """stop launching after this many balls per episode (the evaluation protocol: 15)"""
    start_x: Range = (-0.25, 0.25)
    start_y: Range = (-0.25, 0.25)
    """the player starts in one of its MVAE's ready poses, moved by this much (m) from where that
    pose stood in the training data (behind the centre of the baseline). The MVAE conditions on
    court position: a pose moved a metre away snaps back by ~0.4 m in its first decoded frame."""
    target_x: Range = (-3.0, 3.0)
    target_y: Range = (9.0, 11.0)
    topspin_target_fraction: float = 0.7
    """share of balls asked back with topspin (the rest with backspin)"""
    forecast_frames: int = 10
    forecast_stride: int = 3
    """observed forecast positions are this many control frames apart (paper: 1, i.e. 0.3 s of
    look-ahead; 3 gives 0.9 s, enough to start moving toward the ball on our budget)"""
    hitting_height_m: float = 0.9
    """an incoming ball is at hitting height when it first rises through this after its bounce"""
    rules: BallRules = dataclasses.field(default_factory=BallRules)
    reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)
    character: CharacterConfig = dataclasses.field(default_factory=CharacterConfig)
    surface: str = "hard"
    world: Literal["kinematic", "physics"] = "kinematic"
    """kinematic: the character is the target pose (cheap pre-training world); physics: the
    low-level imitation policy tracks the target in MuJoCo and the simulated body plays"""
    tracker: str = "models/imitation/policy.pt"
    """the low-level policy of the physics world"""
    body_physics_hz: int = 120
    """simulation rate of the physics world's body (the low-level policy's training rate)"""
    fall_distance_m: Optional[float] = None
    """physics world: a body whose joints are on average farther than this from its target gets up
    on it, as in rallies (a rally's replays must play on as the rally does); None, the evaluation
    protocol, leaves a fallen body where it lies"""
    terminate_on_fall: bool = True
    """end an episode when the root leaves the court area or drops (off for evaluation sessions)"""
    stagger_episodes: bool = True
    """start the environments at random points of their first episode (training); off for
    evaluation, where every episode is one whole session"""
    serve_fraction: float = 0.0
    """share of episodes that start with the player's serve: a pre-serve pose from the generated
    library, the ball tossed to the serve's contact point, the target in the diagonal service box
    (tennislab.control.serve); the launcher's balls follow as in any episode"""
    serve_poses: int = 64
    """distinct pre-serve states drawn from the generator"""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.stage not in (1, 2, 3):
            raise UserError(f"stage must be 1, 2 or 3, got {self.stage}")
        if self.num_envs < 1 or self.episode_frames < 2 or self.launch_pool < 1:
            raise UserError("num_envs, episode_frames and launch_pool must be positive")
        if self.physics_hz % 30:
            raise UserError(f"physics_hz must be a multiple of the 30 Hz control rate, got {self.physics_hz}")
        if self.forecast_frames < 1 or self.forecast_stride < 1:
            raise UserError("forecast_frames and forecast_stride must be positive")
        if not 0.0 <= self.serve_fraction <= 1.0 or self.serve_poses < 1:
            raise UserError(f"serve_fraction must be in [0, 1] and serve_poses positive, got {self.serve_fraction}, {self.serve_poses}")


def stage_task(stage: int, **overrides) -> TaskConfig:
    """The paper's curriculum stage `stage` (7.3): 120 Hz then 360 Hz contact."""
    return TaskConfig(**{"stage": stage, "physics_hz": 120 if stage == 1 else 360, **overrides})


def observation_size(forecast_frames: int) -> int:
    return 288 + 2 + 9 + 3 * forecast_frames + 4 + 3


class TennisEnv:
    """N single-player tennis environments (kinematic world); the BatchedTask protocol of
    tennislab.rl.vecenv (observe, step, num_envs, num_actions, episode_length_buf)."""

    def __init__(self, embedding: MotionEmbedding, cfg: TaskConfig, pool: Optional[Launch] = None) -> None:
        """`pool`: the incoming balls to pick from; unset, `cfg.launch_pool` drawn from `cfg.launch`
        (a draw costs seconds of ball flight whatever its size, so replays pass theirs)."""
        self.cfg = cfg
        self.embedding = embedding
        self.num_envs = cfg.num_envs
        self.num_actions = embedding.latent_dim + cfg.character.num_corrections
        self.max_episode_length = cfg.episode_frames
        self.fps = embedding.fps
        self.substeps = cfg.physics_hz // round(self.fps)
        self.rng = np.random.default_rng(cfg.seed)
        self.torch_rng = torch.Generator().manual_seed(cfg.seed)
        n = cfg.num_envs
        self.character = KinematicCharacter(embedding, n, cfg.character)
        self.body = None
        if cfg.world == "physics":
            self.body = SimulatedBody(self.character, Path(cfg.tracker), cfg.body_physics_hz, fall_distance_m=cfg.fall_distance_m)
        humanoid = self.character.humanoid
        self.flight = ball_flight(cfg.surface, cfg.physics_hz)
        head = humanoid.racket.contact_head(self.flight.params)
        self.balls = BallRound(n, self.flight, head, cfg.rules)
        launch_cfg = dataclasses.replace(cfg.launch, physics_dt=1.0 / cfg.physics_hz, toward=-1)
        self.serves: Optional[ServeStarts] = None
        if cfg.serve_fraction > 0:
            self.serves = serve_starts(embedding, self.flight, cfg.physics_hz, cfg.serve_poses, cfg.seed)
        self.serving = np.zeros(n, bool)
        self.serve_row = np.zeros(n, int)
        self.set_pool(sample_launches(cfg.launch_pool, self.rng, launch_cfg, self.flight) if pool is None else pool)
        self.pick = np.zeros(n, int)
        """the pool ball now incoming, per environment (its forecast is a lookup)"""
        self.episode_length_buf = torch.zeros(n, dtype=torch.long)
        self.next_launch = np.zeros(n, int)
        self.balls_launched = np.zeros(n, int)
        self.session = np.zeros(n, int)
        """each episode is one session of the evaluation protocol, numbered in order of start"""
        self.sessions_started = 0
        self.target = np.zeros((n, 2))
        self.target_topspin = np.ones(n, bool)
        self.prev_racket = torch.zeros(n, 3)
        self.face_turn = np.zeros((n, 3))
        """the face aim's racket turn on the last frame (`face.aim_faces`)"""
        self.ball_shift = np.zeros((n, 3))
        """the racket reach's head shift on the last frame (`reach.reach_balls`)"""
        self.sim_seconds = 0.0
        self._recording: Optional[dict] = None
        self._reset(np.ones(n, bool))
        if cfg.stagger_episodes:
            # Spread the first episodes' ends so that the batch does not see every ball at once.
            self.episode_length_buf[:] = torch.randint(cfg.episode_frames, (n,), generator=self.torch_rng)

    def set_pool(self, pool: Launch) -> None:
        """The incoming balls launches pick from (the serves' tosses after them), with their
        forecast tracks and hitting points (a toss's: its serve's contact)."""
        self.launcher_balls = len(pool.pos)
        if self.serves is not None:
            pool = Launch.concatenate([pool, self.serves.toss])
        self.pool = pool
        self.pool_track = launch_tracks(pool, self.flight, self.fps, self.cfg.rules.max_incoming_s, self.substeps)
        self.hit_frame, self.hit_xy = hitting_points(self.pool_track, pool.bounce_time * self.fps, self.cfg.hitting_height_m)
        if self.serves is not None:
            self.hit_frame[self.launcher_balls:] = self.serves.contact_frame - 1
            self.hit_xy[self.launcher_balls:] = self.serves.contact[:, :2]

    @property
    def player_frame(self) -> CharacterFrame:
        """What plays: the simulated body in the physics world, the kinematic character otherwise."""
        return self.body.frame if self.body is not None else self.character.frame

    # -- episodes ---------------------------------------------------------------------------------

    def _reset(self, mask: np.ndarray) -> None:
        envs = np.nonzero(mask)[0]
        k = len(envs)
        if not k:
            return
        self.character.reset(torch.as_tensor(envs), self._start_features(envs))
        if self.body is not None:
            self.body.reset(mask)
        self.prev_racket[envs] = self.player_frame.racket_centre[envs]
        self.balls.clear(mask)
        self.face_turn[mask] = 0.0
        self.ball_shift[mask] = 0.0
        self.balls.frame[mask] = 0
        self.episode_length_buf[torch.as_tensor(envs)] = 0
        self.balls_launched[mask] = 0
        self.next_launch[mask] = self._first_launch(envs)
        self.session[mask] = self.sessions_started + np.arange(k)
        self.sessions_started += k

    def _start_features(self, envs: np.ndarray) -> torch.Tensor:
        """(len(envs), 288) start poses: ready poses of the MVAE, moved by start_x / start_y."""
        cfg, k = self.cfg, len(envs)
        start = self.embedding.start_poses[torch.randint(len(self.embedding.start_poses), (k,), generator=self.torch_rng)].clone()
        start[:, 0] += torch.as_tensor(self.rng.uniform(*cfg.start_x, k), dtype=torch.float32)
        start[:, 1] += torch.as_tensor(self.rng.uniform(*cfg.start_y, k), dtype=torch.float32)
        if self.serves is not None:
            serving = self.rng.random(k) < cfg.serve_fraction
            rows = self.rng.integers(len(self.serves.features), size=k)
            self.serving[envs], self.serve_row[envs] = serving, rows
            start[torch.as_tensor(serving)] = self.serves.features[rows[serving]]
        return start

    def _first_launch(self, envs: np.ndarray) -> np.ndarray:
        """Frame of each new episode's first launch (a serve's toss: the end of the first step)."""
        first = np.round(self.rng.uniform(*self.cfg.first_launch_s, len(envs)) * self.fps).astype(int)
        return np.where(self.serving[envs], 1, first)

    def _next_balls(self, envs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For the launches now in `envs`: (pool ball, target bounce (k, 2), wanted topspin, frame
        of the launch after it), drawn from the task's distributions."""
        cfg, k = self.cfg, len(envs)
        pick = self.rng.integers(self.launcher_balls, size=k)
        if cfg.stage == 3:
            target = np.stack([self.rng.uniform(*cfg.target_x, k), self.rng.uniform(*cfg.target_y, k)], 1)
        else:
            target = np.asarray(FIXED_TARGETS)[self.rng.integers(len(FIXED_TARGETS), size=k)]
        topspin = self.rng.random(k) < cfg.topspin_target_fraction
        interval = self.rng.uniform(*cfg.launch.interval_s, k)
        toss = self.serving[envs] & (self.balls_launched[envs] == 0)
        if toss.any():
            pick[toss] = self.launcher_balls + self.serve_row[envs[toss]]
            root_x = self.player_frame.root_pos[torch.as_tensor(envs[toss]), 0].numpy().astype(float)
            target[toss] = serve_targets(root_x, self.rng)
        return pick, target, topspin, self.balls.frame[envs] + np.round(interval * self.fps).astype(int)

    def _launch(self, mask: np.ndarray) -> None:
        envs = np.nonzero(mask)[0]
        pick, target, topspin, following = self._next_balls(envs)
        self.target[mask], self.target_topspin[mask] = target, topspin
        root_xy = self.player_frame.root_pos[torch.as_tensor(envs), :2].numpy().astype(float)
        self.balls.launch(mask, self.pool.pos[pick], self.pool.vel[pick], self.pool.spin[pick], target, topspin, root_xy, self.session[mask])
        self.pick[mask] = pick
        self.balls_launched[mask] += 1
        self.next_launch[mask] = following

    # -- stepping ---------------------------------------------------------------------------------

    def step(self, actions: torch.Tensor):
        t0 = time.perf_counter()
        cfg = self.cfg
        actions = actions.detach().float()
        if actions.shape != (self.num_envs, self.num_actions) or not torch.isfinite(actions).all():
            raise ValueError(f"actions must be finite ({self.num_envs}, {self.num_actions})")
        latent, corrections = actions[:, : self.embedding.latent_dim], actions[:, self.embedding.latent_dim :]
        before = self.player_frame
        self.prev_racket = before.racket_centre.clone()
        frame = self.character.step(latent, corrections, torch.as_tensor(self.gaze_targets(), dtype=torch.float32))
        lead = None
        if cfg.character.constraints.aim_face or cfg.character.constraints.reach_ball:
            frame, lead = self._aim_racket()
        if self.body is not None:
            frame = self.body.step(frame, lead)
        self._fly(before, frame)
        self.balls.frame += 1
        self.episode_length_buf += 1
        launch = self.balls.frame >= self.next_launch
        if cfg.max_balls is not None:
            launch &= self.balls_launched < cfg.max_balls
        if launch.any():
            self._launch(launch)
        reward, terms = self._reward(frame)
        terminated = torch.as_tensor(self._fallen(frame) & self.cfg.terminate_on_fall)
        truncated = (self.episode_length_buf >= cfg.episode_frames) & ~terminated
        if self._recording is not None:
            self._record_frame(frame)
        info = {"terms": terms}
        done = (terminated | truncated).numpy()
        if done.any():
            self._reset(done)
        self.sim_seconds += time.perf_counter() - t0
        return self.observe(), reward, terminated, truncated, info

    def gaze_targets(self) -> np.ndarray:
        """(N, 3) what each player's eyes follow in the step about to be played: its ball while in
        play (NaN: nothing, the head is left as the MVAE has it)."""
        return np.where(self.balls.in_play[:, None], self.balls.pos, np.nan)

    def _aim_racket(self) -> tuple[CharacterFrame, Lead | None]:
        """The character's frame with the racket reach (`reach.reach_balls`) and the face aim
        (`face.aim_faces`) applied, as the constraints ask, and in the physics world the lead its
        step takes. Both aim the racket that plays: the character's in the kinematic world; in the
        physics world the simulated racket a trial step toward each moved target gives, the arm's
        PD targets leading the move (`FaceAim.lead`: the body follows its target late, so a move
        of the target alone reaches the simulated racket only in part)."""
        constraints = self.cfg.character.constraints
        before = self.character.previous if self.body is None else self.body.frame
        aim = FaceAim() if self.body is None else PHYSICS_FACE_AIM
        near = None if self.body is None else within_reach(self.balls, before.racket_centre.double().numpy(), aim.frames)
        lead = None if self.body is None else Lead(self.character.stepped, aim.lead)
        dt = 1.0 / (self.fps * self.substeps)

        def heads(turn: np.ndarray, shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            after = self.character.turn_stepped_racket(torch.as_tensor(turn, dtype=torch.float32), torch.as_tensor(shift, dtype=torch.float32))
            centre, quat = (after.racket_centre, after.racket_quat) if self.body is None else self.body.trial_rackets(after, near, lead)
            return sweep_ahead(before.racket_centre, before.racket_quat, centre, quat, self.substeps, aim.frames)

        if constraints.reach_ball:
            held_turn = np.where((self.balls.state == INCOMING)[:, None], self.face_turn, 0.0) if constraints.aim_face else np.zeros_like(self.face_turn)
            self.ball_shift = reach_balls(self.balls, lambda shift: heads(held_turn, shift), dt, self.ball_shift, self.substeps, BallReach())
        if constraints.aim_face:
            self.face_turn = aim_faces(self.balls, lambda turn: heads(turn, self.ball_shift), dt, self.face_turn, aim)
        return self.character.frame, lead

    def _fly(self, before: CharacterFrame, after: CharacterFrame) -> None:
        """The ball's substeps against the racket head swept from `before` to `after`."""
        centres, quats = swept_heads(before.racket_centre, before.racket_quat, after.racket_centre, after.racket_quat, self.substeps)
        root_xy = after.root_pos[:, :2].double().numpy()
        hit_any = self.balls.fly_frame(centres, quats, 1.0 / (self.fps * self.substeps), root_xy, self._stroke(after))
        self.balls.estimate_returns(hit_any)

    def _stroke(self, frame: CharacterFrame) -> np.ndarray:
        stroke = stroke_side(frame, self.character.humanoid.handedness)
        return np.where(self.pick >= self.launcher_balls, "serve", stroke)

    def _fallen(self, frame: CharacterFrame) -> np.ndarray:
        root = frame.root_pos.numpy()
        bad = ~np.isfinite(root).all(1) | (root[:, 2] < 0.3) | (np.abs(root[:, 0]) > 10.0)
        return bad | (root[:, 1] > -0.5) | (root[:, 1] < -20.0)

    def _reward(self, frame: CharacterFrame) -> tuple[torch.Tensor, dict]:
        r = self.cfg.reward
        ball = torch.as_tensor(self.balls.pos, dtype=torch.float32)
        incoming = torch.as_tensor(self.balls.state == INCOMING)
        dist2 = ((frame.racket_centre - ball) ** 2).sum(-1)
        dphase = torch.remainder(frame.phase - math.pi + math.pi, 2 * math.pi) - math.pi
        r_contact = torch.exp(-r.racket_scale * dist2) * torch.exp(-r.phase_scale * dphase**2)
        approaching = incoming & torch.as_tensor(np.round(self.balls.age_s * self.fps) <= self.hit_frame[self.pick])
        reach2 = ((frame.racket_centre[:, :2] - torch.as_tensor(self.hit_xy[self.pick], dtype=torch.float32)) ** 2).sum(-1)
        r_position = torch.where(approaching, torch.exp(-r.position_scale * reach2), 0.0)
        r_racket = torch.where(incoming, (1.0 - r.position_weight) * r_contact + r.position_weight * r_position, 0.0)
        est = self.balls.estimated_bounce
        ok = self.balls.returned & np.isfinite(est[:, 0]) & (self.balls.estimated_topspin == self.target_topspin)
        err2 = np.nan_to_num(((est - self.target) ** 2).sum(1), nan=0.0)
        r_ball = torch.as_tensor(np.where(ok, np.exp(-r.bounce_scale * err2), 0.0), dtype=torch.float32)
        if self.cfg.stage == 1:
            reward = r_racket
        else:
            reward = (1.0 - r.ball_weight) * r_racket + r.ball_weight * r_ball
        hit_rate = torch.as_tensor(self.balls.returned, dtype=torch.float32)
        return reward, {"racket_reward": r_racket, "contact_reward": torch.where(incoming, r_contact, 0.0), "position_reward": r_position,
                        "ball_reward": r_ball, "ball_returned": hit_rate}

    # -- observation ------------------------------------------------------------------------------

    def observe(self) -> torch.Tensor:
        cfg = self.cfg
        frames = np.round(self.balls.age_s * self.fps).astype(int)[:, None] + cfg.forecast_stride * np.arange(cfg.forecast_frames)
        forecast = self.pool_track[self.pick[:, None], np.minimum(frames, self.pool_track.shape[1] - 1)]
        return build_observation(self.player_frame, self.prev_racket, self.fps, forecast, self.balls.state == INCOMING,
                                 self.balls.vel, self.target, self.target_topspin)

    # -- recording --------------------------------------------------------------------------------

    def start_recording(self) -> None:
        """Keep every frame of every environment from now on (for evaluation and renders)."""
        self._recording = {"root": [], "rot": [], "phase": [], "ball": []}

    def _record_frame(self, frame: CharacterFrame) -> None:
        rec = self._recording
        rec["root"].append(frame.root_pos.numpy().copy())
        rec["rot"].append(frame.rotations.numpy().copy())
        rec["phase"].append(frame.phase.numpy().copy())
        rec["ball"].append(np.where(self.balls.in_play[:, None], self.balls.pos, np.nan))

    def recorded(self, env: int, shots: ShotTable, name: str) -> MatchRecord:
        """Environment `env`'s recorded frames as a one-player MatchRecord."""
        rec = self._recording
        if rec is None or not rec["root"]:
            raise UserError("nothing was recorded")
        h = self.character.humanoid
        player = PlayerInfo(name=name, side=-1, handedness=h.handedness, backhand=h.backhand, grip=h.grip, shape=h.shape)
        return MatchRecord(
            fps=self.fps, players=[player], root_pos=np.stack(rec["root"])[:, env][None], rotations=np.stack(rec["rot"])[:, env][None],
            phase=np.stack(rec["phase"])[:, env][None], ball_pos=np.stack(rec["ball"])[:, env], shots=shots,
            kind="session", surface=self.cfg.surface,
        )


def stroke_side(frame: CharacterFrame, handedness: str) -> np.ndarray:
    """(N,) "forehand" where the racket is on the dominant side of the body's heading, else
    "backhand" (any frame: the test is within each player's own)."""
    n = frame.root_pos.shape[0]
    forward = quat_apply(frame.rotations[:, 0], torch.tensor([0.0, 1.0, 0.0]).expand(n, 3))
    right = torch.stack([forward[:, 1], -forward[:, 0]], dim=1)
    lateral = ((frame.racket_centre[:, :2] - frame.root_pos[:, :2]) * right).sum(-1).numpy()
    dominant = 1.0 if handedness == "right" else -1.0
    return np.where(lateral * dominant >= 0.0, "forehand", "backhand")


def launch_tracks(pool, flight, fps: float, seconds: float, substeps: int) -> np.ndarray:
    """(P, F, 3) positions of every pool ball at the control frames after its launch, flown with
    the environment's own flight and substeps: an incoming ball's forecast is then a lookup
    (exact until the racket touches it), not a flight per step."""
    frames = int(math.ceil(seconds * fps)) + 1
    out = np.empty((len(pool.pos), frames, 3))
    pos, vel, spin = pool.pos.copy(), pool.vel.copy(), pool.spin.copy()
    out[:, 0] = pos
    for f in range(1, frames):
        for _ in range(substeps):
            pos, vel, spin, _ = flight.step(pos, vel, spin, 1.0 / (fps * substeps))
        out[:, f] = pos
    return out


def hitting_points(tracks: np.ndarray, bounce_frame: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Per pool ball: the first control frame after its bounce at which it is at least `height`
    up (or its highest point after the bounce), and where it is then (xy)."""
    frames = np.arange(tracks.shape[1])
    after = frames[None] > bounce_frame[:, None]
    high = after & (tracks[..., 2] >= height)
    first = np.where(high.any(1), high.argmax(1), np.where(after, tracks[..., 2], -np.inf).argmax(1))
    return first, tracks[np.arange(len(tracks)), first, :2]


def build_observation(frame: CharacterFrame, prev_racket: torch.Tensor, fps: float, forecast: np.ndarray, incoming: np.ndarray,
                      ball_vel: np.ndarray, target: np.ndarray, target_topspin: np.ndarray) -> torch.Tensor:
    """The high-level observation of N players, each in its own frame (see the module docstring)."""
    n = frame.root_pos.shape[0]
    racket = frame.racket_centre
    flag = torch.as_tensor(incoming, dtype=torch.float32)[:, None]
    ahead = (torch.as_tensor(forecast, dtype=torch.float32) - racket[:, None]).reshape(n, -1) * flag
    normal = quat_apply(frame.racket_quat, torch.tensor([0.0, 0.0, 1.0]).expand(n, 3))
    return torch.cat([
        frame.features,
        torch.stack([torch.sin(frame.phase), torch.cos(frame.phase)], 1),
        racket - frame.root_pos, (racket - prev_racket) * fps, normal,
        ahead, flag, torch.as_tensor(ball_vel, dtype=torch.float32) * flag,
        torch.as_tensor(target, dtype=torch.float32) - frame.root_pos[:, :2],
        torch.as_tensor(target_topspin, dtype=torch.float32)[:, None],
    ], dim=1)
