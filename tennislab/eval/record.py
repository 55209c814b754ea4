"""The match record: what a session or rally leaves behind, for metrics, renders and the viewer.

One `.npz` file (`tennislab-match-record` v1) holds, at the control rate (30 Hz):
- per player: its body and racket (`PlayerInfo`), root positions (T, 3) and local joint
  rotations (T, 24, 4) in the court frame (the MotionClip convention: joint 0 is the pelvis
  orientation in the court frame), and the motion phase (T,);
- the ball: positions (T, 3), and NaN where no ball is in play;
- the shot table (`ShotTable`): one row per incoming ball, with what came in, what was asked
  and what happened.

Every producer (the control environments, rallies) writes it; every consumer (eval metrics and
analyses, MP4 renders, the browser viewer) reads only this file.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from tennislab.errors import UserError
from tennislab.humanoid.skeleton import NUM_JOINTS, BodyShape
from tennislab.io import write_npz
from tennislab.motion.clip import MotionClip

RECORD_FORMAT = "tennislab-match-record"
RECORD_VERSION = 1


@dataclasses.dataclass(frozen=True)
class PlayerInfo:
    """Who plays: enough to rebuild the body and racket (HumanoidConfig) and label it."""

    name: str
    """e.g. the controller style 'rh1'"""
    side: int
    """-1: the near half (y < 0), +1: the far half"""
    handedness: str = "right"
    backhand: str = "two"
    grip: str = "eastern"
    shape: BodyShape = dataclasses.field(default_factory=BodyShape)

    def humanoid_config(self):
        """The HumanoidConfig of this player's body and racket."""
        from tennislab.humanoid.builder import HumanoidConfig

        return HumanoidConfig(shape=self.shape, handedness=self.handedness, backhand=self.backhand, grip=self.grip)


# Shot table columns: name -> (dtype, per-row shape). Float columns hold NaN where unknown.
SHOT_COLUMNS: dict[str, tuple[str, tuple[int, ...]]] = {
    "session": ("i4", ()),           # evaluation session (or rally) index
    "hitter": ("i4", ()),            # index of the player the ball came to
    "launch_frame": ("i4", ()),      # frame the ball was launched or hit toward the hitter
    "hit_frame": ("i4", ()),         # frame of the hitter's racket contact, -1: missed
    "incoming_speed": ("f8", ()),    # m/s at launch (or off the opponent's racket)
    "incoming_spin_rps": ("f8", ()), # rev/s, + topspin, - backspin
    "incoming_bounce": ("f8", (2,)), # where it bounced on the hitter's side (court frame)
    "target": ("f8", (2,)),          # the asked bounce position on the other side
    "target_topspin": ("?", ()),     # the asked spin: True topspin, False backspin
    "hit": ("?", ()),                # the racket touched the ball
    "out_speed": ("f8", ()),         # m/s just after the hit
    "out_spin_rps": ("f8", ()),      # rev/s just after the hit, + topspin
    "bounce": ("f8", (2,)),          # first bounce after the hit (court frame), NaN if none
    "bounce_in": ("?", ()),          # hit and first bounce inside the opponent's singles court
    "bounce_error": ("f8", ()),      # |bounce - target| (m) where bounce_in, else NaN
    "stroke": ("U8", ()),            # forehand / backhand / serve / '' (not hit)
    "reaction_distance": ("f8", ()), # m the hitter's root had to cover: root at launch to contact point (or the ball's nearest pass)
}


