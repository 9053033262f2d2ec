"""Headless OpenGL for MuJoCo: pick a backend that works before MuJoCo is imported.

MuJoCo (and dm_control, and Gymnasium's MuJoCo renderer) read ``MUJOCO_GL`` once, at import. Left unset they try GLFW,
which needs a display and fails on servers with an X11 traceback. ``ensure_mujoco_gl()`` settles it first:

- ``MUJOCO_GL`` set by the user: respected (``glfw`` without a display is refused with advice).
- unset: EGL, then OSMesa, each probed in a short subprocess (a failed GL start can abort a process); the first that
  renders is exported to ``MUJOCO_GL`` and ``PYOPENGL_PLATFORM``, so child processes inherit it, and said on stderr.
- none works: ``RenderingBackendError`` naming the system packages to install.

- ``ensure_mujoco_gl()``: choose (once per process) and return the backend name.
- ``SYSTEM_PACKAGES``: the Debian/Ubuntu packages each headless backend needs.
"""

from __future__ import annotations

import os
import subprocess
import sys

from resact_bench.errors import RenderingBackendError

__all__ = ["ensure_mujoco_gl", "SYSTEM_PACKAGES", "HEADLESS_BACKENDS"]

# Tried in this order when MUJOCO_GL is unset: EGL is faster than OSMesa (OSMesa measured 5-20% slower on CPU-only
# machines).
HEADLESS_BACKENDS = ("egl", "osmesa")

SYSTEM_PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0", "osmesa": "libosmesa6"}

_PROBE = "import mujoco; ctx = mujoco.GLContext(8, 8); ctx.make_current(); ctx.free()"
_chosen: str | None = None


def _probe(backend: str) -> str | None:
    """Return None if ``backend`` can make a GL context in a fresh process, else the tail of its error."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        return "timed out after 60 s"
    if proc.returncode == 0:
        return None
    lines = (proc.stderr or proc.stdout).strip().splitlines()
    return lines[-1] if lines else f"exit code {proc.returncode}"


def ensure_mujoco_gl() -> str:
    """Make sure MuJoCo will render headless; return the backend in use (``egl``, ``osmesa``, ...).

    Call before the first import of ``mujoco``/``dm_control``. If MuJoCo is already imported the choice is no longer
    ours: the current value is returned as it is.
    """
    global _chosen
    if _chosen is not None:
        return _chosen
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if requested:
        if requested == "glfw" and not has_display:
            raise RenderingBackendError(
                "MUJOCO_GL=glfw needs a display, and neither DISPLAY nor WAYLAND_DISPLAY is set. "
                "Unset MUJOCO_GL (resact-bench then picks EGL or OSMesa) or set MUJOCO_GL=egl or MUJOCO_GL=osmesa."
            )
        _chosen = requested
        return _chosen
    if "mujoco" in sys.modules:  # imported with MUJOCO_GL unset: it fell back to GLFW, which needs a display
        if not has_display:
            raise RenderingBackendError(
                "mujoco (or dm_control) was imported before resact_bench could choose a headless OpenGL backend, so it "
                "uses GLFW, which needs a display. Set MUJOCO_GL=egl (or osmesa) in the environment, or call "
                "resact_bench.envs.rendering.ensure_mujoco_gl() before importing mujoco or dm_control."
            )
        _chosen = "glfw"
        return _chosen
    errors = {}
    for backend in HEADLESS_BACKENDS:
        error = _probe(backend)
        if error is None:
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            print(f"resact_bench: MUJOCO_GL was unset; rendering headless with {backend}", file=sys.stderr)
            _chosen = backend
            return _chosen
        errors[backend] = error
    tried = "; ".join(f"{name}: {err}" for name, err in errors.items())
    raise RenderingBackendError(
        f"No headless OpenGL backend works for MuJoCo (tried {tried}). Install the system packages, e.g. "
        f"`apt-get install -y {SYSTEM_PACKAGES['egl']}` for EGL or `apt-get install -y {SYSTEM_PACKAGES['osmesa']}` "
        "for OSMesa, or set MUJOCO_GL to a backend that works on this machine."
    )
