"""The task registry: task tables as data, ``make()`` composing the wrapper stack, Gymnasium registration.

- ``TaskSpec``: everything that defines a task (backend, simulator kwargs, camera, action repeat, image size, frame
  stack, episode length in environment steps, group, the budgets the paper reports at, the normalising max score).
- ``load_table(path)``: registers every task of a TOML table (``envs/*.toml`` ship with the package; more can be
  loaded, or named in ``RESACT_BENCH_TABLES``, a ``os.pathsep``-separated list of files).
- ``register(name, backend=..., ...)`` / ``register_backend(name, factory)``: add tasks and simulators from Python.
- ``spec(name)``, ``list_tasks(suite=None, group=None)``, ``list_groups()``.
- ``resolve(name, **overrides)``: the spec a run uses, overrides applied and checked; ``make(name_or_spec, ...)``
  builds an env from a name (resolving it) or from such a spec, so a caller resolves once and hands the one spec to
  its envs and its run records.

Every task is also registered with Gymnasium as ``resact_bench/<suite>-<task>-v0``, so ``gymnasium.make`` works.
A name may carry the module that registers it, Gymnasium style: ``"my_pkg.tasks:mine/reach"`` imports
``my_pkg.tasks`` first, so agents run user tasks with ``--env my_pkg.tasks:mine/reach``.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import os
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

import gymnasium as gym
from gymnasium.wrappers import FrameStackObservation, ReshapeObservation, TimeLimit

from resact_bench.envs.stored_import_errors import forget_import_error_tracebacks
from resact_bench.envs.wrappers import (
    ActionRepeat,
    CheckAction,
    EnforceStepOrder,
    EnvStepCounter,
    NormalizeAction,
    PixelObservation,
    PreviousStep,
)
from resact_bench.errors import DuplicateTaskError, InvalidOverrideError, SimulatorNotInstalledError, UnknownTaskError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "TaskSpec",
    "make",
    "resolve",
    "spec",
    "register",
    "register_backend",
    "unregister",
    "load_table",
    "list_tasks",
    "list_groups",
    "gym_id",
    "OVERRIDABLE_FIELDS",
]

GYM_NAMESPACE = "resact_bench"


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One pixel task. Step counts are environment steps: simulator steps, action repeat included."""

    name: str
    """``<suite>/<task>``, e.g. ``dmc/finger_spin``."""
    backend: str
    """Simulator backend: a key of the backend registry (``dmc``, ``highway``, ``metaworld``, ``pybullet``, ...)."""
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Backend-specific arguments (dm_control domain and task, a Meta-World env name, ...)."""
    action_repeat: int = 1
    """Simulator steps per agent step."""
    image_size: int = 84
    """Side of the square rendered frame, in pixels."""
    frame_stack: int = 3
    """Frames stacked along the channel axis of the observation."""
    episode_env_steps: int = 1000
    """Episode length in simulator steps (the time limit; the episode truncates there)."""
    camera: int | str = 0
    """Camera id or name, in the backend's terms."""
    group: str | None = None
    """Benchmark group, e.g. ``common6`` or ``hard5``."""
    budgets: tuple[int, ...] = ()
    """Environment-step budgets at which the paper reports scores."""
    max_score: float | None = None
    """Best possible episode return, for normalised scores (DMC: 1000); None if unbounded."""
    paper_tables: tuple[str, ...] = ()
    """The paper tables this task appears in."""
    description: str = ""
    """One line for the task table."""

    @property
    def suite(self) -> str:
        return self.name.split("/", 1)[0]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready copy (for run records)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["kwargs"] = dict(self.kwargs)
        out["budgets"], out["paper_tables"] = list(self.budgets), list(self.paper_tables)
        return out

    def __reduce__(self) -> tuple[Any, ...]:
        # The read-only kwargs view does not pickle; a spec must, to reach subprocess envs and sweep workers.
        return _spec_from_dict, (self.to_dict(),)


