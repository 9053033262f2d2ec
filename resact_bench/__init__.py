"""resact-bench: pixel-based continuous-control tasks and agents around ResAct (Residual Action Learning +
Observation Difference Learning).

    >>> import resact_bench as rb
    >>> "dmc/finger_spin" in rb.list_tasks(group="common6")
    True

- ``make(name, previous_step=False, **overrides)``: a task as a Gymnasium env of stacked uint8 frames.
- ``resolve(name, **overrides)``: the task's ``TaskSpec`` with the overrides applied and checked; ``make(spec)``
  builds from it, so one resolved spec serves a run's envs and its records.
- ``list_tasks(suite=None, group=None)``, ``list_groups()``, ``spec(name)``: the registry.
- ``register(name, backend=..., **fields)``, ``register_backend(name, factory)``, ``load_table(path)``: add your own.
"""

from importlib import import_module

__version__ = "0.1.0"

# The registry's names, loaded on first use (PEP 562): ``import resact_bench.perf.threads``, an agent's first line,
# must not pay for gymnasium and the task tables.
_REGISTRY_NAMES = (
    "TaskSpec",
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
)

__all__ = ["errors", *_REGISTRY_NAMES]


def __getattr__(name: str):
    if name == "errors":
        value = import_module("resact_bench.errors")
        globals()[name] = value
        return value
    if name in _REGISTRY_NAMES:
        value = getattr(import_module("resact_bench.envs.registry"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'resact_bench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_REGISTRY_NAMES})
