"""A motion dataset: a folder of clip files (.npz, see clip.py) plus a `dataset.json` manifest.

The manifest lets every stage pick clips (by style, source, length) without opening them:

    {"dataset_version": 1, "info": {...free-form: generator, seed, command...},
     "clips": [{"file": "00000_rally.npz", "frames": 912, "fps": 30.0, "player": "gen-rh1-0",
                "style": "rh1", "handedness": "right", "backhand": "one", "source": "generated",
                "shots": {"forehand": 3, "backhand": 2}}, ...]}

`shots` counts the player's own labelled contacts by stroke ("unknown" where the stroke is not
labelled). `style` is the paper's player style code: handedness letter + "h" + backhand hands,
e.g. "rh1" (right-handed, one-handed backhand), "rh2", "lh2".
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any, Iterable, Iterator, Optional

from tennislab.errors import UserError
from tennislab.io import write_json
from tennislab.motion.clip import MotionClip, load_clip, save_clip

DATASET_VERSION = 1
MANIFEST_NAME = "dataset.json"


def style_code(handedness: str, backhand: str) -> str:
    """The paper's style code: 'rh1' = right-handed with a one-handed backhand, 'lh2', ..."""
    return f"{handedness[0]}h{1 if backhand == 'one' else 2}"


def shot_counts(clip: MotionClip) -> dict[str, int]:
    """The player's own labelled contacts by stroke ('unknown' where unlabelled)."""
    return dict(sorted(Counter(c.stroke or "unknown" for c in clip.contacts if c.own).items()))


@dataclasses.dataclass(frozen=True)
class DatasetEntry:
    """One clip as the manifest describes it."""

    file: str
    """path relative to the dataset folder"""
    frames: int
    fps: float
    player: str
    style: str
    handedness: str
    backhand: str
    source: str
    shots: dict[str, int]

    @property
    def duration_s(self) -> float:
        return self.frames / self.fps

    @classmethod
    def of_clip(cls, file: str, clip: MotionClip) -> "DatasetEntry":
        return cls(
            file=file,
            frames=clip.num_frames,
            fps=float(clip.fps),
            player=clip.player,
            style=style_code(clip.handedness, clip.backhand),
            handedness=clip.handedness,
            backhand=clip.backhand,
            source=clip.source,
            shots=shot_counts(clip),
        )


@dataclasses.dataclass
class Dataset:
    """A loaded manifest; clips are read from disk only when asked for."""

    root: Path
    entries: list[DatasetEntry]
    info: dict[str, Any]

    def __len__(self) -> int:
        return len(self.entries)

    def clip(self, index: int) -> MotionClip:
        return load_clip(self.root / self.entries[index].file)

    def clips(self) -> Iterator[MotionClip]:
        for i in range(len(self.entries)):
            yield self.clip(i)

    @property
    def duration_s(self) -> float:
        return sum(e.duration_s for e in self.entries)

    def shots(self) -> dict[str, int]:
        total: Counter[str] = Counter()
        for e in self.entries:
            total.update(e.shots)
        return dict(sorted(total.items()))

    def select(self, style: Optional[str] = None, source: Optional[str] = None) -> "Dataset":
        """The entries of one style and/or source, as a dataset over the same folder."""
        keep = [e for e in self.entries if (style is None or e.style == style) and (source is None or e.source == source)]
        return Dataset(self.root, keep, dict(self.info))


def _file_name(index: int, clip: MotionClip) -> str:
    label = re.sub(r"[^A-Za-z0-9_-]+", "_", str(clip.meta.get("name", clip.source))).strip("_") or "clip"
    return f"{index:05d}_{label}.npz"


def check_dataset_output(out_dir: str | Path) -> Path:
    """`out_dir` if a dataset may be written there (absent or an empty folder), else a UserError:
    commands call it before long work so a bad --out is refused before anything runs."""
    root = Path(out_dir)
    if root.exists() and not root.is_dir():
        raise UserError(f"dataset output {root} exists and is not a folder")
    if root.is_dir() and any(root.iterdir()):
        raise UserError(f"dataset output {root} is not empty; choose a new folder")
    return root


def write_dataset(out_dir: str | Path, clips: Iterable[MotionClip], info: Optional[dict[str, Any]] = None) -> Dataset:
    """Save each clip (streamed: `clips` may be a generator) and the manifest, all or nothing.

    Everything is written into a hidden sibling folder that takes `out_dir`'s place in one rename
    at the end, so a failed or interrupted run leaves no partial dataset. File names come from the
    clip's index and `clip.meta["name"]` (or its source). An `out_dir` that already holds files is
    refused: a dataset is written whole, never merged into another.
    """
    root = check_dataset_output(out_dir)
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{root.name}.partial-", dir=root.parent))
    try:
        entries = []
        for i, clip in enumerate(clips):
            name = _file_name(i, clip)
            save_clip(staging / name, clip)
            entries.append(DatasetEntry.of_clip(name, clip))
        info = dict(info or {})
        write_json(
            staging / MANIFEST_NAME,
            {"dataset_version": DATASET_VERSION, "info": info, "clips": [dataclasses.asdict(e) for e in entries]},
        )
        if root.is_dir():
            root.rmdir()  # empty (checked above); a rename cannot replace it on every platform
        staging.rename(root)
    finally:
        if staging.exists():
            shutil.rmtree(staging)
    return Dataset(root, entries, info)


def load_dataset(path: str | Path) -> Dataset:
    """Read a dataset folder (or its dataset.json), with a clear UserError for anything wrong."""
    path = Path(path)
    manifest = path if path.name == MANIFEST_NAME else path / MANIFEST_NAME
    if not manifest.is_file():
        what = "folder" if path.is_dir() else "path"
        raise UserError(f"no motion dataset at {path} (the {what} holds no {MANIFEST_NAME})")
    try:
        data = json.loads(manifest.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise UserError(f"{manifest} is not a readable dataset manifest ({err})") from None
    version = data.get("dataset_version") if isinstance(data, dict) else None
    if version != DATASET_VERSION:
        raise UserError(f"{manifest} has dataset version {version!r}; this tennislab reads version {DATASET_VERSION}")
    try:
        entries = [DatasetEntry(**e) for e in data["clips"]]
    except (KeyError, TypeError) as err:
        raise UserError(f"{manifest} is a damaged dataset manifest ({err})") from None
    root = manifest.parent
    missing = [e.file for e in entries if not (root / e.file).is_file()]
    if missing:
        raise UserError(f"{manifest} names {len(missing)} clip file(s) that are missing, e.g. {missing[0]}")
    return Dataset(root, entries, dict(data.get("info", {})))
