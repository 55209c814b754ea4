import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tennislab import cli
from tennislab.config import write_resolved_config
from tennislab.errors import UserError
from tennislab.io import atomic_path, write_json, write_npz


def test_help_lists_every_registered_command(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert name in out


def test_every_registered_command_resolves():
    def leaves(entries):
        for entry in entries.values():
            if isinstance(entry[1], dict):
                yield from leaves(entry[1])
            else:
                yield entry[0]

    for target in leaves(cli.COMMANDS):
        assert callable(cli._resolve(target)), target


def test_unknown_command_is_a_clean_error(capsys):
    assert cli.main(["no-such-stage"]) == 2
    assert "unknown command" in capsys.readouterr().err


def test_user_error_exits_non_zero_without_traceback(monkeypatch, capsys):
    def boom(args: cli.VersionArgs) -> None:
        raise UserError("the ball is below the ground")

    monkeypatch.setitem(cli.COMMANDS, "boom", ("x:boom", "fails"))
    monkeypatch.setattr(cli, "_resolve", lambda target: boom)
    assert cli.main(["boom"]) == 2
    err = capsys.readouterr().err
    assert "the ball is below the ground" in err and "Traceback" not in err


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "tennislab.cli", "version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("tennislab ")


def test_atomic_write_leaves_old_file_on_failure(tmp_path: Path):
    target = tmp_path / "out.json"
    write_json(target, {"a": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash mid-write")
    assert json.loads(target.read_text()) == {"a": 1}
    assert list(tmp_path.iterdir()) == [target]


def test_atomic_write_gets_ordinary_permissions(tmp_path: Path):
    target = tmp_path / "out.json"
    write_json(target, {"a": 1})
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask


def test_write_npz_round_trip(tmp_path: Path):
    write_npz(tmp_path / "a.npz", x=np.arange(5.0))
    assert np.array_equal(np.load(tmp_path / "a.npz")["x"], np.arange(5.0))


@dataclasses.dataclass
class _Inner:
    k: int = 3


@dataclasses.dataclass
class _Cfg:
    path: Path = Path("x/y")
    inner: _Inner = dataclasses.field(default_factory=_Inner)


def test_resolved_config_records_values_and_provenance(tmp_path: Path):
    path = write_resolved_config(_Cfg(), tmp_path)
    data = json.loads(path.read_text())
    assert data["config"] == {"path": "x/y", "inner": {"k": 3}}
    assert data["config_type"].endswith("_Cfg") and "tennislab_version" in data
