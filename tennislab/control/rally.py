"""Two-player rallies (paper 9.3): two trained controllers on both sides of the net.

Each player lives in its own frame, the near half facing +y, where its controller was trained;
the far player's frame is the court turned half a turn about z (`to_player` / `to_court`).
R rallies run batched. A rally starts with a ball from the launcher to the near player; every
return is handed to the other player at once, with a new target in that player's opponent's
court. A rally ends when the receiver misses, when a return bounces outside the receiver's
singles court (or never crosses the net), or after `max_shots` returns.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import torch
from tqdm import tqdm

from tennislab.control.balls import IDLE, INCOMING, BallRound, swept_heads
from tennislab.control.character import CharacterFrame, KinematicCharacter
from tennislab.control.env import build_observation, stroke_side
from tennislab.control.face import PHYSICS_FACE_AIM, FaceAim, aim_faces, sweep_ahead, within_reach
from tennislab.control.physics import DEFAULT_TRACKER, Lead, SimulatedBody, require_tracker
from tennislab.control.plan import PlanConfig, PlanTally, SwingPlanner
from tennislab.control.policy import Controller
from tennislab.control.reach import BallReach, reach_balls
from tennislab.control.search import Launches, PlayState
from tennislab.court.geometry import in_singles
from tennislab.errors import UserError
from tennislab.eval.record import MatchRecord, PlayerInfo, ShotTable
from tennislab.kinematics.rotations import quat_multiply
from tennislab.physics.forecast import RollingForecast
from tennislab.physics.launcher import LAUNCHERS, Launch, sample_launches
from tennislab.sim.world import ball_flight

HALF_TURN = np.array([-1.0, -1.0, 1.0])
"""the far player's frame: x and y flipped (a half turn about z); its own inverse"""
HALF_TURN_QUAT = torch.tensor([0.0, 0.0, 0.0, 1.0])


def to_player(vectors: np.ndarray, side: np.ndarray | int) -> np.ndarray:
    """Court-frame vectors (..., 3) (positions, velocities, spins alike) into the frame of the
    player on `side` (-1 near: unchanged, +1 far: turned half a turn); the map is its own inverse."""
    side = np.asarray(side)
    return np.where((side > 0)[..., None], vectors * HALF_TURN, vectors) if side.ndim else (vectors * HALF_TURN if side > 0 else vectors)


to_court = to_player


@dataclasses.dataclass
class RallyConfig:
    rallies: int = 32
    """rallies played at once (one court each)"""
    points: int = 1
    """rallies played one after another on each court: when one ends and its ball is out of
    play, the ball machine feeds the next (rally index = court * points + point)"""
    max_shots: int = 40
    """a rally still going after this many returns is stopped (counted as unfinished)"""
    max_seconds: float = 60.0
    physics_hz: int = 120
    """ball substep rate: the racket test is swept (continuous) at any rate, and 120 Hz RK4 flies a
    groundstroke within 1e-9 m of 1 kHz (tennislab.sim.world.ball_flight)"""
    first_launch_s: float = 0.5
    surface: str = "hard"
    seed: int = 0
    world: Literal["kinematic", "physics"] = "kinematic"
    """kinematic: each player is its target pose; physics: the low-level tracker follows each
    player's target in MuJoCo and the simulated bodies play (as `tennislab eval --world physics`)"""
    tracker: Path = DEFAULT_TRACKER
    """the low-level policy of the physics world"""
    fall_distance_m: float = 0.5
    """physics world: a simulated player whose joints are on average farther than this from its
    target pose has fallen, and gets up on its target (counted in the summary's `falls`)"""
    plan: PlanConfig = dataclasses.field(default_factory=PlanConfig)
    """play-time swing planning (beyond the paper, `tennislab.control.plan`): each receiver replays
    the ball handed to it `plan.branches` times before it plays it, in the rally's world (in the
    physics world from its simulated body's state)"""

    def __post_init__(self) -> None:
        if self.world not in ("kinematic", "physics"):
            raise UserError(f"world must be 'kinematic' or 'physics', got {self.world!r}")
        if self.world == "physics":
            require_tracker(self.tracker)
        if self.rallies < 1 or self.points < 1 or self.max_shots < 1 or self.max_seconds <= 0:
            raise UserError("rallies, points, max_shots and max_seconds must be positive")
        if self.physics_hz % 30:
            raise UserError(f"physics_hz must be a multiple of 30, got {self.physics_hz}")
        if self.fall_distance_m <= 0:
            raise UserError(f"fall_distance_m must be positive, got {self.fall_distance_m}")


