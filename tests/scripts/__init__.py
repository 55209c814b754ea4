"""Tests of the measurement scripts in scripts/, loaded as modules by `load_script`."""

import importlib.util

from tests.conftest import REPO


def load_script(name: str):
    """scripts/NAME.py as a module (scripts are not a package)."""
    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
