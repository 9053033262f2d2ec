"""resact-bench: pixel-based continuous-control tasks and agents around ResAct (Residual Action + Observation Difference Learning).

    >>> import resact_bench as rb
    >>> "dmc/finger_spin" in rb.list_tasks(group="common6")
    True

- ``make(name, previous_step=False, **overrides)``: a task as a Gymnasium env of stacked uint8 frames.
- ``resolve(name, **overrides)``: the task's ``TaskSpec`` with the overrides applied and checked; ``make(spec)``
  builds from it, so one resolved spec serves a run's envs and its records.
- ``list_tasks(suite=None, group=None)``, ``list_groups()``, ``spec(name)``: the registry.
- ``register(name, backend=..., **fields)``, ``register_backend(name, factory)``, ``load_table(path)``: add your own.
"""

from resact_bench import errors
from resact_bench.registry import (
    TaskSpec,
    gym_id,
    list_groups,
    list_tasks,
    load_table,
    make,
    register,
    register_backend,
    resolve,
    spec,
    unregister,
)

__version__ = "0.1.0"

__all__ = [
    "TaskSpec",
    "errors",
    "gym_id",
    "list_groups",
    "list_tasks",
    "load_table",
    "make",
    "register",
    "register_backend",
    "resolve",
    "spec",
    "unregister",
]

from resact_bench.registry import _load_builtin_tables  # noqa: E402

_load_builtin_tables()