class Rally:
    """R rallies between `near` and `far` controllers."""

    def __init__(self, near: Controller, far: Controller, cfg: RallyConfig = RallyConfig()) -> None:
        if abs(near.embedding.fps - far.embedding.fps) > 1e-6:
            raise UserError("the two controllers run at different frame rates")
        self.cfg, self.controllers = cfg, (near, far)
        self.fps = near.embedding.fps
        r = cfg.rallies
        self.rng = np.random.default_rng(cfg.seed)
        gen = torch.Generator().manual_seed(cfg.seed)
        self.players = []
        for c, side in zip(self.controllers, (-1, 1)):
            ch = KinematicCharacter(c.embedding, r, c.task.character)
            start = c.embedding.start_poses[torch.randint(len(c.embedding.start_poses), (r,), generator=gen)].clone()
            ch.reset(torch.arange(r), start)
            self.players.append(ch)
        self.bodies = ([SimulatedBody(ch, Path(cfg.tracker), fall_distance_m=cfg.fall_distance_m) for ch in self.players]
                       if cfg.world == "physics" else [])
        self.played: list[CharacterFrame] = [b.frame for b in self.bodies] or [p.frame for p in self.players]
        """what each player plays: its simulated body's frame in the physics world, else its character's"""
        self.substeps = cfg.physics_hz // round(self.fps)
        self.flight = ball_flight(cfg.surface, cfg.physics_hz)
        self.balls = BallRound(r, self.flight, self.players[0].humanoid.racket.contact_head(self.flight.params), near.task.rules)
        task = near.task
        self.stride, self.frames = task.forecast_stride, task.forecast_frames
        self.forecast = RollingForecast(dataclasses.replace(self.flight, substep_hz=120.0), r, frames=(self.frames - 1) * self.stride + 1, rate_hz=self.fps)
        self.feed = sample_launches(r * cfg.points, self.rng, dataclasses.replace(LAUNCHERS["paper"], physics_dt=1.0 / cfg.physics_hz, toward=-1),
                                  self.flight)
        self.point = np.full(r, -1)
        """the point each court is playing (-1: before the first feed)"""
        self.receiver = np.zeros(r, int)
        self.target_own = np.zeros((2, r, 2))
        """each player's current target, in its own frame"""
        self.topspin = np.ones((2, r), bool)
        self.shots_played = np.zeros(r, int)
        self.over = np.zeros(r, bool)
        self.frame = 0
        self.prev_racket = [f.racket_centre.clone() for f in self.played]
        self.aiming = np.array([c.task.character.constraints.aim_face for c in self.controllers])
        """which players (near, far) play with the face aim"""
        self.reaching = np.array([c.task.character.constraints.reach_ball for c in self.controllers])
        """which players (near, far) play with the racket reach"""
        self.face_turn = np.zeros((r, 3))
        """the face aim's racket turn of each court's receiver on the last frame"""
        self.ball_shift = np.zeros((r, 3))
        """the racket reach's head shift of each court's receiver on the last frame (court frame)"""
        self.history: dict[str, list] = {"root": [], "rot": [], "phase": [], "ball": []}
        self.handed = np.zeros(r, bool)
        """courts whose ball was fed or handed to its receiver in this step"""
        self.planners = ([SwingPlanner(c, dataclasses.replace(c.task, num_envs=r, world=cfg.world, tracker=str(cfg.tracker),
                                                          physics_hz=cfg.physics_hz, surface=cfg.surface,
                                                          fall_distance_m=cfg.fall_distance_m),
                                       dataclasses.replace(cfg.plan, seed=cfg.plan.seed + i), PlanTally())
                          for i, c in enumerate(self.controllers)] if cfg.plan.on else [])
        """each player's swing planner (`RallyConfig.plan`), playing in its place"""

    # -- targets and frames -----------------------------------------------------------------------

    def _draw_targets(self, player: int, mask: np.ndarray) -> None:
        task = self.controllers[player].task
        k = int(mask.sum())
        self.target_own[player, mask] = np.stack([self.rng.uniform(*task.target_x, k), self.rng.uniform(*task.target_y, k)], 1)
        self.topspin[player, mask] = self.rng.random(k) < task.topspin_target_fraction

    def _court_frame(self, player: int, centre: torch.Tensor, quat: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """Racket head centres and quaternions of `player` (in its own frame) in the court frame (float64)."""
        centre = centre.double().numpy()
        quat = quat.double()
        if player == 1:
            centre = centre * HALF_TURN
            quat = quat_multiply(HALF_TURN_QUAT.double().expand_as(quat), quat)
        return centre, quat.numpy()

    # -- one step ---------------------------------------------------------------------------------

    def step(self) -> None:
        cfg = self.cfg
        before = list(self.played)
        in_play = self.balls.in_play
        forecast = self.forecast.positions[:, :: self.stride]
        states = []
        for i, (player, controller) in enumerate(zip(self.players, self.controllers)):
            side = -1 if i == 0 else 1
            incoming = (self.balls.state == INCOMING) & (self.receiver == i) & ~self.over
            obs = build_observation(self.played[i], self.prev_racket[i], self.fps, to_player(forecast, side), incoming,
                                    to_player(self.balls.vel, side), self.target_own[i], self.topspin[i])
            gaze = np.where(in_play[:, None], to_player(self.balls.pos, side), np.nan)
            if self.planners:
                states.append(PlayState.of(player, obs, self._own_aims(i), gaze, self.bodies[i] if self.bodies else None))
            actions = (self.planners[i] if self.planners else controller).act(obs)
            latent, corrections = actions[:, : controller.embedding.latent_dim], actions[:, controller.embedding.latent_dim :]
            self.prev_racket[i] = self.played[i].racket_centre.clone()
            player.step(latent, corrections, torch.as_tensor(gaze, dtype=torch.float32))
        leads = self._aim_rackets() if (self.aiming | self.reaching).any() else [None] * len(self.players)
        for i, player in enumerate(self.players):
            self.played[i] = self.bodies[i].step(player.frame, leads[i]) if self.bodies else player.frame
        self.handed[:] = False
        self.forecast.advance()  # the frame's flight; the balls hit or fed in it are forecast afresh after it
        self._fly(before)
        self.frame += 1
        self.balls.frame += 1
        first = self.frame == round(cfg.first_launch_s * self.fps)
        next_point = self.over & (self.balls.state == IDLE) & (self.point + 1 < cfg.points)
        if first or next_point.any():
            self._launch_feed(np.ones(cfg.rallies, bool) if first else next_point)
        self._judge()
        if self.planners:
            self._plan(states)
        self._record()

    def _own_aims(self, player: int) -> np.ndarray:
        """(R, 2, 3) the face aim's turn and the racket reach's shift `player` plays with now, in
        its own frame (zero on the courts where it does not receive)."""
        mine = (self.receiver == player)[:, None, None]
        return np.where(mine, np.stack([self.face_turn, to_player(self.ball_shift, 1 if player == 1 else -1)], 1), 0.0)

    def _plan(self, states: list[PlayState]) -> None:
        """Each planner drops the offsets of the balls it no longer receives and plans those just
        handed to it that will bounce in its court (the others end the rally where they bounce),
        from its state before this step, batched over the courts."""
        incoming = (self.balls.state == INCOMING) & ~self.over
        for i, (planner, state) in enumerate(zip(self.planners, states)):
            mine = incoming & (self.receiver == i)
            planner.release(~mine)
            courts = np.flatnonzero(self.handed & mine)
            if not len(courts):
                continue
            side = -1 if i == 0 else 1
            ball = Launch.in_flight(*(to_player(a[courts], side) for a in (self.balls.pos, self.balls.vel, self.balls.spin)), self.flight)
            rows = np.flatnonzero(in_singles(np.nan_to_num(ball.bounce_pos[:, :2], nan=np.inf), -1))  # no bounce: NaN, never in
            planner.plan(courts[rows], Launches(state.take(courts[rows]), ball.take(rows), self.target_own[i, courts[rows]],
                                                self.topspin[i, courts[rows]]))

    def _aim_rackets(self) -> list[Lead | None]:
        """The racket reach (`reach.reach_balls`) and the face aim (`face.aim_faces`) of the
        receivers whose controllers play with them, on the rackets that play: the characters' in
        the kinematic world, in the physics world the simulated rackets of trial steps toward the
        moved targets, the arms' PD targets leading the moves (as `TennisEnv._aim_racket`).
        Returns each player's lead for its step."""
        aiming, reaching = self.aiming[self.receiver], self.reaching[self.receiver]
        befores = [b.frame for b in self.bodies] or [p.previous for p in self.players]
        aim = PHYSICS_FACE_AIM if self.bodies else FaceAim()
        # the bodies the physics world's trial steps are run for
        near = [(aiming | reaching) & (self.receiver == i) & within_reach(self.balls, self._court_frame(i, f.racket_centre, f.racket_quat)[0], aim.frames)
                for i, f in enumerate(befores)] if self.bodies else []
        leads = [Lead(p.stepped, aim.lead) if self.bodies else None for p in self.players]
        dt = 1.0 / (self.fps * self.substeps)

        def heads(turn: np.ndarray, shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            swept = []
            for i, (player, before) in enumerate(zip(self.players, befores)):
                mine = (self.receiver == i)[:, None]
                own_shift = to_player(shift, 1 if i == 1 else -1)  # court frame -> the player's own
                after = player.turn_stepped_racket(torch.as_tensor(np.where(mine & aiming[:, None], turn, 0.0), dtype=torch.float32),
                                                   torch.as_tensor(np.where(mine & reaching[:, None], own_shift, 0.0), dtype=torch.float32))
                centre, quat = self.bodies[i].trial_rackets(after, near[i], leads[i]) if self.bodies else (after.racket_centre, after.racket_quat)
                swept.append(sweep_ahead(*self._court_frame(i, before.racket_centre, before.racket_quat),
                                         *self._court_frame(i, centre, quat), self.substeps, aim.frames))
            far = (self.receiver == 1)[None, :, None]
            return np.where(far, swept[1][0], swept[0][0]), np.where(far, swept[1][1], swept[0][1])

        if reaching.any():
            held_turn = np.where(((self.balls.state == INCOMING) & aiming)[:, None], self.face_turn, 0.0)
            self.ball_shift = reach_balls(self.balls, lambda shift: heads(held_turn, shift), dt, self.ball_shift, self.substeps, BallReach())
        if aiming.any():
            self.face_turn = aim_faces(self.balls, lambda turn: heads(turn, self.ball_shift), dt, self.face_turn, aim)
        return leads

    def _launch_feed(self, mask: np.ndarray) -> None:
        """The ball machine starts the next point on the courts of `mask`, to the near player."""
        self.point[mask] += 1
        self.over[mask] = False
        self.shots_played[mask] = 0
        self.receiver[mask] = 0
        self.balls.side[mask] = -1
        self._draw_targets(0, mask)
        rally = np.nonzero(mask)[0] * self.cfg.points + self.point[mask]
        root = self.played[0].root_pos[torch.as_tensor(np.nonzero(mask)[0]), :2].double().numpy()
        self.balls.launch(mask, self.feed.pos[rally], self.feed.vel[rally], self.feed.spin[rally], self.target_own[0, mask],
                          self.topspin[0, mask], root, rally, hitter=0)
        self.handed |= mask
        self.forecast.reset(mask, self.balls.pos[mask], self.balls.vel[mask], self.balls.spin[mask])

    def _fly(self, before: list[CharacterFrame]) -> None:
        heads = [swept_heads(*self._court_frame(i, before[i].racket_centre, before[i].racket_quat),
                             *self._court_frame(i, frame.racket_centre, frame.racket_quat), self.substeps)
                 for i, frame in enumerate(self.played)]
        far = (self.receiver == 1)[:, None]
        centres = np.where(far, heads[1][0], heads[0][0])
        quats = np.where(far, heads[1][1], heads[0][1])
        roots = [to_court(f.root_pos.double().numpy(), side) for f, side in zip(self.played, (-1, 1))]
        root_xy = np.where(far, roots[1], roots[0])[:, :2]
        strokes = [stroke_side(f, p.humanoid.handedness) for f, p in zip(self.played, self.players)]
        stroke = np.where(far[:, 0], strokes[1], strokes[0])
        hit_any = self.balls.fly_frame(centres, quats, 1.0 / (self.fps * self.substeps), root_xy, stroke)
        hit_any &= ~self.over
        if hit_any.any():
            self._handoff(hit_any)

    def _handoff(self, mask: np.ndarray) -> None:
        """Returns of `mask` go to the other player, with that player's new target."""
        self.shots_played[mask] += 1
        new = 1 - self.receiver
        for player in (0, 1):
            rows = mask & (new == player)
            if rows.any():
                self._draw_targets(player, rows)
        target_court = np.where((new == 1)[:, None], self.target_own[1] * HALF_TURN[:2], self.target_own[0])
        topspin = np.where(new == 1, self.topspin[1], self.topspin[0])
        roots = [to_court(f.root_pos.double().numpy(), side) for f, side in zip(self.played, (-1, 1))]
        root_xy = np.where((new == 1)[:, None], roots[1], roots[0])[:, :2]
        self.balls.handoff(mask, target_court[mask], topspin[mask], root_xy[mask], new[mask])
        self.receiver[mask] = new[mask]
        self.handed |= mask
        self.face_turn[mask] = 0.0  # the turn was the hitter's
        self.ball_shift[mask] = 0.0
        self.forecast.reset(mask, self.balls.pos[mask], self.balls.vel[mask], self.balls.spin[mask])

    def _judge(self) -> None:
        """End rallies: a miss, a return bouncing outside the receiver's court, or enough shots."""
        s = self.balls.shots
        side = np.where(self.receiver == 1, 1, -1)
        bounced = ~np.isnan(s["incoming_bounce"][:, 0])
        out = bounced & ~in_singles(np.nan_to_num(s["incoming_bounce"]), side) & (self.shots_played > 0)
        missed = (self.balls.state != INCOMING) & (s["launch_frame"] >= 0) & ~s["hit"]
        self.over |= out | missed | (self.shots_played >= self.cfg.max_shots)

    def _record(self) -> None:
        h = self.history
        roots, rots = [], []
        for f, side in zip(self.played, (-1, 1)):
            roots.append(to_court(f.root_pos.numpy(), side))
            rot = f.rotations.numpy().copy()
            if side > 0:
                rot[:, 0] = quat_multiply(HALF_TURN_QUAT.expand(len(rot), 4), f.rotations[:, 0]).numpy()
            rots.append(rot)
        h["root"].append(np.stack(roots))
        h["rot"].append(np.stack(rots))
        h["phase"].append(np.stack([f.phase.numpy() for f in self.played]))
        h["ball"].append(np.where(self.balls.in_play[:, None], self.balls.pos, np.nan))

    # -- whole rallies ----------------------------------------------------------------------------

    def play(self, progress: bool = True) -> ShotTable:
        """Run until every rally is over (plus a second for the last ball) or max_seconds."""
        limit = int(self.cfg.max_seconds * self.fps)
        settle: Optional[int] = None
        bar = tqdm(total=limit, desc="rally", unit="frame", disable=not progress, dynamic_ncols=True)
        while self.frame < limit:
            self.step()
            bar.update(1)
            if settle is None and self.over.all() and (self.point + 1 >= self.cfg.points).all():
                settle = self.frame + int(self.fps)
            if settle is not None and self.frame >= settle:
                break
        bar.close()
        self.balls.finish(np.ones(self.cfg.rallies, bool))
        return self.balls.take_finished()

    def record(self, court: int, shots: ShotTable) -> MatchRecord:
        """Court `court` (its `points` rallies, one after another) as a two-player MatchRecord."""
        h = self.history
        infos = []
        for c, p, side in zip(self.controllers, self.players, (-1, 1)):
            hc = p.humanoid
            infos.append(PlayerInfo(name=c.style, side=side, handedness=hc.handedness, backhand=hc.backhand, grip=hc.grip, shape=hc.shape))
        return MatchRecord(
            fps=self.fps, players=infos, root_pos=np.stack(h["root"], 1)[:, :, court], rotations=np.stack(h["rot"], 1)[:, :, court],
            phase=np.stack(h["phase"], 1)[:, :, court], ball_pos=np.stack(h["ball"])[:, court],
            shots=shots.select(shots["session"] // self.cfg.points == court), kind="rally", surface=self.cfg.surface,
            meta={"near": str(self.controllers[0].path), "far": str(self.controllers[1].path)},
        )
