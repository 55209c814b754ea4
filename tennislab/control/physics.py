"""The physics world of the high-level controller: the kinematic target tracked by the low-level policy.

Each control step the kinematic character (MVAE pose, corrections, constraints) is the target
frame; the low-level imitation policy (tennislab.imitation.tracker) turns it into PD targets and
residual root forces for the simulated body in MuJoCo (tennislab.sim), and the *simulated* pose
is what the high-level policy observes, what swings the racket at the ball and what is recorded.

The ball stays ours (tennislab.control.balls, eq. 10 flight and the swept racket test against
the simulated racket head); the ball's reaction on the racket is not applied to the simulated
body here (a 57 g ball against the player's arm and a 0.3 kg racket).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from tennislab.control.character import CharacterFrame, KinematicCharacter
from tennislab.embedding.features import ROOT_VEL
from tennislab.errors import UserError
from tennislab.imitation.env import trained_env_config
from tennislab.imitation.tracker import LowLevelTracker
from tennislab.kinematics.fk import joint_angles_to_rotations, rotations_to_joint_angles
from tennislab.rl.ppo import read_checkpoint
from tennislab.sim.core import SimConfig
from tennislab.sim.world import make_sim

DEFAULT_TRACKER = Path("models/imitation/policy.pt")


def require_tracker(path: Path) -> None:
    """Fail early, before any costly set-up or output, when the physics world's low-level policy
    is missing, unreadable or another kind of checkpoint."""
    if not Path(path).is_file():
        raise UserError(f"the physics world needs a low-level tracker: {path} does not exist")
    trained_env_config(read_checkpoint(path).get("meta", {}), path)


@dataclasses.dataclass(frozen=True)
class Lead:
    """A change of the target the PD targets lead: `gain` times the target's change from `plain`."""

    plain: CharacterFrame
    gain: float


@dataclasses.dataclass(frozen=True)
class BodySnapshot:
    """L simulated bodies as they were: what a replay needs to play on exactly where play was (the
    tracker keeps no state of its own)."""

    state: np.ndarray      # (L, nstate) the simulation's full physics state (`BatchedSim.full_state`)
    frame: CharacterFrame  # the simulated frame then, its pose features' velocities included

    def take(self, rows: np.ndarray) -> "BodySnapshot":
        index = torch.as_tensor(rows)
        return BodySnapshot(self.state[rows], _frame_map(self.frame, lambda v: v[index]))

    def repeat(self, times: int) -> "BodySnapshot":
        """Each body `times` times over, in order (as `repeat_interleave`)."""
        return BodySnapshot(np.repeat(self.state, times, 0), _frame_map(self.frame, lambda v: v.repeat_interleave(times, 0)))

    @staticmethod
    def concatenate(parts: list["BodySnapshot"]) -> "BodySnapshot":
        names = [f.name for f in dataclasses.fields(CharacterFrame)]
        frame = CharacterFrame(**{name: torch.cat([getattr(p.frame, name) for p in parts]) for name in names})
        return BodySnapshot(np.concatenate([p.state for p in parts]), frame)


def _frame_map(frame: CharacterFrame, fn) -> CharacterFrame:
    return CharacterFrame(**{f.name: fn(getattr(frame, f.name)) for f in dataclasses.fields(CharacterFrame)})