def _spec_from_dict(fields: dict[str, Any]) -> TaskSpec:
    """The inverse of ``TaskSpec.to_dict`` for specs that were valid (unpickling)."""
    return TaskSpec(
        **{
            **fields,
            "kwargs": MappingProxyType(dict(fields["kwargs"])),
            "budgets": tuple(fields["budgets"]),
            "paper_tables": tuple(fields["paper_tables"]),
        }
    )


_FIELDS = {f.name: f for f in dataclasses.fields(TaskSpec)}
_TABLE_FIELDS = set(_FIELDS) - {"name", "backend"}
OVERRIDABLE_FIELDS = ("action_repeat", "image_size", "frame_stack", "episode_env_steps", "camera", "kwargs")
"""TaskSpec fields that ``resolve(name, **overrides)`` and ``make`` accept; ``previous_step`` is make's one other
keyword."""

_POSITIVE_INTS = ("action_repeat", "image_size", "frame_stack", "episode_env_steps")

# Backend name -> module path (imported on first use) or factory. Modules define make_env(spec).
_BACKENDS: dict[str, str | Callable[[TaskSpec], gym.Env]] = {
    "dmc": "resact_bench.envs.backends.dmc",
    "highway": "resact_bench.envs.backends.highway",
    "metaworld": "resact_bench.envs.backends.metaworld",
    "pybullet": "resact_bench.envs.backends.pybullet",
}
# Backend name -> the command that installs its simulator, named when it cannot be imported.
_BACKEND_INSTALL: dict[str, str | None] = {
    "dmc": "pip install resact-bench",
    "highway": 'pip install "resact-bench[highway]"',
    "metaworld": 'pip install "resact-bench[metaworld]"',
    "pybullet": 'pip install "resact-bench[pybullet]"',
}
# Backend name -> wrapper class adding info["episode_metrics"] (placed above the TimeLimit, so it sees truncation).
# Module backends declare theirs as EPISODE_METRICS.
_BACKEND_METRICS: dict[str, Callable[[gym.Env], gym.Env] | None] = {}
_TASKS: dict[str, TaskSpec] = {}


# ---------------------------------------------------------------------------------------------------------------------
# Validation


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_field(name: str, value: Any, where: str) -> Any:
    """Return ``value`` normalised for TaskSpec field ``name``, or raise saying what is allowed."""
    if name in _POSITIVE_INTS:
        if not _is_int(value) or value < 1:
            raise InvalidOverrideError(f"{where}: {name} must be an int >= 1, got {value!r}")
    elif name == "camera":
        if not (_is_int(value) or isinstance(value, str)):
            raise InvalidOverrideError(f"{where}: camera must be an int id or a str name, got {value!r}")
    elif name == "kwargs":
        if not isinstance(value, Mapping):
            raise InvalidOverrideError(f"{where}: kwargs must be a mapping of backend arguments, got {value!r}")
        value = dict(value)
    elif name in ("budgets", "paper_tables"):
        kind = int if name == "budgets" else str
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            raise InvalidOverrideError(f"{where}: {name} must be a list of {kind.__name__}, got {value!r}")
        value = tuple(value)
        if not all(_is_int(v) and v > 0 if kind is int else isinstance(v, str) for v in value):
            raise InvalidOverrideError(f"{where}: {name} must be a list of {kind.__name__}, got {list(value)!r}")
    elif name == "max_score":
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise InvalidOverrideError(f"{where}: max_score must be a number or absent, got {value!r}")
        value = None if value is None else float(value)
    elif name in ("group",):
        if value is not None and not isinstance(value, str):
            raise InvalidOverrideError(f"{where}: group must be a str, got {value!r}")
    elif name in ("description", "backend", "name"):
        if not isinstance(value, str):
            raise InvalidOverrideError(f"{where}: {name} must be a str, got {value!r}")
    return value


def _check_backend(name: str, backend: Any) -> None:
    if backend not in _BACKENDS:
        raise InvalidOverrideError(
            f"task {name}: unknown backend {backend!r}; backends are {sorted(_BACKENDS)} "
            "(add one with resact_bench.register_backend)"
        )


