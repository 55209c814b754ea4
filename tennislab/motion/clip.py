"""The motion clip: the file format every stage reads and writes.

One clip is one .npz file; a dataset is a folder of clips plus `dataset.json` (see dataset.py).
Rotations follow the conventions of tennislab.humanoid.skeleton: per frame, the root (pelvis
joint) position in the court frame and each joint's local rotation as a (w, x, y, z) quaternion,
joint 0 being the pelvis's orientation in the court frame.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path
from typing import Any, Literal, Optional

import numpy as np

from tennislab.errors import UserError
from tennislab.humanoid.skeleton import NUM_JOINTS, BodyShape
from tennislab.io import write_npz

FORMAT_VERSION = 1
Source = Literal["video", "mocap", "generated", "corrected"]
Handedness = Literal["right", "left"]
Backhand = Literal["one", "two"]
STROKES = ("forehand", "backhand", "slice", "serve", "volley")


@dataclasses.dataclass(frozen=True)
class Contact:
    """A ball contact at `frame`: the player's own hit (`own`) or the opponent's."""

    frame: int
    own: bool = True
    stroke: Optional[str] = None
    """one of STROKES, or None where unknown"""
    position: Optional[tuple[float, float, float]] = None
    """where the racket head met the ball (court frame), where known"""


@dataclasses.dataclass
class MotionClip:
    fps: float
    root_pos: np.ndarray
    """(T, 3) pelvis joint position in the court frame, metres"""
    rotations: np.ndarray
    """(T, 24, 4) local joint rotations, (w, x, y, z); [:, 0] is the pelvis orientation"""
    shape: BodyShape = dataclasses.field(default_factory=BodyShape)
    source: Source = "generated"
    player: str = "unknown"
    handedness: Handedness = "right"
    backhand: Backhand = "two"
    contacts: list[Contact] = dataclasses.field(default_factory=list)
    valid: Optional[np.ndarray] = None
    """(T,) bool: frames that hold a trustworthy pose; None means all"""
    keypoints2d: Optional[np.ndarray] = None
    """(T, K, 3) image keypoints (x, y, confidence), where the clip came from video"""
    camera: Optional[np.ndarray] = None
    """(T, 3, 4) projection matrices court metres -> pixels, NaN where unknown"""
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    """free-form provenance (video file, frame range, generator seed, tracking error...)"""

    def __post_init__(self) -> None:
        self.root_pos = np.asarray(self.root_pos, dtype=np.float64)
        self.rotations = np.asarray(self.rotations, dtype=np.float64)
        if self.valid is None:
            self.valid = np.ones(len(self.root_pos), dtype=bool)
        self.valid = np.asarray(self.valid, dtype=bool)
        self.validate()

    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def duration_s(self) -> float:
        return self.num_frames / self.fps

    def validate(self) -> None:
        """Raise ValueError if the arrays disagree in shape or hold non-finite poses."""
        t = self.root_pos.shape[0]
        if self.fps <= 0:
            raise ValueError(f"fps must be positive, got {self.fps}")
        if self.root_pos.shape != (t, 3):
            raise ValueError(f"root_pos must be (T, 3), got {self.root_pos.shape}")
        if self.rotations.shape != (t, NUM_JOINTS, 4):
            raise ValueError(f"rotations must be (T, {NUM_JOINTS}, 4), got {self.rotations.shape}")
        if self.valid.shape != (t,):
            raise ValueError(f"valid must be (T,), got {self.valid.shape}")
        for name in ("keypoints2d", "camera"):
            arr = getattr(self, name)
            if arr is not None and np.asarray(arr).shape[0] != t:
                raise ValueError(f"{name} must have one entry per frame ({t}), got {np.asarray(arr).shape}")
        if self.camera is not None and np.asarray(self.camera).shape[1:] != (3, 4):
            raise ValueError(f"camera must be (T, 3, 4), got {np.asarray(self.camera).shape}")
        if not (np.isfinite(self.root_pos[self.valid]).all() and np.isfinite(self.rotations[self.valid]).all()):
            raise ValueError("valid frames hold non-finite root positions or rotations")
        for c in self.contacts:
            if not 0 <= c.frame < t:
                raise ValueError(f"contact frame {c.frame} outside the clip's {t} frames")
            if c.stroke is not None and c.stroke not in STROKES:
                raise ValueError(f"unknown stroke {c.stroke!r}; expected one of {STROKES}")

    def joint_positions(self) -> np.ndarray:
        """(T, 24, 3) world joint positions of the clip's body shape, by batched forward kinematics."""
        import torch

        from tennislab.humanoid.skeleton import joint_offsets
        from tennislab.kinematics.fk import forward_kinematics

        pos, _ = forward_kinematics(
            torch.as_tensor(self.root_pos), torch.as_tensor(self.rotations), joint_offsets(self.shape)
        )
        return pos.numpy()

    def held_invalid(self) -> "MotionClip":
        """The clip with each invalid frame showing the latest valid pose (the first valid one
        before any), for consumers that need a pose every frame (renders, BVH); `valid` is kept."""
        if not self.valid.any():
            raise ValueError("the clip has no valid frames")
        latest = np.maximum.accumulate(np.where(self.valid, np.arange(self.num_frames), -1))
        shown = np.where(latest < 0, int(np.argmax(self.valid)), latest)
        return dataclasses.replace(self, root_pos=self.root_pos[shown], rotations=self.rotations[shown], meta=dict(self.meta))

    def slice(self, start: int, stop: int) -> "MotionClip":
        """Frames [start, stop) as a new clip, contacts re-indexed."""
        sl = np.s_[start:stop]
        contacts = [dataclasses.replace(c, frame=c.frame - start) for c in self.contacts if start <= c.frame < stop]
        return dataclasses.replace(
            self,
            root_pos=self.root_pos[sl],
            rotations=self.rotations[sl],
            valid=self.valid[sl],
            contacts=contacts,
            keypoints2d=None if self.keypoints2d is None else self.keypoints2d[sl],
            camera=None if self.camera is None else self.camera[sl],
            meta=dict(self.meta),
        )