class SimulatedBody:
    """N simulated copies of a character's body, each following its kinematic target."""

    def __init__(self, character: KinematicCharacter, tracker: Path = DEFAULT_TRACKER, physics_hz: int = 120,
                 nthread: int | None = None, fall_distance_m: float | None = None) -> None:
        """`fall_distance_m`: a body whose joints are on average farther than this from its target's
        has fallen (or been left behind) and starts again on its target, counted in `falls`; None
        leaves fallen bodies where they lie (the evaluation protocol, which scores what happens)."""
        if fall_distance_m is not None and fall_distance_m <= 0:
            raise UserError(f"the fall distance must be positive, got {fall_distance_m}")
        self.character = character
        self.fall_distance_m = fall_distance_m
        humanoid = character.humanoid
        self.sim, (self.layout,) = make_sim([humanoid], SimConfig(num_worlds=character.num, physics_hz=physics_hz,
                                                                   control_hz=round(character.fps), nthread=nthread))
        self.tracker = LowLevelTracker.load(tracker, humanoid, self.layout, control_hz=character.fps)
        self.ctrl = np.zeros((character.num, self.sim.model.nu))
        self.frame: CharacterFrame | None = None
        self.unstable = 0
        """worlds the simulation guard had to reset (NaN or runaway velocities)"""
        self.falls = 0
        """bodies put back on their target after falling past `fall_distance_m`"""
        self.reset(np.ones(character.num, bool))

    def _qpos(self, root: torch.Tensor, rotations: torch.Tensor) -> np.ndarray:
        qpos = np.tile(self.sim.model.qpos0, (len(root), 1))
        root_quat, angles = rotations_to_joint_angles(rotations.double())
        a = self.layout.root_qpos_adr
        qpos[:, a : a + 3] = root.double().numpy()
        qpos[:, a + 3 : a + 7] = root_quat.numpy()
        qpos[:, self.layout.hinge_qpos_adr] = angles.reshape(len(root), -1).numpy()
        return qpos

    def reset(self, mask: np.ndarray) -> None:
        """Put the bodies of `mask` on their character's current kinematic frame, the root moving
        with the frame's root velocity, and let them observe as that frame (its pose features, velocities
        included): a body started at rest under a moving character gives the high-level policy a
        first observation it never met in the kinematic world."""
        rows = torch.as_tensor(np.nonzero(mask)[0])
        kin = self.character.frame
        qvel = np.zeros((len(rows), self.sim.model.nv))
        a = self.layout.root_dof_adr
        qvel[:, a : a + 3] = kin.features[rows, ROOT_VEL].double().numpy()
        self.sim.reset(mask, self._qpos(kin.root_pos[rows], kin.rotations[rows]), qvel)
        fresh = CharacterFrame(**{name: getattr(kin, name)[rows] for name in CharacterFrame.__dataclass_fields__})  # indexing copies
        if self.frame is None:
            self.frame = fresh
            return
        for name in CharacterFrame.__dataclass_fields__:
            getattr(self.frame, name)[rows] = getattr(fresh, name)

    def snapshot(self) -> BodySnapshot:
        """Every body as it is now (copies)."""
        return BodySnapshot(self.sim.full_state(), _frame_map(self.frame, torch.clone))

    def restore(self, mask: np.ndarray, snapshot: BodySnapshot) -> None:
        """Put the bodies of `mask` back as `snapshot` (one row each) holds them."""
        self.sim.set_full_state(mask, snapshot.state)
        rows = torch.as_tensor(np.flatnonzero(mask))
        for f in dataclasses.fields(CharacterFrame):
            getattr(self.frame, f.name)[rows] = getattr(snapshot.frame, f.name)

    def _pose(self, qpos: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Root positions and local rotations (wxyz) of qpos rows."""
        a = self.layout.root_qpos_adr
        root = torch.as_tensor(qpos[:, a : a + 3], dtype=torch.float32)
        quat = torch.as_tensor(qpos[:, a + 3 : a + 7], dtype=torch.float32)
        angles = torch.as_tensor(qpos[:, self.layout.hinge_qpos_adr], dtype=torch.float32).reshape(len(root), -1, 3)
        return root, joint_angles_to_rotations(quat, angles)

    def trial_rackets(self, target: CharacterFrame, mask: np.ndarray, lead: Lead | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Racket head centres (N, 3) and orientations (N, 4) after one control step toward
        `target` (with `lead`, as `step` takes it), with nothing changed: the physics world's look
        ahead for the racket reach and the face aim. Only the bodies of `mask` are tried; the
        others, and any body the trial loses, keep their racket."""
        centre, quat = self.frame.racket_centre.clone(), self.frame.racket_quat.clone()
        worlds = np.flatnonzero(mask)
        if not len(worlds):
            return centre, quat
        rows = torch.as_tensor(worlds)
        ctrl = np.zeros((len(worlds), self.sim.model.nu))
        self.tracker.act(self.sim.get_state().rows(worlds), target.root_pos[rows].double(), target.rotations[rows].double(), ctrl,
                         None if lead is None else (lead.plain.rotations[rows], lead.gain))
        ok = np.isfinite(ctrl).all(1)
        ctrl[~ok] = 0.0
        tried_centre, tried_quat = self.character.racket_pose(*self._pose(self.sim.trial(worlds, ctrl)))
        keep = torch.as_tensor(ok) & torch.isfinite(tried_centre).all(1) & torch.isfinite(tried_quat).all(1)
        centre[rows[keep]], quat[rows[keep]] = tried_centre[keep], tried_quat[keep]
        return centre, quat

    def left_behind(self, target: CharacterFrame) -> np.ndarray:
        """(N,) the fall test: bodies whose joints are on average farther than `fall_distance_m` from `target`'s."""
        return (self.frame.positions - target.positions).norm(dim=-1).mean(-1).numpy() > self.fall_distance_m

    def step(self, target: CharacterFrame, lead: Lead | None = None) -> CharacterFrame:
        """One control step of physics toward `target`; the simulated frame (its phase is the
        target's). `lead`: the PD targets move `lead.gain` times the target's change from
        `lead.plain` (the aims' move of the racket, given for this step alone)."""
        self.tracker.act(self.sim.get_state(), target.root_pos.double(), target.rotations.double(), self.ctrl,
                         None if lead is None else (lead.plain.rotations, lead.gain))
        unreadable = ~np.isfinite(self.ctrl).all(1)
        self.ctrl[unreadable] = 0.0  # the tracker met a state it cannot read: no torque this step, reset below
        info = self.sim.step(self.ctrl)
        self.unstable += int(info.unstable.sum())
        root, rotations = self._pose(self.sim.get_state().qpos)
        self.frame = self.character.body_frame(root, rotations, target.phase, self.frame)
        # NaN guard: a body whose state or features stopped being finite starts again on its target.
        broken = unreadable | ~torch.isfinite(self.frame.features).all(1).numpy()
        self.unstable += int(broken.sum())
        if self.fall_distance_m is not None:
            fallen = self.left_behind(target) & ~broken
            self.falls += int(fallen.sum())
            broken |= fallen
        if broken.any():
            self.reset(broken)
        return self.frame