def _check_name(name: str) -> None:
    suite, sep, task = name.partition("/")
    if not (sep and suite and task) or "/" in task or ":" in name or any(c.isspace() for c in name):
        raise InvalidOverrideError(f"task name must look like '<suite>/<task>' (e.g. 'dmc/finger_spin'), got {name!r}")


# ---------------------------------------------------------------------------------------------------------------------
# Registration


def gym_id(name: str) -> str:
    """The Gymnasium id of a task: ``dmc/finger_spin`` -> ``resact_bench/dmc-finger_spin-v0``."""
    suite, _, task = name.partition("/")
    return f"{GYM_NAMESPACE}/{suite}-{task}-v0"


def register_backend(
    name: str,
    factory: str | Callable[[TaskSpec], gym.Env],
    extra: str | None = None,
    override: bool = False,
    episode_metrics: Callable[[gym.Env], gym.Env] | None = None,
) -> None:
    """Add a simulator backend: ``factory(spec)`` returns a Gymnasium env rendering rgb_array frames.

    ``factory`` may also be a module path whose module defines ``make_env(spec)`` (and optionally
    ``EPISODE_METRICS``). ``extra`` is the pip requirement that installs the simulator (e.g.
    ``"gymnasium[classic-control]"``): when the module cannot be imported, or the factory raises ImportError or
    Gymnasium's DependencyNotInstalled, ``make()`` raises ``SimulatorNotInstalledError`` naming ``pip install``
    with it. ``episode_metrics`` is a wrapper class (e.g. a subclass of
    ``resact_bench.envs.backends.metrics.EpisodeMetrics``) that ``make()`` places directly above the time limit, so it
    sees every simulator step and the end of every episode.
    """
    if name in _BACKENDS and not override:
        raise DuplicateTaskError(f"backend {name!r} is already registered; pass override=True to replace it")
    if not (callable(factory) or isinstance(factory, str)):
        raise TypeError(f"register_backend: factory must be a callable or a module path, got {factory!r}")
    _BACKENDS[name] = factory
    _BACKEND_INSTALL[name] = f'pip install "{extra}"' if extra else None
    _BACKEND_METRICS[name] = episode_metrics


def register(name: str, *, backend: str, override: bool = False, **fields: Any) -> TaskSpec:
    """Add a task from Python; ``fields`` are TaskSpec fields. Returns its spec.

    Example:
        >>> import resact_bench as rb
        >>> rb.register("mine/walker_stand", backend="dmc", kwargs={"domain": "walker", "task": "stand"},
        ...             action_repeat=2).name
        'mine/walker_stand'
        >>> rb.unregister("mine/walker_stand")
    """
    _check_name(name)
    _check_backend(name, backend)
    unknown = set(fields) - _TABLE_FIELDS
    if unknown:
        raise InvalidOverrideError(
            f"task {name}: unknown field(s) {sorted(unknown)}; allowed fields are {sorted(_TABLE_FIELDS)}"
        )
    if name in _TASKS and not override:
        raise DuplicateTaskError(f"task {name!r} is already registered; pass override=True to replace it")
    checked = {key: _check_field(key, value, f"task {name}") for key, value in fields.items()}
    task = TaskSpec(name=name, backend=backend, **checked)
    task = dataclasses.replace(task, kwargs=MappingProxyType(dict(task.kwargs)))
    _TASKS[name] = task
    gid = gym_id(name)
    gym.registry.pop(gid, None)
    gym.register(id=gid, entry_point="resact_bench.envs.registry:make", kwargs={"name": name})
    return task


def unregister(name: str) -> None:
    """Remove a task (tests and notebooks that register temporary tasks)."""
    if name not in _TASKS:
        raise _unknown(name)
    del _TASKS[name]
    gym.registry.pop(gym_id(name), None)


