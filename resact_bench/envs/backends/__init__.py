"""Simulator backends: one module per simulator, each with ``make_env(spec)``.

``make_env`` returns the raw simulator as a Gymnasium env with ``render_mode="rgb_array"`` whose ``render()`` gives an
upright ``(image_size, image_size, 3)`` uint8 frame from ``spec.camera``; ``resact_bench.envs.registry.make`` adds the
common wrapper stack; the registry's ``_BACKEND_INSTALL`` names the pip command that installs each simulator. Every
``make_env`` refuses kwargs it does not know and an ``image_size`` above its bound, saying why (``check_image_size``).

- ``check_image_size(spec, limit, reason)``: the bound check, one message for every backend.
- ``mark_gl_rendered()`` / ``refuse_fork_after_gl_render(spec)``: MuJoCo's EGL and OSMesa contexts do not survive
  ``fork()``: a process forked after its parent rendered hangs at its first frame (an ``AsyncVectorEnv`` with the
  default ``fork`` start method hangs at ``reset``). The MuJoCo backends mark their first frame and refuse to build
  in such a child, with an error naming the start methods that work (``spawn``, ``forkserver``).
"""

from __future__ import annotations

import os

from resact_bench.errors import InvalidOverrideError, RenderingBackendError

__all__ = ["check_image_size", "mark_gl_rendered", "refuse_fork_after_gl_render"]

_GL_RENDERED_IN: int | None = None  # pid of the process that made a MuJoCo GL context (copied into forked children)


def check_image_size(spec, limit: int, reason: str) -> None:
    """Raise ``InvalidOverrideError`` if ``spec.image_size`` is above ``limit`` px; ``reason`` says why the bound."""
    if spec.image_size > limit:
        raise InvalidOverrideError(
            f"task {spec.name}: image_size {spec.image_size} is above the {spec.backend} backend's bound of {limit} px "
            f"({reason}); use image_size <= {limit}"
        )


def mark_gl_rendered() -> None:
    """Record that this process has rendered with a MuJoCo GL context (call before each frame; cheap)."""
    global _GL_RENDERED_IN
    if _GL_RENDERED_IN is None:
        _GL_RENDERED_IN = os.getpid()


def refuse_fork_after_gl_render(spec) -> None:
    """Raise ``RenderingBackendError`` in a process forked from one that had rendered with MuJoCo: it would hang."""
    if _GL_RENDERED_IN is not None and _GL_RENDERED_IN != os.getpid():
        raise RenderingBackendError(
            f"task {spec.name}: this process ({os.getpid()}) was forked from process {_GL_RENDERED_IN} after that one "
            "had rendered with MuJoCo; its OpenGL (EGL/OSMesa) context does not survive fork(), and the first frame "
            "here would hang forever. Start sub-processes with 'spawn' or 'forkserver' instead, e.g. "
            "gymnasium.vector.AsyncVectorEnv(env_fns, context='spawn') (training.evaluate.make_eval_env does), "
            "or multiprocessing.get_context('spawn')"
        )
