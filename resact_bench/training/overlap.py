"""Environment stepping in a background thread, so that rendering overlaps with the learner's update.

- ``BackgroundStepper``: owns one env on a worker thread; ``step_async(action)`` starts ``env.step`` there and returns
  at once, ``step_wait()`` returns its result (or re-raises its exception with the env's traceback).

Why a thread and not a process: the frames stay in this process (no pickling of 9x84x84 stacks), and both halves
release the GIL where the time goes. A torch update spends it in ATen kernels, which run without the GIL; MuJoCo's
physics and rendering calls run in C with the GIL released too (``benchmarks/bench.py --sections overlap`` measures
it: a Python thread keeps running while another renders). What still serialises is the Python glue between kernels,
and, on a CPU, the cores themselves: on 2 cores, llvmpipe's rasteriser threads and torch's intra-op threads compete.

The one-step lag. The sequential loop (the agents' default, ``--no-overlap``) does, at agent step ``t``::

    a_t = act(o_t)            # parameters theta_t
    o_{t+1} = env.step(a_t)   # render
    buffer.add(t)             # transition t
    update(buffer.sample())   # theta_{t+1}: may sample transition t

With the stepper (the agents' ``--overlap``) the update runs while ``o_{t+1}`` is rendered, so it cannot
sample transition ``t``::

    a_t = act(o_t)            # parameters theta_t (the same as above)
    stepper.step_async(a_t)   # render starts on the worker thread
    update(buffer.sample())   # theta_{t+1}: samples transitions up to t - 1
    o_{t+1} = stepper.step_wait()
    buffer.add(t)             # transition t is sampled from the next update on

Every update therefore sees the buffer one transition older than in the sequential loop; equivalently the policy
acting at step ``t + 1`` has learned from transitions up to ``t - 1`` instead of ``t``. This is the usual actor-learner
trade-off (Ape-X, IMPALA and SEED RL let the actor run many updates behind; here the lag is bounded at one step), and
it is small for off-policy SAC: after the 10k-step warm-up a batch of 128 drawn uniformly from >= 2,500 transitions
contains the newest one with probability < 5% anyway, and the action is still chosen with the freshest parameters.
The update count is the same in both loops; only the first step, with nothing to sample yet, updates after its env
step (``tests/agents/test_loop_options.py``). Measured, though: on the learning check's short pixel-SAC run (4,000 env
steps, 5 seeds each, ``benchmarks/README.md``) the runs with overlap learned less on average than those without. Five
noisy seeds cannot separate that from chance (overlap changes every batch drawn, so its runs are other random streams),
but it is why the agents keep the sequential loop by default. The agents' training env always lives on the stepper's
thread, so ``--overlap`` and ``--no-overlap`` render in the same place.

Threading rules. Every call on the env (build, reset, step, close, any attribute) runs on the one worker thread.
That matters for OpenGL: dm_control binds its EGL context to the thread that first renders, and refuses to make it
current on another ("this context is already current on another thread"); Gymnasium's MuJoCo renderer (Meta-World)
is similar. So pass a factory (``BackgroundStepper(lambda: rb.make(...))``) to build the env on the worker, or an env
that has not rendered yet (not reset) on another thread.
"""

from __future__ import annotations

import concurrent.futures
import threading
from collections.abc import Callable
from typing import Any

import gymnasium as gym

__all__ = ["BackgroundStepper"]