def save_clip(path: str | Path, clip: MotionClip) -> None:
    """Write `clip` to `path` (.npz) atomically."""
    clip.validate()
    header = {
        "format_version": FORMAT_VERSION,
        "fps": clip.fps,
        "shape": dataclasses.asdict(clip.shape),
        "source": clip.source,
        "player": clip.player,
        "handedness": clip.handedness,
        "backhand": clip.backhand,
        "contacts": [dataclasses.asdict(c) for c in clip.contacts],
        "meta": clip.meta,
    }
    arrays = {"root_pos": clip.root_pos, "rotations": clip.rotations, "valid": clip.valid}
    if clip.keypoints2d is not None:
        arrays["keypoints2d"] = np.asarray(clip.keypoints2d, dtype=np.float64)
    if clip.camera is not None:
        arrays["camera"] = np.asarray(clip.camera, dtype=np.float64)
    write_npz(path, header=np.array(json.dumps(header)), **arrays)


def load_clip(path: str | Path) -> MotionClip:
    """Read a clip, with a clear UserError for a missing, corrupt or unknown-version file."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"motion clip not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            arrays = {k: data[k] for k in data.files if k != "header"}
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as err:
        raise UserError(f"{path} is not a readable tennislab motion clip ({err})") from None
    version = header.get("format_version")
    if version != FORMAT_VERSION:
        raise UserError(f"{path} has motion format version {version!r}; this tennislab reads version {FORMAT_VERSION}")
    try:
        return MotionClip(
            fps=float(header["fps"]),
            root_pos=arrays["root_pos"],
            rotations=arrays["rotations"],
            shape=BodyShape(**header["shape"]),
            source=header["source"],
            player=header["player"],
            handedness=header["handedness"],
            backhand=header["backhand"],
            contacts=[Contact(**{**c, "position": None if c.get("position") is None else tuple(c["position"])}) for c in header["contacts"]],
            valid=arrays["valid"],
            keypoints2d=arrays.get("keypoints2d"),
            camera=arrays.get("camera"),
            meta=header.get("meta", {}),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"{path} is a damaged motion clip ({err})") from None
