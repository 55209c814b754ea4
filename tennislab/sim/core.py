"""N independent MuJoCo worlds stepped together at the policy rate, with our own ball in the loop.

Design (measured in `tennislab bench sim`, see docs/BENCHMARKS.md):
- One `mujoco.rollout.Rollout` call per control step runs every world through all its physics
  substeps on a persistent thread pool; Python touches the batch only between control steps.
- The ball is not a MuJoCo body (our drag/Magnus model, see tennislab.physics). It is flown after the
  rollout, one batched numpy step per physics substep, against the racket poses the rollout
  recorded through framepos/framequat sensors.
- mj_step evaluates sensors *before* integrating, so the sensors of substep j give the racket pose
  at the start of that substep. The ball and its racket test therefore run exactly one physics step
  behind the bodies: after a control step the bodies are at time t and the ball at t - dt. This
  costs nothing (no extra kinematics pass) and keeps every swept test between two exact poses.
- A hit found in the interval ending at substep j puts the reaction impulse on the racket body as
  xfrc_applied during substep j, the very next physics step. Worlds with a hit (rare: one per shot)
  are rolled out again from the start of the control step with that wrench; their earlier
  substeps come out bit-identical, so only the physics after the contact changes.
- A world that goes unstable (non-finite state, MuJoCo's own bad-acceleration reset, huge
  velocity or acceleration) is put back to its last reset state, its ball taken out of play,
  and counted; the batch goes on.
- Rollout starts every control step with a zero qacc_warmstart (it cannot return one): results
  equal a sequential mj_step loop that clears qacc_warmstart at each control step.

The public surface is the small `SimBackend` protocol (reset / step / get_state) so that a GPU
backend (MuJoCo Warp) can stand behind the same calls later.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from typing import Protocol, Sequence

import mujoco
import mujoco.rollout
import numpy as np

from tennislab.errors import UserError
from tennislab.physics.racket import RacketHead, swept_racket_hit
from tennislab.physics.world import BOUNCE, NET, BallFlight

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
_CTRL = mujoco.mjtState.mjSTATE_CTRL.value
_CTRL_XFRC = _CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED.value


@dataclasses.dataclass
class SimConfig:
    num_worlds: int = 64
    """independent worlds stepped together"""
    physics_hz: int = 120
    """physics rate: 120 for low-level training, 360 where racket-ball contact matters"""
    control_hz: int = 30
    """policy rate; physics_hz must be a whole multiple of it"""
    nthread: int | None = None
    """rollout threads; None = all CPU cores"""
    max_speed: float = 200.0
    """a world whose |qvel| exceeds this (rad/s or m/s) counts as unstable"""
    max_acceleration: float = 5.0e4
    """a world whose |dqvel/dt| exceeds this in any substep counts as unstable"""

    def __post_init__(self) -> None:
        if self.num_worlds < 1:
            raise UserError(f"num_worlds must be at least 1, got {self.num_worlds}")
        if self.control_hz < 1 or self.physics_hz < self.control_hz or self.physics_hz % self.control_hz:
            raise UserError(
                f"physics_hz ({self.physics_hz}) must be a positive whole multiple of control_hz ({self.control_hz})"
            )
        if self.nthread is not None and self.nthread < 1:
            raise UserError(f"nthread must be at least 1, got {self.nthread}")

    @property
    def substeps(self) -> int:
        return self.physics_hz // self.control_hz

    @property
    def dt(self) -> float:
        return 1.0 / self.physics_hz

    @property
    def threads(self) -> int:
        return self.nthread or os.cpu_count() or 1


@dataclasses.dataclass
class SimState:
    """Everything a policy observes, one row per world (copies, safe to keep)."""

    time: np.ndarray  # (N,)
    qpos: np.ndarray  # (N, nq)
    qvel: np.ndarray  # (N, nv)
    act: np.ndarray  # (N, na)
    ball_pos: np.ndarray  # (N, 3), at time - dt (see module docstring)
    ball_vel: np.ndarray  # (N, 3)
    ball_spin: np.ndarray  # (N, 3) angular velocity, rad/s
    ball_in_play: np.ndarray  # (N,) bool
    racket_pos: np.ndarray  # (N, R, 3) racket head centres at the ball's time
    racket_quat: np.ndarray  # (N, R, 4) wxyz

    def rows(self, worlds: np.ndarray) -> "SimState":
        """The state of `worlds` alone (copies)."""
        return SimState(**{f.name: getattr(self, f.name)[worlds].copy() for f in dataclasses.fields(self)})


@dataclasses.dataclass
class StepInfo:
    """What happened during one control step, per world."""

    unstable: np.ndarray  # (N,) bool: the world was reset by the guard
    racket_hit: np.ndarray  # (N, R) bool: racket r hit the ball during this control step
    bounced: np.ndarray  # (N,) bool: the ball touched the ground
    hit_net: np.ndarray  # (N,) bool: the ball touched the net


class SimBackend(Protocol):
    """The narrow interface every simulation backend offers (CPU rollout now, MuJoCo Warp later)."""

    num_worlds: int

    def reset(self, mask: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None: ...

    def step(self, ctrl: np.ndarray) -> StepInfo: ...

    def get_state(self) -> SimState: ...

    def launch_ball(self, mask: np.ndarray, pos: np.ndarray, vel: np.ndarray, spin: np.ndarray) -> None: ...

    def stop_ball(self, mask: np.ndarray) -> None: ...


@dataclasses.dataclass(frozen=True)
class RacketSite:
    """A racket in the loop: its head site (z axis = face normal, origin = head centre) and head."""

    site: str
    head: RacketHead = RacketHead()


@dataclasses.dataclass(frozen=True)
class RacketProbe:
    """Where one racket's head pose and body COM sit in sensordata, and which body takes the reaction."""

    pos_adr: int
    quat_adr: int
    com_adr: int
    body_id: int
    head: RacketHead

    @staticmethod
    def sensor_names(site_name: str) -> tuple[str, str, str]:
        return f"{site_name}__pos", f"{site_name}__quat", f"{site_name}__com"

    @classmethod
    def from_model(cls, model: mujoco.MjModel, racket: RacketSite) -> "RacketProbe":
        site_name = racket.site
        site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site_name)
        if site_id < 0:
            raise ValueError(f"model has no racket site {site_name!r}")
        adrs = []
        for name in cls.sensor_names(site_name):
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            if sid < 0:
                raise ValueError(f"model lacks sensor {name!r}: build it with add_racket_sensors")
            adrs.append(int(model.sensor_adr[sid]))
        return cls(*adrs, body_id=int(model.site_bodyid[site_id]), head=racket.head)


