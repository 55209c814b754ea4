"""Pick a headless OpenGL backend for MuJoCo: MUJOCO_GL if set, else EGL, else OSMesa.

MuJoCo's Python package and PyOpenGL fix their backend when first imported (MUJOCO_GL,
PYOPENGL_PLATFORM), and a failed EGL attempt can leave PyOpenGL bound to EGL. So each candidate
is probed in a short subprocess, and only the one that works is set in this process's
environment; the renderer then creates that backend's context class directly, which works even
when `mujoco` was imported earlier with no MUJOCO_GL set.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from typing import Callable, MutableMapping

from tennislab.errors import UserError

CANDIDATES = ("egl", "osmesa")
SUPPORTED = CANDIDATES + ("glfw",)
INSTALL_HINT = "install libegl1 (EGL, GPU or Mesa) or libosmesa6 (software), e.g. `apt-get install libegl1 libosmesa6`"

# Creates a tiny context in a fresh interpreter: exit status 0 when the backend works.
_PROBE = """
import sys
from tennislab.viz.gl import context_class
ctx = context_class(sys.argv[1])(16, 16)
ctx.make_current()
ctx.free()
"""


def probe(backend: str, timeout_s: float = 60.0) -> str | None:
    """None when `backend` can create an OpenGL context here, else the reason it cannot."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        result = subprocess.run([sys.executable, "-c", _PROBE, backend], env=env, capture_output=True,
                                text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout_s:.0f} s"
    if result.returncode == 0:
        return None
    lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
    return lines[-1] if lines else f"exit status {result.returncode}"


def select_backend(environ: MutableMapping[str, str] | None = None,
                   probe_fn: Callable[[str], str | None] = probe) -> str:
    """The backend to render with; sets MUJOCO_GL (and PYOPENGL_PLATFORM) in `environ`.

    A MUJOCO_GL already set is respected without probing (it must name a backend we support).
    """
    environ = os.environ if environ is None else environ
    chosen = environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        if chosen not in SUPPORTED:
            raise UserError(f"MUJOCO_GL={chosen!r} is not a supported backend (use one of {', '.join(SUPPORTED)})")
    else:
        failures = {}
        for candidate in CANDIDATES:
            reason = probe_fn(candidate)
            if reason is None:
                chosen = candidate
                break
            failures[candidate] = reason
        else:
            details = "; ".join(f"{name}: {why}" for name, why in failures.items())
            raise UserError(f"no headless OpenGL backend works ({details}); {INSTALL_HINT}, or set MUJOCO_GL")
        environ["MUJOCO_GL"] = chosen
    if chosen in CANDIDATES:
        environ.setdefault("PYOPENGL_PLATFORM", chosen)
    return chosen


@functools.cache
def backend() -> str:
    """The backend of this process, chosen once."""
    return select_backend()


def context_class(name: str | None = None) -> type:
    """MuJoCo's GLContext class for backend `name` (default: this process's backend)."""
    name = name or backend()
    try:
        if name == "egl":
            from mujoco.egl import GLContext
        elif name == "osmesa":
            from mujoco.osmesa import GLContext
        elif name == "glfw":
            from mujoco.glfw import GLContext
        else:
            raise UserError(f"unknown OpenGL backend {name!r} (use one of {', '.join(SUPPORTED)})")
    except ImportError as err:
        raise UserError(f"cannot load the {name} OpenGL backend ({err}); {INSTALL_HINT}") from err
    return GLContext


def create_context(width: int, height: int):
    """A current OpenGL context of at least width x height, with failures as a UserError."""
    name = backend()
    try:
        ctx = context_class(name)(width, height)
        ctx.make_current()
    except UserError:
        raise
    except Exception as err:  # backends raise RuntimeError, OSError, ctypes and PyOpenGL errors
        raise UserError(f"cannot create an OpenGL context with MUJOCO_GL={name} ({err}); {INSTALL_HINT}") from err
    return ctx