def load_table(path: str | os.PathLike, override: bool = False) -> list[str]:
    """Register every task of a TOML task table; return their names. See ``envs/dmc.toml`` for the format."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            table = tomllib.load(f)
    except FileNotFoundError:
        raise FileNotFoundError(f"task table {path} does not exist") from None
    except tomllib.TOMLDecodeError as err:
        raise InvalidOverrideError(f"task table {path} is not valid TOML: {err}") from None
    unknown = set(table) - {"suite", "defaults", "tasks"}
    if unknown or not isinstance(table.get("suite"), dict) or not isinstance(table.get("tasks"), dict):
        raise InvalidOverrideError(
            f"task table {path}: needs a [suite] table (name, backend), optional [defaults] and [tasks.<name>] "
            f"tables; unknown top-level keys: {sorted(unknown)}"
        )
    suite = table["suite"]
    if set(suite) - {"name", "backend", "description"} or "name" not in suite or "backend" not in suite:
        raise InvalidOverrideError(
            f"task table {path}: [suite] takes name, backend and description, got {sorted(suite)}"
        )
    defaults = table.get("defaults", {})
    names = []
    for key, entry in table["tasks"].items():
        fields = {**defaults, **entry}
        backend = fields.pop("backend", suite["backend"])
        name = f"{suite['name']}/{key}"
        try:
            register(name, backend=backend, override=override, **fields)
        except InvalidOverrideError as err:
            raise InvalidOverrideError(f"task table {path}: {err}") from None
        names.append(name)
    return names


def _load_builtin_tables() -> None:
    # Editable installs and checkouts read envs/ beside the package; wheels ship it as resact_bench.tables.
    checkout = Path(__file__).resolve().parents[2] / "envs"
    if checkout.is_dir():
        paths = sorted(checkout.glob("*.toml"))
    else:
        from importlib.resources import files

        paths = sorted(p for p in files("resact_bench.tables").iterdir() if p.name.endswith(".toml"))
    for path in paths:
        load_table(path)
    for extra in filter(None, os.environ.get("RESACT_BENCH_TABLES", "").split(os.pathsep)):
        load_table(extra, override=True)


# ---------------------------------------------------------------------------------------------------------------------
# Lookup


def _unknown(name: str) -> UnknownTaskError:
    close = difflib.get_close_matches(name, list(_TASKS), n=5, cutoff=0.6)
    if not close:  # same task in another suite, or a prefix of one
        tail = name.rpartition("/")[2]
        close = [n for n in _TASKS if n.endswith("/" + tail) or n.startswith(name)][:5]
    hint = f" Did you mean: {', '.join(close)}?" if close else ""
    return UnknownTaskError(
        f"unknown task {name!r}.{hint} List all with resact_bench.list_tasks() or `resact-bench tasks`."
    )


def spec(name: str) -> TaskSpec:
    """The TaskSpec of ``name``; ``"module:suite/task"`` imports ``module`` first (it may register the task)."""
    if not isinstance(name, str):
        raise TypeError(f"task name must be a str like 'dmc/finger_spin', got {name!r}")
    if ":" in name:
        module, _, name = name.partition(":")
        try:
            importlib.import_module(module)
        except ImportError as err:
            raise UnknownTaskError(f"could not import module {module!r} named in the task id: {err}") from err
    try:
        return _TASKS[name]
    except KeyError:
        raise _unknown(name) from None


def list_groups(suite: str | None = None) -> list[str]:
    """The benchmark groups (e.g. ``common6``), optionally of one suite."""
    return sorted({t.group for t in _TASKS.values() if t.group and (suite is None or t.suite == suite)})


def list_tasks(suite: str | None = None, group: str | None = None) -> list[str]:
    """Registered task names, in table order, optionally filtered by suite and group."""
    suites = sorted({t.suite for t in _TASKS.values()})
    if suite is not None and suite not in suites:
        raise UnknownTaskError(f"unknown suite {suite!r}; suites are: {', '.join(suites)}")
    if group is not None and group not in list_groups(suite):
        raise UnknownTaskError(f"unknown group {group!r}; groups are: {', '.join(list_groups(suite))}")
    return [
        t.name for t in _TASKS.values() if (suite is None or t.suite == suite) and (group is None or t.group == group)
    ]


def _backend(task: TaskSpec) -> tuple[Callable[[TaskSpec], gym.Env], Callable[[gym.Env], gym.Env] | None]:
    """The backend's env factory and its episode-metrics wrapper (None if it has none)."""
    factory = _BACKENDS[task.backend]
    if callable(factory):
        return factory, _BACKEND_METRICS.get(task.backend)
    try:
        module = importlib.import_module(factory)
    except ImportError as err:
        raise _not_installed(task, err) from err
    return module.make_env, getattr(module, "EPISODE_METRICS", None)


