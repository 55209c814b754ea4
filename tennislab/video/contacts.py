"""Ball-contact frames and player identity: from the user's annotation file, or proposed automatically.

Annotation file (JSON or CSV), keyed by the video's file name stem:

JSON: {"clips": {"paris_indoor_hard": {"player": "Paire", "handedness": "right", "backhand": "two",
                                       "contacts": [{"frame": 31, "own": true, "stroke": "serve"}]}}}
CSV:  header `video,frame,own,stroke,player,handedness,backhand` (only video and frame required);
      one row per contact; a row with an empty frame only sets the player fields.

Without an annotation, contacts are proposed at the peaks of the racket wrist's speed (a swing's
fastest moment is within a frame or two of impact), the racket arm being the faster-moving one;
the stroke is guessed from where the wrist is at that moment relative to the body.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path
from typing import Optional

import numpy as np
from scipy.signal import find_peaks

from tennislab.errors import UserError
from tennislab.humanoid.skeleton import JOINT_INDEX
from tennislab.motion.clip import STROKES, Contact
from tennislab.motion.filters import moving_average

_TRUE = {"1", "true", "yes", "y", "own", "t"}
_FALSE = {"0", "false", "no", "n", "opponent", "f"}


@dataclasses.dataclass
class ClipLabels:
    """What an annotation says about one video (None where it does not say)."""

    player: Optional[str] = None
    handedness: Optional[str] = None
    backhand: Optional[str] = None
    contacts: Optional[list[Contact]] = None


@dataclasses.dataclass(frozen=True)
class ContactConfig:
    min_peak_speed_mps: float = 6.0
    """a wrist-speed peak below this is not a stroke"""
    min_separation_s: float = 0.8
    """two own contacts are at least this far apart (a shot cycle is over a second)"""
    smooth_frames: int = 3
    """moving-average width applied to the speed before peak picking"""


def _contact(frame: object, own: object, stroke: object, where: str) -> Contact:
    try:
        frame_i = int(str(frame).strip())
    except ValueError:
        raise UserError(f"{where}: contact frame {frame!r} is not a whole number") from None
    own_s = str(own).strip().lower() if own not in (None, "") else "true"
    if isinstance(own, bool):
        own_b = own
    elif own_s in _TRUE:
        own_b = True
    elif own_s in _FALSE:
        own_b = False
    else:
        raise UserError(f"{where}: 'own' must be true/false, got {own!r}")
    stroke_s = None if stroke in (None, "") else str(stroke).strip().lower()
    if stroke_s is not None and stroke_s not in STROKES:
        raise UserError(f"{where}: unknown stroke {stroke!r}; expected one of {', '.join(STROKES)}")
    return Contact(frame=frame_i, own=own_b, stroke=stroke_s)


def _check_choice(value: Optional[str], choices: tuple[str, ...], what: str, where: str) -> Optional[str]:
    if value in (None, ""):
        return None
    v = str(value).strip().lower()
    if v not in choices:
        raise UserError(f"{where}: {what} must be one of {', '.join(choices)}, got {value!r}")
    return v


def load_annotations(path: str | Path) -> dict[str, ClipLabels]:
    """Read an annotation file (.json or .csv) into labels per video stem; UserError if malformed."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"annotation file not found: {path}")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise UserError(f"{path}: unreadable annotation file ({err})") from None
    out: dict[str, ClipLabels] = {}
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise UserError(f"{path}: not valid JSON ({err})") from None
        clips = data.get("clips") if isinstance(data, dict) else None
        if not isinstance(clips, dict):
            raise UserError(f"{path}: expected {{\"clips\": {{VIDEO_STEM: {{...}}}}}}")
        for stem, entry in clips.items():
            where = f"{path} [{stem}]"
            if not isinstance(entry, dict):
                raise UserError(f"{where}: expected an object")
            contacts = entry.get("contacts")
            if contacts is not None and not isinstance(contacts, list):
                raise UserError(f"{where}: 'contacts' must be a list")
            out[stem] = ClipLabels(
                player=entry.get("player"),
                handedness=_check_choice(entry.get("handedness"), ("right", "left"), "handedness", where),
                backhand=_check_choice(entry.get("backhand"), ("one", "two"), "backhand", where),
                contacts=None if contacts is None else [
                    _contact(c.get("frame") if isinstance(c, dict) else c, c.get("own", True) if isinstance(c, dict) else True,
                             c.get("stroke") if isinstance(c, dict) else None, where) for c in contacts],
            )
        return out
    if path.suffix.lower() != ".csv":
        raise UserError(f"{path}: annotation files are .json or .csv")
    rows = list(csv.DictReader(text.splitlines()))
    if not rows or "video" not in rows[0]:
        raise UserError(f"{path}: CSV needs a header with at least the columns video,frame")
    for i, row in enumerate(rows, start=2):
        where = f"{path} line {i}"
        stem = Path(str(row.get("video") or "").strip()).stem
        if not stem:
            raise UserError(f"{where}: empty video name")
        labels = out.setdefault(stem, ClipLabels())
        if row.get("player"):
            labels.player = row["player"].strip()
        labels.handedness = _check_choice(row.get("handedness"), ("right", "left"), "handedness", where) or labels.handedness
        labels.backhand = _check_choice(row.get("backhand"), ("one", "two"), "backhand", where) or labels.backhand
        if (row.get("frame") or "").strip():
            labels.contacts = (labels.contacts or []) + [_contact(row["frame"], row.get("own"), row.get("stroke"), where)]
    return out


