"""Tests of BackgroundStepper: the same stream as env.step, every env call on one worker thread, real overlap,
exceptions re-raised with the env's traceback, protocol errors and shutdown."""

from __future__ import annotations

import re
import threading
import traceback

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from resact_bench.training.overlap import BackgroundStepper


class CountingEnv(gym.Env):
    """Observation = [seed-derived start + step index, last action]; records the thread of every call.

    ``gate``: an Event that ``step`` waits for (so a test can prove the step runs while the caller goes on).
    ``fail_at``: the step index at which ``step`` raises ``ValueError`` from ``_explode``.
    """

    observation_space = spaces.Box(-1e6, 1e6, (2,), np.float64)
    action_space = spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, gate: threading.Event | None = None, fail_at: int | None = None):
        self.gate, self.fail_at = gate, fail_at
        self.threads: list[tuple[str, threading.Thread]] = [("init", threading.current_thread())]
        self.closed = False
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.threads.append(("reset", threading.current_thread()))
        self.start, self.t = float(self.np_random.integers(100)), 0
        return np.array([self.start, 0.0]), {}

    def step(self, action):
        self.threads.append(("step", threading.current_thread()))
        if self.gate is not None:
            assert self.gate.wait(timeout=10), "the caller never opened the gate"
        self.t += 1
        if self.t == self.fail_at:
            _explode(self.t)
        return np.array([self.start + self.t, float(action[0])]), float(self.t), False, self.t >= 5, {"t": self.t}

    def close(self):
        self.threads.append(("close", threading.current_thread()))
        self.closed = True


def _explode(t):
    raise ValueError(f"simulator blew up at step {t}")


def actions(n=7, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1, 1, 1).astype(np.float32) for _ in range(n)]


def test_same_stream_as_env_step():
    plain = CountingEnv()
    expected = [plain.reset(seed=3)]
    with BackgroundStepper(CountingEnv) as stepper:
        got = [stepper.reset(seed=3)]
        for a in actions():
            expected.append(plain.step(a))
            stepper.step_async(a)
            assert stepper.pending
            got.append(stepper.step_wait())
            assert not stepper.pending
        got.append(stepper.step(a))  # the synchronous form
        expected.append(plain.step(a))
    for e, g in zip(expected, got, strict=True):
        assert len(e) == len(g)
        for x, y in zip(e, g):
            np.testing.assert_equal(x, y)


def test_every_env_call_runs_on_the_worker_thread():
    stepper = BackgroundStepper(CountingEnv)
    env = stepper.env
    stepper.reset(seed=0)
    stepper.step(np.zeros(1, np.float32))
    assert stepper.call(lambda e, k: (e.t, k), k=4) == (1, 4)
    stepper.close()
    assert env.closed and [name for name, _ in env.threads] == ["init", "reset", "step", "close"]
    assert {thread for _, thread in env.threads} == {stepper.worker_thread}
    assert stepper.worker_thread is not threading.current_thread() and not stepper.worker_thread.is_alive()


def test_step_runs_while_the_caller_works():
    gate = threading.Event()
    with BackgroundStepper(lambda: CountingEnv(gate=gate)) as stepper:
        stepper.reset(seed=0)
        stepper.step_async(np.zeros(1, np.float32))  # returns although the step cannot finish yet ...
        with pytest.raises(TimeoutError, match="did not finish within 0.05 s"):
            stepper.step_wait(timeout=0.05)
        assert stepper.pending  # ... still pending after the timeout
        gate.set()  # the "learner" is done: now the step may finish
        assert stepper.step_wait()[4] == {"t": 1}


