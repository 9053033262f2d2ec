"""DeepMind Control Suite backend: a ``dm_control.suite`` task as a Gymnasium env, through Shimmy.

Table kwargs: ``domain`` and ``task`` (``dm_control.suite.load`` arguments). dm_control's own time limit is turned off
(``time_limit=inf``): the registry's ``TimeLimit`` ends episodes after ``episode_env_steps`` simulator steps, so the
table is the one place that says how long an episode is (1000 for every benchmarking task, as in dm_control).
Seeding: ``reset(seed=s)`` re-seeds the task's ``RandomState`` (Shimmy), which draws the initial state.
``image_size`` is bounded by the model's offscreen framebuffer (``<visual><global offwidth offheight>``: 640x480 for
every suite domain but dog's 1920x1080): MuJoCo cannot render a larger frame.
"""

from __future__ import annotations

from resact_bench.envs.rendering import ensure_mujoco_gl

ensure_mujoco_gl()

from dm_control import suite  # noqa: E402
from shimmy.dm_control_compatibility import DmControlCompatibilityV0  # noqa: E402

from resact_bench.envs.backends import check_image_size, mark_gl_rendered, refuse_fork_after_gl_render  # noqa: E402
from resact_bench.errors import InvalidOverrideError  # noqa: E402

__all__ = ["make_env"]

_KWARGS = ("domain", "task")


def _check_domain_task(domain: str, task: str) -> None:
    if (domain, task) not in suite.ALL_TASKS:
        domains = sorted({d for d, _ in suite.ALL_TASKS})
        if domain not in domains:
            raise InvalidOverrideError(f"dm_control has no domain {domain!r}; domains are: {', '.join(domains)}")
        tasks = sorted(t for d, t in suite.ALL_TASKS if d == domain)
        raise InvalidOverrideError(
            f"dm_control domain {domain!r} has no task {task!r}; its tasks are: {', '.join(tasks)}"
        )


def _check_camera(physics, camera, domain: str) -> None:
    ncam = physics.model.ncam
    names = [physics.model.id2name(i, "camera") for i in range(ncam)]
    if isinstance(camera, str) and camera in names:
        return
    if isinstance(camera, int) and -1 <= camera < ncam:
        return
    raise InvalidOverrideError(
        f"camera {camera!r} does not exist in dm_control domain {domain!r}: use an id in -1..{ncam - 1} "
        f"(-1 is the free camera) or one of the names {names}"
    )


class _DmcPixels(DmControlCompatibilityV0):
    """Shimmy's env, its frames marked as MuJoCo GL renders (``backends.refuse_fork_after_gl_render``)."""

    def render(self):
        mark_gl_rendered()
        return super().render()


def _framebuffer_bound(physics, domain: str) -> tuple[int, str]:
    """The largest frame side the model renders, and why."""
    framebuffer = physics.model.vis.global_
    return min(framebuffer.offwidth, framebuffer.offheight), (
        f"the offscreen framebuffer of dm_control's {domain} model is {framebuffer.offwidth}x"
        f"{framebuffer.offheight}, and MuJoCo renders no larger frame"
    )


def image_size_bound(spec) -> tuple[int, str]:
    """``(largest image_size, why)`` for the task of ``spec``, from its model alone (nothing rendered): for the
    agents' early checks (``resact_bench.training.validate``), before any env is built."""
    domain, task = spec.kwargs["domain"], spec.kwargs["task"]
    _check_domain_task(domain, task)
    return _framebuffer_bound(suite.load(domain, task).physics, domain)


def make_env(spec) -> DmControlCompatibilityV0:
    """Build ``spec.kwargs['domain']/['task']`` rendering ``spec.image_size`` squares from ``spec.camera``."""
    unknown = set(spec.kwargs) - set(_KWARGS)
    if unknown or not set(_KWARGS) <= set(spec.kwargs):
        raise InvalidOverrideError(
            f"task {spec.name}: dmc kwargs take domain and task (dm_control.suite.load's), both required; "
            f"got {dict(spec.kwargs)}" + (f" (unknown: {sorted(unknown)})" if unknown else "")
        )
    refuse_fork_after_gl_render(spec)
    domain, task = spec.kwargs["domain"], spec.kwargs["task"]
    _check_domain_task(domain, task)
    env = suite.load(domain, task, task_kwargs={"time_limit": float("inf")})
    _check_camera(env.physics, spec.camera, domain)
    check_image_size(spec, *_framebuffer_bound(env.physics, domain))
    size = spec.image_size
    return _DmcPixels(
        env, render_mode="rgb_array", render_kwargs={"height": size, "width": size, "camera_id": spec.camera}
    )
