"""Typed run configs: every run writes the config it actually used beside its outputs."""

from __future__ import annotations

import dataclasses
import datetime
import platform
import sys
from pathlib import Path
from typing import Any

from tennislab import __version__
from tennislab.io import write_json

RESOLVED_CONFIG_NAME = "config.json"


def to_dict(cfg: Any) -> dict[str, Any]:
    """A dataclass (nested dataclasses, enums and paths included) as plain JSON data."""
    if not dataclasses.is_dataclass(cfg):
        raise TypeError(f"expected a dataclass config, got {type(cfg).__name__}")
    return _plain(dataclasses.asdict(cfg))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "value") and type(value).__module__ != "builtins":  # enums
        return value.value
    return value


def write_resolved_config(cfg: Any, out_dir: str | Path, name: str = RESOLVED_CONFIG_NAME) -> Path:
    """Write `cfg` plus provenance (command line, version, time, machine) to out_dir/name."""
    path = Path(out_dir) / name
    write_json(
        path,
        {
            "config_type": f"{type(cfg).__module__}.{type(cfg).__qualname__}",
            "config": to_dict(cfg),
            "argv": sys.argv,
            "tennislab_version": __version__,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "machine": {"python": platform.python_version(), "platform": platform.platform()},
        },
    )
    return path


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """The dataclass `cls` from to_dict's output (nested dataclasses and tuples restored); keys the
    class does not know are ignored, missing ones keep their defaults."""
    import typing

    hints = typing.get_type_hints(cls)
    kwargs = {}
    for field in dataclasses.fields(cls):
        if field.name not in data:
            continue
        value, kind = data[field.name], hints[field.name]
        if dataclasses.is_dataclass(kind) and isinstance(value, dict):
            value = from_dict(kind, value)
        elif isinstance(value, list) and typing.get_origin(kind) is tuple:
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        kwargs[field.name] = value
    return cls(**kwargs)
