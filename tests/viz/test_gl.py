"""Headless GL backend choice: MUJOCO_GL respected, EGL then OSMesa, a clear error when none works."""

import pytest

from tennislab.errors import UserError
from tennislab.viz import gl


def _probe(results):
    calls = []

    def probe(name):
        calls.append(name)
        return results[name]

    return probe, calls


def test_set_mujoco_gl_is_respected_without_probing():
    env = {"MUJOCO_GL": "osmesa"}
    probe, calls = _probe({})
    assert gl.select_backend(env, probe) == "osmesa"
    assert calls == []
    assert env["PYOPENGL_PLATFORM"] == "osmesa"


def test_unsupported_mujoco_gl_is_a_user_error():
    with pytest.raises(UserError, match="MUJOCO_GL='vulkan'"):
        gl.select_backend({"MUJOCO_GL": "vulkan"}, _probe({})[0])


def test_egl_is_tried_first():
    env = {}
    probe, calls = _probe({"egl": None, "osmesa": None})
    assert gl.select_backend(env, probe) == "egl"
    assert calls == ["egl"]
    assert env == {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}


def test_falls_back_to_osmesa_when_egl_fails():
    env = {}
    probe, calls = _probe({"egl": "eglInitialize failed", "osmesa": None})
    assert gl.select_backend(env, probe) == "osmesa"
    assert calls == ["egl", "osmesa"]
    assert env["MUJOCO_GL"] == "osmesa"


def test_no_working_backend_names_each_failure_and_the_fix():
    env = {}
    probe, _ = _probe({"egl": "no EGL display", "osmesa": "libOSMesa.so not found"})
    with pytest.raises(UserError) as err:
        gl.select_backend(env, probe)
    message = str(err.value)
    assert "no EGL display" in message and "libOSMesa.so not found" in message and "libosmesa6" in message
    assert "MUJOCO_GL" not in env


def test_probe_accepts_this_process_backend_and_rejects_a_bogus_one():
    assert gl.probe(gl.backend()) is None
    assert gl.probe("no-such-backend") is not None


def test_a_context_that_cannot_be_made_is_a_user_error(monkeypatch):
    class Broken:
        def __init__(self, width, height):
            raise RuntimeError("eglInitialize() failed")

    monkeypatch.setattr(gl, "backend", lambda: "egl")
    monkeypatch.setattr(gl, "context_class", lambda name=None: Broken)
    with pytest.raises(UserError, match=r"MUJOCO_GL=egl \(eglInitialize\(\) failed\).*libegl1"):
        gl.create_context(16, 16)
