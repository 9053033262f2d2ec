"""Headless GL selection: MUJOCO_GL respected, EGL/OSMesa probed, a clear error when none works."""

import os
import re
import subprocess
import sys

import pytest

from resact_bench.envs import rendering
from resact_bench.errors import RenderingBackendError


@pytest.fixture
def fresh_choice(monkeypatch):
    monkeypatch.setattr(rendering, "_chosen", None)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.delitem(sys.modules, "mujoco", raising=False)


def test_no_backend_names_the_system_packages(fresh_choice, monkeypatch):
    monkeypatch.setattr(rendering, "_probe", lambda backend: f"{backend} broke")
    with pytest.raises(
        RenderingBackendError,
        match=re.escape(
            "No headless OpenGL backend works for MuJoCo (tried egl: egl broke; osmesa: osmesa broke). Install the "
            "system packages, e.g. `apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0` for EGL or "
            "`apt-get install -y libosmesa6` for OSMesa"
        ),
    ):
        rendering.ensure_mujoco_gl()


def test_falls_back_to_osmesa(fresh_choice, monkeypatch, capsys):
    monkeypatch.setattr(rendering, "_probe", lambda backend: None if backend == "osmesa" else "no EGL device")
    assert rendering.ensure_mujoco_gl() == "osmesa"
    assert os.environ["MUJOCO_GL"] == "osmesa"
    assert "rendering headless with osmesa" in capsys.readouterr().err


def test_glfw_without_display_is_refused(fresh_choice, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RenderingBackendError, match=re.escape("MUJOCO_GL=glfw needs a display")):
        rendering.ensure_mujoco_gl()


def test_a_real_probe_of_this_machine_finds_a_backend():
    assert rendering._probe("egl") is None or rendering._probe("osmesa") is None


def test_unset_mujoco_gl_picks_and_says_which():
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "import resact_bench as rb; print(rb.make('dmc/cartpole_swingup', image_size=8)"
            ".reset(seed=0)[0].max() > 0)",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "True"
    assert re.search(r"MUJOCO_GL was unset; rendering headless with (egl|osmesa)", proc.stderr)


def test_mujoco_imported_first_without_display_is_explained(fresh_choice, monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", object())
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(
        RenderingBackendError,
        match=re.escape(
            "mujoco (or dm_control) was imported before resact_bench could choose a headless OpenGL backend"
        ),
    ):
        rendering.ensure_mujoco_gl()