class BackgroundStepper:
    """Run one Gymnasium env on a dedicated worker thread; ``step_async`` / ``step_wait`` split ``env.step``.

    Args:
        env: A Gymnasium env, or a callable returning one (built on the worker thread: the safe choice for envs that
            render with OpenGL; see the module docstring). The stepper owns it and closes it in ``close()``.
        name: The worker thread's name (shows in tracebacks and profilers).

    At most one call is in flight: ``step_async`` while a step is pending raises ``RuntimeError``, as does
    ``step_wait`` with none pending. ``reset``, ``call`` and ``close`` wait for a pending step first. An exception
    raised by the env on the worker is re-raised by ``step_wait`` (or ``reset``, ``call``) in the caller, unchanged
    and with the env's frames in its traceback, plus a note naming the worker thread; the stepper stays usable.

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> with BackgroundStepper(lambda: gym.make("Pendulum-v1")) as stepper:
        ...     obs, info = stepper.reset(seed=0)
        ...     stepper.step_async(np.zeros(1, np.float32))   # env.step runs on the worker thread ...
        ...     # ... while this thread does the learner's update
        ...     obs, reward, terminated, truncated, info = stepper.step_wait()
        ...     obs.shape, stepper.observation_space.shape
        ((3,), (3,))
    """

    def __init__(self, env: gym.Env | Callable[[], gym.Env], name: str = "BackgroundStepper") -> None:
        if not (isinstance(env, gym.Env) or callable(env)):
            raise TypeError(
                f"BackgroundStepper: env must be a gymnasium.Env or a callable returning one, got {type(env).__name__}"
            )
        if not isinstance(name, str):
            raise TypeError(f"BackgroundStepper: name must be a str, got {type(name).__name__} {name!r}")
        self._executor = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix=name)
        self._name = name
        self._pending: concurrent.futures.Future | None = None
        self._closed = False
        self._lock = threading.Lock()  # guards _pending and _closed against two caller threads
        self._worker_thread: threading.Thread | None = None
        self._env: gym.Env | None = None

        def build() -> gym.Env:
            self._worker_thread = threading.current_thread()
            built = env if isinstance(env, gym.Env) else env()
            if not isinstance(built, gym.Env):
                raise TypeError(
                    f"BackgroundStepper: the env factory returned {type(built).__name__}, not a gymnasium.Env"
                )
            return built

        try:
            self._env = self._result(self._executor.submit(build), "building the env")
        except BaseException:
            self._executor.shutdown(wait=True)
            self._closed = True
            raise
        # Spaces and spec are plain data, safe to read from any thread.
        self.observation_space = self._env.observation_space
        self.action_space = self._env.action_space
        self.spec = self._env.spec

    # ---- plumbing ------------------------------------------------------------------------------------------------

    def _result(self, future: concurrent.futures.Future, what: str) -> Any:
        """The future's value; its exception re-raised as is (traceback from the worker) with a note."""
        try:
            return future.result()
        except BaseException as err:
            if hasattr(err, "add_note"):  # Python >= 3.11
                err.add_note(f"(raised on {self._name}'s worker thread while {what})")
                if "current on another thread" in str(err):  # dm_control's EGL context, bound to its first thread
                    err.add_note(
                        "The env rendered on another thread before it was handed over: build it on the worker with "
                        "BackgroundStepper(lambda: rb.make(...)) instead of passing an env that was already reset."
                    )
            raise

    def _check_open(self, method: str) -> None:
        if self._closed:
            raise RuntimeError(f"BackgroundStepper.{method}(): the stepper is closed")

    def _drain(self) -> None:
        """Wait for a pending step and drop its result (used before reset, call and close)."""
        pending, self._pending = self._pending, None
        if pending is not None:
            concurrent.futures.wait([pending])

    @property
    def env(self) -> gym.Env:
        """The env itself. Touch it only through ``call`` (on the worker thread) unless you know it is thread-safe."""
        return self._env

    @property
    def pending(self) -> bool:
        """Whether a ``step_async`` awaits its ``step_wait``."""
        return self._pending is not None

    @property
    def worker_thread(self) -> threading.Thread | None:
        """The thread that owns the env."""
        return self._worker_thread

    # ---- the env API ---------------------------------------------------------------------------------------------

    def step_async(self, action: Any) -> None:
        """Start ``env.step(action)`` on the worker thread and return immediately.

        The action is used as given, not copied: do not modify it in place before ``step_wait`` returns.
        """
        with self._lock:
            self._check_open("step_async")
            if self._pending is not None:
                raise RuntimeError(
                    "BackgroundStepper.step_async(): a step is already pending; call step_wait() before the next "
                    "step_async()"
                )
            self._pending = self._executor.submit(self._env.step, action)

    def step_wait(self, timeout: float | None = None) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """The ``(obs, reward, terminated, truncated, info)`` of the pending step, waiting for it if needed.

        Raises:
            RuntimeError: no step is pending, or the stepper is closed.
            TimeoutError: ``timeout`` seconds passed first (the step stays pending; call again).
            Exception: whatever ``env.step`` raised on the worker, with its traceback.
        """
        with self._lock:
            self._check_open("step_wait")
            if self._pending is None:
                raise RuntimeError("BackgroundStepper.step_wait(): no step is pending; call step_async(action) first")
            future = self._pending
        done, _ = concurrent.futures.wait([future], timeout=timeout)
        if not done:
            raise TimeoutError(f"BackgroundStepper.step_wait(): env.step did not finish within {timeout} s")
        with self._lock:
            self._pending = None
        return self._result(future, "running env.step(action)")

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """``step_async(action)`` then ``step_wait()``: a synchronous step, still on the worker thread."""
        self.step_async(action)
        return self.step_wait()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """``env.reset(seed=seed, options=options)`` on the worker thread (after any pending step, whose result is
        dropped)."""
        with self._lock:
            self._check_open("reset")
            self._drain()
            future = self._executor.submit(self._env.reset, seed=seed, options=options)
        return self._result(future, "running env.reset()")

    def call(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """``fn(env, *args, **kwargs)`` on the worker thread, e.g. ``stepper.call(lambda env: env.render())``."""
        with self._lock:
            self._check_open("call")
            self._drain()
            future = self._executor.submit(fn, self._env, *args, **kwargs)
        return self._result(future, f"running call({getattr(fn, '__name__', fn)!r})")

    def close(self) -> None:
        """Wait for a pending step, close the env on the worker thread, stop the thread. Idempotent.

        An exception from ``env.close()`` is re-raised after the thread has stopped.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._drain()
            future = self._executor.submit(self._env.close)
        try:
            self._result(future, "running env.close()")
        finally:
            self._executor.shutdown(wait=True)

    def __enter__(self) -> BackgroundStepper:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else ("step pending" if self.pending else "idle")
        return f"BackgroundStepper({self._env!r}, {state})"