def test_env_exception_is_reraised_with_the_env_traceback_and_the_stepper_stays_usable():
    with BackgroundStepper(lambda: CountingEnv(fail_at=2)) as stepper:
        stepper.reset(seed=0)
        stepper.step(np.zeros(1, np.float32))
        stepper.step_async(np.zeros(1, np.float32))
        with pytest.raises(ValueError, match=re.escape("simulator blew up at step 2")) as info:
            stepper.step_wait()
        frames = [frame.name for frame in traceback.extract_tb(info.value.__traceback__)]
        assert "_explode" in frames and "step" in frames  # the env's own frames, from the worker thread
        if hasattr(info.value, "__notes__"):
            assert "worker thread while running env.step(action)" in info.value.__notes__[0]
        assert not stepper.pending
        assert stepper.step(np.zeros(1, np.float32))[4] == {"t": 3}  # the next step works


def test_protocol_errors_and_close():
    stepper = BackgroundStepper(CountingEnv())  # an env instance (not reset anywhere yet) works too
    stepper.reset(seed=0)
    with pytest.raises(RuntimeError, match=re.escape("no step is pending; call step_async(action) first")):
        stepper.step_wait()
    stepper.step_async(np.zeros(1, np.float32))
    with pytest.raises(RuntimeError, match=re.escape("a step is already pending; call step_wait()")):
        stepper.step_async(np.zeros(1, np.float32))
    obs, _ = stepper.reset(seed=0)  # drops the pending step
    assert not stepper.pending and obs[1] == 0.0
    stepper.step_async(np.zeros(1, np.float32))
    stepper.close()  # waits for the pending step, then closes the env on the worker
    assert stepper.env.closed and "closed" in repr(stepper)
    stepper.close()  # idempotent
    for call in (lambda: stepper.step_async(np.zeros(1)), stepper.step_wait, stepper.reset):
        with pytest.raises(RuntimeError, match="the stepper is closed"):
            call()


def test_constructor_errors():
    with pytest.raises(TypeError, match="env must be a gymnasium.Env or a callable returning one, got int"):
        BackgroundStepper(3)
    with pytest.raises(TypeError, match="the env factory returned str, not a gymnasium.Env"):
        BackgroundStepper(lambda: "env")

    def broken():
        raise OSError("no display")

    with pytest.raises(OSError, match="no display"):
        BackgroundStepper(broken)


def test_dm_control_env_on_the_worker_thread_matches_the_sequential_env():
    rb = pytest.importorskip("resact_bench")

    def make():
        return rb.make("dmc/cartpole_swingup", image_size=24, episode_env_steps=48)

    try:
        plain = make()
    except (rb.errors.SimulatorNotInstalledError, rb.errors.RenderingBackendError) as err:
        pytest.skip(f"dmc/cartpole_swingup cannot run here: {err}")
    expected = [plain.reset(seed=5)[0]]
    with BackgroundStepper(make) as stepper:  # built, rendered and closed on the worker (EGL is thread-bound)
        got = [stepper.reset(seed=5)[0]]
        for a in actions(4):
            expected.append(plain.step(a)[0])
            stepper.step_async(a)
            got.append(stepper.step_wait()[0])
    plain.close()
    for e, g in zip(expected, got, strict=True):
        assert g.any() and np.array_equal(e, g)  # not black, and the same frames


def test_a_dm_control_env_reset_on_another_thread_fails_with_advice():
    rb = pytest.importorskip("resact_bench")
    try:
        env = rb.make("dmc/cartpole_swingup", image_size=24, episode_env_steps=48)
    except (rb.errors.SimulatorNotInstalledError, rb.errors.RenderingBackendError) as err:
        pytest.skip(f"dmc/cartpole_swingup cannot run here: {err}")
    env.reset(seed=0)  # renders here: dm_control binds its EGL context to this thread
    stepper = BackgroundStepper(env)
    with pytest.raises(RuntimeError, match="already current on another thread") as info:
        stepper.step(np.zeros(1, np.float32))
    if hasattr(info.value, "__notes__"):
        assert "BackgroundStepper(lambda: rb.make(...))" in info.value.__notes__[-1]
    with pytest.raises(RuntimeError, match="already current on another thread"):
        stepper.close()  # env.close() frees the context, which fails the same way; the thread still stops
    assert not stepper.worker_thread.is_alive()