def add_racket_sensors(spec: mujoco.MjSpec, site_name: str) -> None:
    """Add the sensors the ball loop reads: head centre, head orientation, and the COM of its body."""
    site = spec.site(site_name)
    if site is None:
        raise ValueError(f"spec has no site {site_name!r}")
    pos_name, quat_name, com_name = RacketProbe.sensor_names(site_name)
    obj_site = mujoco.mjtObj.mjOBJ_SITE
    spec.add_sensor(name=pos_name, type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=obj_site, objname=site_name)
    spec.add_sensor(name=quat_name, type=mujoco.mjtSensor.mjSENS_FRAMEQUAT, objtype=obj_site, objname=site_name)
    # objtype BODY (not XBODY) makes framepos report the body's centre of mass, where xfrc_applied acts.
    spec.add_sensor(
        name=com_name, type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_BODY, objname=site.parent.name
    )


class _StateLayout:
    """Column slices of mjSTATE_FULLPHYSICS vectors."""

    def __init__(self, model: mujoco.MjModel) -> None:
        def part(bit: mujoco.mjtState) -> slice:
            start = mujoco.mj_stateSize(model, _FULL & (bit.value - 1))
            return slice(start, start + mujoco.mj_stateSize(model, bit.value))

        self.size = mujoco.mj_stateSize(model, _FULL)
        self.time = part(mujoco.mjtState.mjSTATE_TIME).start
        self.qpos = part(mujoco.mjtState.mjSTATE_QPOS)
        self.qvel = part(mujoco.mjtState.mjSTATE_QVEL)
        self.act = part(mujoco.mjtState.mjSTATE_ACT)


