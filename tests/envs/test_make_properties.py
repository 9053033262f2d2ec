"""Property test over make() overrides and actions: every input works or raises one of resact_bench.errors' types;
nothing hangs, and no observation or reward is ever NaN."""

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import resact_bench as rb  # noqa: E402
from resact_bench.errors import ResactBenchError, SimulatorNotInstalledError  # noqa: E402

DEFAULT_TASKS = ["dmc/finger_spin", "highway/carla_highway", "metaworld/reach", "pybullet/panda_reach"]

NUMBERS = st.one_of(st.integers(-3, 12), st.sampled_from([0.5, True, "2", None, 10**6]))
OVERRIDES = st.fixed_dictionaries(
    {},
    optional={
        "action_repeat": NUMBERS,
        "image_size": st.one_of(st.integers(-2, 40), st.sampled_from([480, 481, 512, 513, 1025, 10_000, 2.5, "84"])),
        "frame_stack": NUMBERS,
        "episode_env_steps": NUMBERS,
        "camera": st.one_of(
            st.integers(-3, 5), st.sampled_from(["side", "front", "top_down", "corner2", "nowhere", 1.5])
        ),
        "kwargs": st.sampled_from([{}, {"unknown_key": 1}, "not a mapping"]),
        "previous_step": st.sampled_from([True, False, 1]),
    },
)


@st.composite
def actions(draw, dim):
    """An action of the right shape or not, of any dtype, with any values (NaN, infinities, huge, in range)."""
    shape = draw(st.sampled_from([(dim,), (dim,), (dim,), (), (dim + 1,), (1, dim), (0,)]))
    values = st.one_of(
        st.floats(-1, 1, width=32),
        st.floats(allow_nan=True, allow_infinity=True, width=32),
        st.sampled_from([1e30, -1e30, 3.0]),
    )
    flat = draw(st.lists(values, min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))
    dtype = draw(st.sampled_from([np.float32, np.float32, np.float64, np.int64, bool]))
    with np.errstate(invalid="ignore", over="ignore"):
        return np.array(flat, np.float64).astype(dtype).reshape(shape)


def _check(data, tasks):
    name = data.draw(st.sampled_from(tasks), label="task")
    overrides = dict(data.draw(OVERRIDES, label="overrides"))
    if name.startswith("metaworld/") and overrides.get("kwargs") == {}:
        overrides["kwargs"] = {"fast_render": True}  # the same task, frames without shadows: 4-6x faster
    overrides.setdefault("image_size", 12)
    try:
        env = rb.make(name, **overrides)
    except SimulatorNotInstalledError:
        pytest.skip(f"{name}'s simulator is not installed")
    except ResactBenchError:
        return  # a bad override, refused with one of our errors
    try:
        obs, _ = env.reset(seed=data.draw(st.integers(0, 2**31 - 1), label="seed"))
        dim = env.action_space.shape[0]
        for _ in range(data.draw(st.integers(1, 4), label="steps")):
            action = data.draw(actions(dim), label="action")
            try:
                obs, reward, terminated, truncated, _ = env.step(action)
            except ResactBenchError:
                continue  # an invalid action or a step after the end: refused, nothing reached the simulator
            assert np.isfinite(reward)
            for part in obs.values() if isinstance(obs, dict) else [obs]:
                assert np.isfinite(part).all()
            if terminated or truncated:
                env.reset()
    finally:
        env.close()


@pytest.mark.timeout(600)
@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_every_input_works_or_raises_a_documented_error(data):
    _check(data, DEFAULT_TASKS)


@pytest.mark.slow
@pytest.mark.timeout(3000)
@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_every_input_on_every_task_works_or_raises_a_documented_error(data):
    _check(data, rb.list_tasks())