def wrist_speeds(joint_positions: np.ndarray, fps: float) -> np.ndarray:
    """(T, 2) speeds in m/s of the left and right wrists from world joint positions (T, 24, 3)."""
    wrists = joint_positions[:, [JOINT_INDEX["L_Wrist"], JOINT_INDEX["R_Wrist"]]]
    return np.linalg.norm(np.gradient(wrists, axis=0), axis=-1) * fps


def guess_handedness(speeds: np.ndarray, valid: np.ndarray, margin: float = 1.25) -> tuple[str, bool]:
    """(handedness, guessed): the arm whose wrist is clearly faster at its fastest moments swings the
    racket; without a clear winner (noise, two-handed strokes) 'right', the common case, unguessed."""
    s = speeds[valid]
    if len(s) == 0:
        return "right", False
    top = np.sort(s, axis=0)[-max(1, len(s) // 20):].mean(axis=0)
    if top[0] > margin * top[1]:
        return "left", True
    return "right", bool(top[1] > margin * top[0])


def _stroke_at(joint_positions: np.ndarray, root_rotations: np.ndarray, frame: int, handedness: str) -> str:
    """Serve if the racket wrist is above the head; forehand if it is on the racket side of the body."""
    side = "R" if handedness == "right" else "L"
    wrist = joint_positions[frame, JOINT_INDEX[f"{side}_Wrist"]]
    head = joint_positions[frame, JOINT_INDEX["Head"]]
    if wrist[2] > head[2] + 0.1:
        return "serve"
    local = root_rotations[frame].T @ (wrist - joint_positions[frame, 0])
    racket_side = 1.0 if handedness == "right" else -1.0
    return "forehand" if local[0] * racket_side > 0 else "backhand"


def propose_contacts(joint_positions: np.ndarray, root_rotations: np.ndarray, valid: np.ndarray, fps: float,
                     handedness: str, cfg: ContactConfig = ContactConfig()) -> list[Contact]:
    """Own contacts at the peaks of the racket wrist's speed (valid frames only), with a stroke guess.

    joint_positions (T, 24, 3) world positions; root_rotations (T, 3, 3) pelvis orientations.
    """
    arm = 1 if handedness == "right" else 0
    speed = moving_average(wrist_speeds(joint_positions, fps)[:, arm], cfg.smooth_frames)
    speed = np.where(valid, speed, 0.0)
    peaks, _ = find_peaks(speed, height=cfg.min_peak_speed_mps, distance=max(1, int(round(cfg.min_separation_s * fps))))
    return [Contact(frame=int(p), own=True, stroke=_stroke_at(joint_positions, root_rotations, int(p), handedness)) for p in peaks]