@dataclasses.dataclass
class ShotTable:
    """Columns of equal length, one row per incoming ball (see SHOT_COLUMNS)."""

    columns: dict[str, np.ndarray]

    def __post_init__(self) -> None:
        missing = set(SHOT_COLUMNS) - set(self.columns)
        if missing:
            raise UserError(f"shot table lacks columns {sorted(missing)}")
        lengths = {len(v) for v in self.columns.values()}
        if len(lengths) > 1:
            raise UserError(f"shot table columns differ in length: {sorted(lengths)}")
        for name, (dtype, shape) in SHOT_COLUMNS.items():
            value = np.asarray(self.columns[name], dtype=dtype)
            if value.shape[1:] != shape:
                raise UserError(f"shot column {name} must have rows of shape {shape}, got {value.shape[1:]}")
            self.columns[name] = value

    def __len__(self) -> int:
        return len(self.columns["hit"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @classmethod
    def empty(cls, n: int = 0) -> "ShotTable":
        """n rows of 'nothing known': NaN floats, -1 frames, False flags, empty strokes."""
        cols = {}
        for name, (dtype, shape) in SHOT_COLUMNS.items():
            fill = {"f8": np.nan, "i4": -1, "?": False, "U8": ""}[dtype]
            cols[name] = np.full((n, *shape), fill, dtype=dtype)
        return cls(cols)

    @classmethod
    def concatenate(cls, tables: list["ShotTable"]) -> "ShotTable":
        if not tables:
            return cls.empty()
        return cls({k: np.concatenate([t[k] for t in tables]) for k in SHOT_COLUMNS})

    def select(self, mask: np.ndarray) -> "ShotTable":
        return ShotTable({k: v[mask] for k, v in self.columns.items()})


@dataclasses.dataclass
class MatchRecord:
    """A session (one player, balls from the launcher) or a rally (two players)."""

    fps: float
    players: list[PlayerInfo]
    root_pos: np.ndarray
    """(P, T, 3)"""
    rotations: np.ndarray
    """(P, T, 24, 4) local joint rotations, wxyz"""
    phase: np.ndarray
    """(P, T) motion phase in [0, 2 pi), NaN where unknown"""
    ball_pos: np.ndarray
    """(T, 3), NaN where no ball is in play"""
    shots: ShotTable
    kind: str = "session"
    """'session' or 'rally'"""
    surface: str = "hard"
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        p, t = len(self.players), self.num_frames
        if self.root_pos.shape != (p, t, 3) or self.rotations.shape != (p, t, NUM_JOINTS, 4) or self.phase.shape != (p, t):
            raise UserError(
                f"record arrays disagree: {p} players, {t} ball frames, root {self.root_pos.shape},"
                f" rotations {self.rotations.shape}, phase {self.phase.shape}"
            )
        if not 1 <= p <= 2:
            raise UserError(f"a record holds one or two players, got {p}")

    @property
    def num_frames(self) -> int:
        return int(self.ball_pos.shape[0])

    @property
    def duration_s(self) -> float:
        return self.num_frames / self.fps

    def player_clip(self, index: int) -> MotionClip:
        """Player `index`'s motion as a MotionClip (for jitter, foot sliding, renders)."""
        info = self.players[index]
        return MotionClip(
            fps=self.fps, root_pos=self.root_pos[index].astype(np.float64), rotations=self.rotations[index].astype(np.float64),
            shape=info.shape, source="generated", player=info.name, handedness=info.handedness, backhand=info.backhand,
            meta={"name": f"{self.kind}_{info.name}", "grip": info.grip},
        )

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        if path.suffix != ".npz":
            raise UserError(f"a match record is an .npz file, got {path}")
        header = {
            "format": RECORD_FORMAT, "version": RECORD_VERSION, "fps": self.fps, "kind": self.kind,
            "surface": self.surface, "meta": self.meta,
            "players": [{**dataclasses.asdict(p), "shape": dataclasses.asdict(p.shape)} for p in self.players],
        }
        write_npz(
            path, header=np.array(json.dumps(header, default=_jsonable)), root_pos=self.root_pos.astype(np.float32),
            rotations=self.rotations.astype(np.float32), phase=self.phase.astype(np.float32),
            ball_pos=self.ball_pos.astype(np.float32), **{f"shot_{k}": v for k, v in self.shots.columns.items()},
        )
        return path

    @classmethod
    def load(cls, path: str | Path) -> "MatchRecord":
        path = Path(path)
        if not path.is_file():
            raise UserError(f"match record not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as data:
                if "header" not in data.files and set(SHOT_COLUMNS) <= set(data.files):
                    raise UserError(f"{path} is a shot table (shots.npz), not a match record: open the run's rally.npz or session_<i>.npz")
                header = json.loads(str(data["header"]))
                if header.get("format") != RECORD_FORMAT or header.get("version") != RECORD_VERSION:
                    raise UserError(f"{path} is not a {RECORD_FORMAT} v{RECORD_VERSION} file")
                arrays = {k: data[k] for k in ("root_pos", "rotations", "phase", "ball_pos")}
                shots = ShotTable({k: data[f"shot_{k}"] for k in SHOT_COLUMNS})
        except UserError:
            raise
        except Exception as err:  # numpy/zipfile/json raise many kinds for a damaged file
            raise UserError(f"{path} is not a readable match record ({type(err).__name__}: {err})") from None
        players = [PlayerInfo(**{**p, "shape": BodyShape(**p["shape"])}) for p in header["players"]]
        return cls(
            fps=float(header["fps"]), players=players, shots=shots, kind=header["kind"], surface=header["surface"],
            meta=header["meta"], **{k: v.astype(np.float64) for k, v in arrays.items()},
        )


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)
