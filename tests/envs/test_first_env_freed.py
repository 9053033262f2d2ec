"""The first env a process makes is freed when its maker returns (resact_bench.envs.stored_import_errors): the
ImportErrors its simulator's packages keep no longer hold the first caller's frames, and with them the env."""

import subprocess
import sys
import textwrap

import pytest

import resact_bench as rb
from resact_bench.envs.stored_import_errors import forget_import_error_tracebacks
from resact_bench.errors import SimulatorNotInstalledError
from tests.conftest import REPO

FIRST_TASKS = ["dmc/cartpole_swingup", "metaworld/reach", "highway/carla_highway", "pybullet/panda_reach"]

SCRIPT = textwrap.dedent(
    """
    import gc, sys, weakref
    import resact_bench as rb

    if sys.argv[1] == "mine/cartpole":  # a backend of the user's own, a callable that imports dm_control when called
        def make_lazily(spec):
            from resact_bench.envs.backends import dmc

            return dmc.make_env(spec)

        rb.register_backend("mine_lazy", make_lazily)
        rb.register("mine/cartpole", backend="mine_lazy", kwargs={"domain": "cartpole", "task": "swingup"})

    def main():
        env = rb.make(sys.argv[1], image_size=16)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        return weakref.ref(env.unwrapped)

    ref = main()
    gc.collect()
    print("freed" if ref() is None else "kept alive")
    """
)


@pytest.mark.parametrize("task", [*FIRST_TASKS, "mine/cartpole"])
def test_the_first_env_a_process_makes_is_freed_when_its_maker_returns(task):
    try:
        rb.make(task if task in FIRST_TASKS else "dmc/cartpole_swingup", image_size=16).close()  # it is installed
    except SimulatorNotInstalledError as err:
        pytest.skip(str(err))
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, task], cwd=REPO, capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split()[-1:] == ["freed"], (done.stdout, done.stderr[-3000:])


def test_kept_import_errors_lose_their_tracebacks_not_their_messages():
    import types

    module = types.ModuleType("kept_errors")

    class NotInstalled:  # shimmy's NotInstallClass: a hint and the error it is raised from
        def __init__(self, err):
            self.import_exception = err

    NotInstalled.__module__ = module.__name__
    errors = []
    for name in ("missing_a", "missing_b"):
        try:
            try:
                raise KeyError(name)  # an error handled while the import failed: its traceback goes too
            except KeyError:
                __import__(name)
        except ImportError as err:
            errors.append(err)
    module.GYM_IMPORT_ERROR, module.Compat = errors[0], NotInstalled(errors[1])
    module.unrelated = ValueError("not an import error")
    try:
        raise module.unrelated
    except ValueError:
        pass
    assert forget_import_error_tracebacks([module, None]) == 2
    assert [err.__traceback__ for err in errors] == [None, None]
    assert [err.__context__.__traceback__ for err in errors] == [None, None]
    assert str(errors[0]) == "No module named 'missing_a'"
    assert module.unrelated.__traceback__ is not None  # only ImportErrors are touched