def _not_installed(task: TaskSpec, err: Exception) -> SimulatorNotInstalledError:
    """The error for a backend whose simulator (or a package it needs) could not be imported: what failed, and the
    command that installs it where the backend names one."""
    install = _BACKEND_INSTALL.get(task.backend)
    fix = f"Install it with: {install}" if install else "Install the package it names"
    return SimulatorNotInstalledError(
        f"task {task.name} needs the {task.backend} simulator, which could not be imported ({err}). {fix}"
    )


# ---------------------------------------------------------------------------------------------------------------------
# make


def _given(task: str | TaskSpec) -> TaskSpec:
    """The spec a name stands for, or a spec given directly, checked as ``register`` checks one: a spec built by hand
    fails here with a sentence, not inside a backend."""
    if not isinstance(task, (str, TaskSpec)):
        raise TypeError(
            f"task must be a name like 'dmc/finger_spin' or a TaskSpec (from resact_bench.resolve), got {task!r}"
        )
    if isinstance(task, str):
        return spec(task)
    _check_name(task.name)
    _check_backend(task.name, task.backend)
    where = f"task {task.name}"
    checked = {key: _check_field(key, getattr(task, key), where) for key in sorted(_TABLE_FIELDS)}
    return dataclasses.replace(task, **{**checked, "kwargs": MappingProxyType(checked["kwargs"])})


def _resolve(task: str | TaskSpec, overrides: Mapping[str, Any], caller: str, also_allowed: str = "") -> TaskSpec:
    """``resolve`` for ``caller`` (``make`` or ``resolve``), whose name starts every error."""
    task = _given(task)
    where = f"{caller}({task.name!r})"
    unknown = set(overrides) - set(OVERRIDABLE_FIELDS)
    if unknown:
        raise InvalidOverrideError(
            f"{where}: unknown override(s) {sorted(unknown)}; allowed are {list(OVERRIDABLE_FIELDS)}{also_allowed}"
        )
    checked = {key: _check_field(key, value, where) for key, value in overrides.items()}
    if "kwargs" in checked:
        checked["kwargs"] = MappingProxyType({**task.kwargs, **checked["kwargs"]})
    return dataclasses.replace(task, **checked)


def resolve(name: str | TaskSpec, **overrides: Any) -> TaskSpec:
    """The TaskSpec of task ``name`` (or of a spec) with ``overrides`` applied, checked as ``make`` checks them.

    Resolve once and hand the result to ``make`` (its envs) and to ``RunLogger`` (its ``task_spec``): what a run
    records is then by construction what its envs were built from. ``overrides`` are those ``make`` takes
    (``OVERRIDABLE_FIELDS``; ``kwargs`` are merged into the task's backend kwargs). The registered spec is unchanged.
    Raises ``UnknownTaskError`` for an unknown name and ``InvalidOverrideError`` for a bad override, each saying what
    is allowed; backend-specific limits (image size bounds, cameras, backend kwargs) are checked when ``make`` builds
    the env.

    Example:
        >>> import resact_bench as rb
        >>> task = rb.resolve("dmc/cartpole_swingup", image_size=32)
        >>> task.image_size, rb.spec("dmc/cartpole_swingup").image_size
        (32, 84)
        >>> rb.make(task).observation_space.shape
        (9, 32, 32)
    """
    return _resolve(name, overrides, "resolve")