class BatchedSim:
    """CPU backend: every world advanced one control step per `step` call by one threaded rollout."""

    def __init__(
        self,
        model: mujoco.MjModel,
        cfg: SimConfig,
        rackets: Sequence[RacketSite] = (),
        flight: BallFlight | None = None,
    ) -> None:
        """`rackets`: head sites carrying add_racket_sensors; `flight`: the ball's dynamics
        (stepped once per physics step), or None for a simulation without a ball."""
        self.cfg = cfg
        self.num_worlds = cfg.num_worlds
        self.model = copy.copy(model)
        self.model.opt.timestep = cfg.dt
        self.layout = _StateLayout(self.model)
        self.rackets = [RacketProbe.from_model(self.model, racket) for racket in rackets]
        self.flight = flight
        n, k = cfg.num_worlds, cfg.substeps
        self._pool = mujoco.rollout.Rollout(nthread=cfg.threads)
        self._models = [self.model] * n
        self._datas = [mujoco.MjData(self.model) for _ in range(cfg.threads)]
        self._control = np.zeros((n, k, self.model.nu))
        self._states = np.zeros((n, k, self.layout.size))
        self._sensors = np.zeros((n, k, self.model.nsensordata))
        data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, data)
        template = np.empty(self.layout.size)
        mujoco.mj_getState(self.model, data, template, _FULL)
        self._state = np.tile(template, (n, 1))
        self._reset_state = self._state.copy()
        self.unstable_total = 0
        self._init_ball_state(data)

    # -- the protocol ---------------------------------------------------------------------------

    def reset(self, mask: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Put the worlds in `mask` at (qpos, qvel), time 0, zero activations; others are untouched.

        qpos/qvel: one row per selected world, or a single row for all of them."""
        mask = self._check_mask(mask)
        count = int(mask.sum())
        qpos = self._rows(qpos, count, self.model.nq, "qpos")
        qvel = self._rows(qvel, count, self.model.nv, "qvel")
        fresh = np.zeros((count, self.layout.size))
        fresh[:, self.layout.qpos] = qpos
        fresh[:, self.layout.qvel] = qvel
        self._state[mask] = fresh
        self._reset_state[mask] = fresh
        self._forget_racket(mask)

    def step(self, ctrl: np.ndarray) -> StepInfo:
        """Hold `ctrl` (N, nu) for one control step of every world."""
        ctrl = np.asarray(ctrl, dtype=np.float64)
        if ctrl.shape != (self.num_worlds, self.model.nu):
            raise ValueError(f"ctrl must have shape {(self.num_worlds, self.model.nu)}, got {ctrl.shape}")
        self._control[:] = ctrl[:, None, :]
        self._pushes: list[tuple[np.ndarray, int, np.ndarray, np.ndarray]] = []
        self._rollout(slice(None), self._control, _CTRL)
        racket_hit, bounced, hit_net = self._fly_balls()
        unstable = self._unstable_worlds()
        self._state[:] = self._states[:, -1]
        if unstable.any():
            self._state[unstable] = self._reset_state[unstable]
            self._forget_racket(unstable)
            self._ball_in_play[unstable] = False
            racket_hit[unstable] = bounced[unstable] = hit_net[unstable] = False
            self.unstable_total += int(unstable.sum())
        return StepInfo(unstable=unstable, racket_hit=racket_hit, bounced=bounced, hit_net=hit_net)

    def get_state(self) -> SimState:
        lay = self.layout
        return SimState(
            time=self._state[:, lay.time].copy(),
            qpos=self._state[:, lay.qpos].copy(),
            qvel=self._state[:, lay.qvel].copy(),
            act=self._state[:, lay.act].copy(),
            ball_pos=self._ball_pos.copy(),
            ball_vel=self._ball_vel.copy(),
            ball_spin=self._ball_spin.copy(),
            ball_in_play=self._ball_in_play.copy(),
            racket_pos=self._racket_pos.copy(),
            racket_quat=self._racket_quat.copy(),
        )

    def close(self) -> None:
        self._pool.close()

    def __enter__(self) -> "BatchedSim":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- physics --------------------------------------------------------------------------------

    def _rollout(self, worlds, control: np.ndarray, control_spec: int) -> None:
        """Roll the selected worlds through one control step into self._states/_sensors."""
        if isinstance(worlds, slice):
            self._pool.rollout(
                self._models, self._datas, self._state, control, control_spec=control_spec,
                skip_checks=True, nstep=self.cfg.substeps, state=self._states, sensordata=self._sensors,
            )
            return
        self._states[worlds], self._sensors[worlds] = self._roll(worlds, control, control_spec)

    def _roll(self, worlds: np.ndarray, control: np.ndarray, control_spec: int) -> tuple[np.ndarray, np.ndarray]:
        """(states, sensors) of `worlds` rolled through one control step from their current state."""
        count = len(worlds)
        states = np.empty((count, self.cfg.substeps, self.layout.size))
        sensors = np.empty((count, self.cfg.substeps, self.model.nsensordata))
        self._pool.rollout(
            self._models[:count], self._datas, np.ascontiguousarray(self._state[worlds]), control,
            control_spec=control_spec, skip_checks=True, nstep=self.cfg.substeps, state=states, sensordata=sensors,
        )
        return states, sensors

    def trial(self, worlds: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
        """(len(worlds), nq) where the bodies of `worlds` would be after one control step holding
        `ctrl` (one row each), with nothing changed: a look ahead (the face aim of the physics world).
        The ball is not flown, so a racket hit's push is not in it."""
        worlds = np.asarray(worlds, dtype=int)
        if not len(worlds):
            return np.empty((0, self.model.nq))
        ctrl = self._rows(ctrl, len(worlds), self.model.nu, "ctrl")
        control = np.ascontiguousarray(np.broadcast_to(ctrl[:, None, :], (len(worlds), self.cfg.substeps, self.model.nu)))
        states, _ = self._roll(worlds, control, _CTRL)
        return states[:, -1, self.layout.qpos]

    def _push_rackets(
        self, worlds: np.ndarray, substep: int, racket: np.ndarray, impulse: np.ndarray, point: np.ndarray
    ) -> None:
        """Apply impulses (M, 3) at world points (M, 3) to racket `racket` (M,) of `worlds` (M,),
        as an xfrc_applied wrench held through physics step `substep`, then roll those worlds again.

        Their states before `substep` come out bit-identical; everything after feels the push."""
        k = self.cfg.substeps
        coms = np.stack([self._sensors[worlds, substep, p.com_adr : p.com_adr + 3] for p in self.rackets], axis=1)
        com = coms[np.arange(len(worlds)), racket]
        force = impulse / self.cfg.dt
        wrench = np.concatenate([force, np.cross(point - com, force)], axis=1)
        body = np.array([p.body_id for p in self.rackets])[racket]
        self._pushes.append((worlds, substep, body, wrench))
        again = np.unique(worlds)
        xfrc = np.zeros((len(again), k, self.model.nbody, 6))
        for pushed, step_index, bodies, wrenches in self._pushes:
            keep = np.isin(pushed, again)
            rows = np.searchsorted(again, pushed[keep])
            np.add.at(xfrc, (rows, step_index, bodies[keep]), wrenches[keep])
        control = np.concatenate([self._control[again], xfrc.reshape(len(again), k, -1)], axis=2)
        self._rollout(again, control, _CTRL_XFRC)

    def _unstable_worlds(self) -> np.ndarray:
        lay, cfg = self.layout, self.cfg
        end_time = self._state[:, lay.time] + cfg.substeps * cfg.dt
        qvel = self._states[:, :, lay.qvel]
        start_qvel = self._state[:, None, lay.qvel]
        with np.errstate(invalid="ignore", over="ignore"):
            speed = np.abs(qvel).max(axis=(1, 2), initial=0.0)
            jump = np.abs(np.diff(qvel, axis=1, prepend=start_qvel)).max(axis=(1, 2), initial=0.0)
            bad = ~np.isfinite(self._states).all(axis=(1, 2))
            # MuJoCo resets a world on a bad acceleration and rollout then repeats that state: time is off.
            bad |= np.abs(self._states[:, -1, lay.time] - end_time) > 0.5 * cfg.dt
            bad |= ~(speed <= cfg.max_speed)
            bad |= ~(jump <= cfg.max_acceleration * cfg.dt)
        return bad

    # -- ball -----------------------------------------------------------------------------------

    def _init_ball_state(self, data: mujoco.MjData) -> None:
        n = self.num_worlds
        self._ball_pos = np.zeros((n, 3))
        self._ball_vel = np.zeros((n, 3))
        self._ball_spin = np.zeros((n, 3))
        self._ball_in_play = np.zeros(n, dtype=bool)
        mujoco.mj_sensorPos(self.model, data)
        self._sensors[:, 0] = data.sensordata
        self._racket_pos, self._racket_quat = self._racket_pose(0)
        self._racket_known = np.zeros(n, dtype=bool)

    def _forget_racket(self, mask: np.ndarray) -> None:
        """After a reset the racket pose one step back is unknown: the next interval starts static."""
        self._racket_known[mask] = False

    def _fly_balls(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fly the balls in play through this control step's substeps, one physics step behind,
        testing every racket over every step."""
        n, k = self.num_worlds, self.cfg.substeps
        racket_hit = np.zeros((n, len(self.rackets)), dtype=bool)
        bounced = np.zeros(n, dtype=bool)
        hit_net = np.zeros(n, dtype=bool)
        # Worlds fresh from a reset have no pose one step back: start their first interval static.
        first_pos, first_quat = self._racket_pose(0)
        unknown = ~self._racket_known
        self._racket_pos[unknown] = first_pos[unknown]
        self._racket_quat[unknown] = first_quat[unknown]
        self._racket_known[:] = True
        play = np.flatnonzero(self._ball_in_play) if self.flight is not None else np.zeros(0, dtype=int)
        for j in range(k if len(play) else 0):
            pos, quat = self._racket_pose(j)
            start = (self._ball_pos[play], self._ball_vel[play], self._ball_spin[play])
            end_pos, end_vel, end_spin, events = self.flight.step(*start, self.cfg.dt)
            bounced[play[events.happened(BOUNCE, len(play))]] = True
            hit_net[play[events.happened(NET, len(play))]] = True
            hit_now = np.zeros(len(play), dtype=bool)
            for r in range(len(self.rackets)):
                end = (end_pos, end_vel, end_spin)
                hit = self._racket_test(j, r, play, start, end, pos[play, r], quat[play, r], skip=hit_now)
                racket_hit[play[hit], r] = True
                hit_now |= hit
            self._ball_pos[play], self._ball_vel[play], self._ball_spin[play] = end_pos, end_vel, end_spin
            # Read the poses after the tests: a hit rolls its world again from substep j + 1 on.
            self._racket_pos, self._racket_quat = self._racket_pose(j)
        if not len(play):
            self._racket_pos, self._racket_quat = self._racket_pose(k - 1)
        self._retire_resting_balls()
        return racket_hit, bounced, hit_net

    def _racket_test(self, substep, r, play, start, end, head_pos, head_quat, skip) -> np.ndarray:
        """Swept test of racket r against the balls in play (but those in `skip`, already hit this
        step) over one step; applies hits in place (to `end` and, through a re-roll, to the
        racket). Returns the (len(play),) hit mask."""
        probe = self.rackets[r]
        prev_pos, prev_quat = self._racket_pos[play, r], self._racket_quat[play, r]
        p0, v0, w0 = start
        p1, v1, w1 = end
        # Broad phase in numpy, so that a step with every ball far from its racket costs little.
        reach = probe.head.radius_m + probe.head.thickness_m + self.flight.params.radius_m + 0.05
        travel = np.linalg.norm(p1 - p0, axis=1) + np.linalg.norm(head_pos - prev_pos, axis=1)
        near = np.flatnonzero((np.linalg.norm(p0 - prev_pos, axis=1) <= reach + travel) & ~skip)
        hit = np.zeros(len(play), dtype=bool)
        if not len(near):
            return hit
        out = swept_racket_hit(
            p0[near], v0[near], p1[near], v1[near], w0[near], prev_pos[near], prev_quat[near],
            head_pos[near], head_quat[near], self.cfg.dt, probe.head, self.flight.params,
        )
        if not out.hit.any():
            return hit
        rows = near[out.hit]
        p1[rows], v1[rows], w1[rows] = out.pos[out.hit], out.vel[out.hit], out.spin[out.hit]
        hit[rows] = True
        self._push_rackets(play[rows], substep, np.full(len(rows), r), out.reaction[out.hit], out.contact_point[out.hit])
        return hit

    def _retire_resting_balls(self) -> None:
        """A ball that has come to rest on the ground is out of play (it would only cost time)."""
        if self.flight is None:
            return
        on_ground = self._ball_pos[:, 2] <= self.flight.params.radius_m + 1e-6
        still = np.abs(self._ball_vel[:, 2]) < self.flight.rest_speed
        self._ball_in_play &= ~(on_ground & still)

    def launch_ball(self, mask: np.ndarray, pos: np.ndarray, vel: np.ndarray, spin: np.ndarray) -> None:
        """Put a ball in play in the worlds of `mask` (one row each, or one row for all).

        The ball's clock runs one physics step behind the bodies (module docstring): the state
        given is the ball's at time - dt, and the next step flies it from there."""
        if self.flight is None:
            raise ValueError("this simulation was built without a ball (flight=None)")
        mask = self._check_mask(mask)
        count = int(mask.sum())
        self._ball_pos[mask] = self._rows(pos, count, 3, "ball pos")
        self._ball_vel[mask] = self._rows(vel, count, 3, "ball vel")
        self._ball_spin[mask] = self._rows(spin, count, 3, "ball spin")
        self._ball_in_play[mask] = True

    def stop_ball(self, mask: np.ndarray) -> None:
        """Take the balls of `mask` out of play (they stop costing anything)."""
        self._ball_in_play[self._check_mask(mask)] = False

    def full_state(self) -> np.ndarray:
        """(N, nstate) mjSTATE_FULLPHYSICS rows, as mujoco.rollout takes them (a copy)."""
        return self._state.copy()

    def set_full_state(self, mask: np.ndarray, states: np.ndarray) -> None:
        """Put the worlds in `mask` back in `states` (one `full_state` row each, or one row for
        all): a snapshot restored, time and activations included; the others are untouched."""
        mask = self._check_mask(mask)
        states = self._rows(states, int(mask.sum()), self.layout.size, "state")
        self._state[mask] = states
        self._reset_state[mask] = states
        self._forget_racket(mask)

    def _racket_pose(self, substep: int) -> tuple[np.ndarray, np.ndarray]:
        """(N, R, 3) head centres and (N, R, 4) orientations at the start of `substep`."""
        sens = self._sensors[:, substep]
        pos = np.zeros((self.num_worlds, len(self.rackets), 3))
        quat = np.zeros((self.num_worlds, len(self.rackets), 4))
        for r, probe in enumerate(self.rackets):
            pos[:, r] = sens[:, probe.pos_adr : probe.pos_adr + 3]
            quat[:, r] = sens[:, probe.quat_adr : probe.quat_adr + 4]
        return pos, quat

    # -- input checks ---------------------------------------------------------------------------

    def _check_mask(self, mask: np.ndarray) -> np.ndarray:
        mask = np.asarray(mask)
        if mask.dtype != bool or mask.shape != (self.num_worlds,):
            raise ValueError(f"mask must be a bool array of shape ({self.num_worlds},)")
        return mask

    @staticmethod
    def _rows(values: np.ndarray, count: int, width: int, name: str) -> np.ndarray:
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 1:
            values = np.broadcast_to(values, (count, values.shape[0]))
        if values.shape != (count, width):
            raise ValueError(f"{name} must have shape ({count}, {width}) or ({width},), got {values.shape}")
        if not np.isfinite(values).all():
            raise ValueError(f"{name} contains non-finite values")
        return values