def make(
    name: str | TaskSpec, *, previous_step: bool = False, render_mode: str | None = "rgb_array", **overrides: Any
) -> gym.Env:
    """Build task ``name`` (a task name, or a ``TaskSpec`` from ``resolve``) as a Gymnasium env of stacked uint8
    channel-first frames.

    Stack, from the simulator up: backend env -> ``TimeLimit`` (``episode_env_steps``) -> the backend's episode-metrics
    wrapper, if it has one (``info["episode_metrics"]`` at the end of each episode) -> ``EnvStepCounter`` ->
    ``NormalizeAction`` ([-1, 1]; finite values outside are clipped) -> ``ActionRepeat`` -> ``PixelObservation`` ->
    ``FrameStackObservation`` + ``ReshapeObservation`` (``(3 * frame_stack, H, W)``, padded at reset with the reset
    frame) -> ``PreviousStep`` when ``previous_step=True`` (observation becomes a Dict with ``pixels``,
    ``prev_pixels``, ``prev_action``) -> ``CheckAction`` (NaN, infinity or a wrong shape raise ``InvalidActionError``
    before the simulator sees them) -> ``EnforceStepOrder`` (``step()`` before ``reset()``, after the episode ended or
    after ``close()`` raise ``ResetNeededError`` / ``ClosedEnvError``).

    ``overrides`` replace TaskSpec fields for this env (through ``resolve``, on top of a given spec too):
    ``action_repeat``, ``image_size`` (each backend has an upper bound, and says why), ``frame_stack``,
    ``episode_env_steps``, ``camera``, ``kwargs`` (merged into the backend kwargs; each backend refuses keys it does
    not know). ``make(rb.resolve(name, **overrides))`` builds the same env as ``make(name, **overrides)``.
    ``render_mode`` is for ``gymnasium.make``: ``"rgb_array"`` (``env.render()`` gives the simulator's latest
    ``(H, W, 3)`` frame), the only mode, as the observations are those frames; None means the same.

    Example:
        >>> import resact_bench as rb
        >>> env = rb.make("dmc/cartpole_swingup", image_size=32)
        >>> env.observation_space.shape, env.action_space
        ((9, 32, 32), Box(-1.0, 1.0, (1,), float32))
    """
    if not isinstance(previous_step, bool):
        raise InvalidOverrideError(f"make: previous_step must be a bool, got {previous_step!r}")
    if render_mode not in ("rgb_array", None):
        shown = name.name if isinstance(name, TaskSpec) else name
        raise InvalidOverrideError(
            f"make({shown!r}): render_mode must be 'rgb_array' (or None, the same), got {render_mode!r}: a pixel task "
            "renders its observations offscreen; show env.render()'s frames yourself to watch it"
        )
    task = _resolve(name, overrides, "make", " and previous_step")

    before = set(sys.modules)
    try:
        factory, episode_metrics = _backend(task)
        env = factory(task)
    except SimulatorNotInstalledError:
        raise
    except (ImportError, gym.error.DependencyNotInstalled) as err:  # a package the factory imports when it builds
        raise _not_installed(task, err) from err
    except TypeError as err:
        raise TypeError(
            f"backend {task.backend!r} failed to build {task.name} with kwargs {dict(task.kwargs)}: {err}"
        ) from err
    finally:
        # what the backend's module or its factory first imported: the ImportErrors those packages keep would keep
        # this call's callers, and the env they make, alive till exit
        forget_import_error_tracebacks(sys.modules.get(module) for module in set(sys.modules) - before)
    env = TimeLimit(env, max_episode_steps=task.episode_env_steps)
    if episode_metrics is not None:
        env = episode_metrics(env)
    env = EnvStepCounter(env)
    env = NormalizeAction(env)
    env = ActionRepeat(env, task.action_repeat)
    env = PixelObservation(env, task.image_size, task.image_size)
    env = FrameStackObservation(env, task.frame_stack, padding_type="reset")
    env = ReshapeObservation(env, (3 * task.frame_stack, task.image_size, task.image_size))
    if previous_step:
        env = PreviousStep(env)
    env = CheckAction(env)
    env = EnforceStepOrder(env)
    env.metadata = {**env.metadata, "render_modes": ["rgb_array"]}  # the backend's other modes are not offered here
    env.task_spec = task  # the resolved spec, overrides applied; read by run records
    return env


_load_builtin_tables()  # the built-in suites and $RESACT_BENCH_TABLES, once, when the registry is first imported
