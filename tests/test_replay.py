"""Tests of the replay buffer: sampled transitions equal the env's stream exactly, at every index the buffer offers."""

from __future__ import annotations

import pickle
import re
from collections import Counter

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.wrappers import FrameStackObservation, ReshapeObservation

from resact_bench.replay import storage
from resact_bench.replay.buffer import Batch, ReplayBuffer

H, W, K, A = 3, 4, 3, 2  # non-square frames catch an H/W swap


class CounterFrameEnv(gym.Env):
    """Frame = the number of frames produced so far (resets included), so every frame of the stream is unique.

    Channel 0 holds ``counter % 256``, channel 1 ``counter // 256``, channel 2 a per-pixel ramp (catches transposes).
    Episodes follow ``schedule``: a list of ``(length, "terminated" | "truncated")``, cycled.
    """

    def __init__(self, schedule):
        self.schedule = schedule
        self.observation_space = spaces.Box(0, 255, (3, H, W), np.uint8)
        self.action_space = spaces.Box(-np.inf, np.inf, (A,), np.float32)
        self.counter = -1
        self.episode = -1

    def _frame(self) -> np.ndarray:
        self.counter += 1
        frame = np.empty((3, H, W), np.uint8)
        frame[0], frame[1] = self.counter % 256, self.counter // 256
        frame[2] = np.arange(H * W).reshape(H, W) + 16 * (self.episode % 8)
        return frame

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        self.length, self.end = self.schedule[self.episode % len(self.schedule)]
        return self._frame(), {}

    def step(self, action):
        self.t += 1
        ended = self.t >= self.length
        terminated, truncated = ended and self.end == "terminated", ended and self.end == "truncated"
        return self._frame(), float(self.counter) + 0.25, terminated, truncated, {}


def stacked(env: gym.Env, k: int = K) -> gym.Env:
    """The frame stack of ``rb.make``: Gymnasium's, padded with the reset frame, reshaped to (3k, H, W)."""
    env = FrameStackObservation(env, k, padding_type="reset")
    return ReshapeObservation(env, (3 * k, H, W))


def decode(stack: np.ndarray) -> list[int]:
    """The frame counters of a (3k, H, W) stack, oldest first."""
    frames = stack.reshape(-1, 3, H, W)
    return [int(f[0, 0, 0]) + 256 * int(f[1, 0, 0]) for f in frames]


def run(buf: ReplayBuffer, env: gym.Env, agent_steps: int, on_step=None) -> tuple[dict[float, dict], int]:
    """Step ``env`` with unique actions, feeding ``buf``; return the reference transitions keyed by ``action[0]``,
    and the number of frames the env produced (= slots written).

    Each reference holds what the env (plus a PreviousStep-like record) gave: o_{t-1} and a_{t-1} are zeros at t = 0.
    """
    reference = {}
    obs, _ = env.reset(seed=0)
    buf.reset(obs)
    prev_obs, prev_action = np.zeros_like(obs), np.zeros(A, np.float32)
    frames_written = 1
    for i in range(agent_steps):
        action = np.array([i + 1, -(i % 7)], np.float32) / 8  # exact in float32; action[0] identifies the step
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buf.add(action, reward, next_obs, terminated, truncated)
        frames_written += 1
        reference[float(action[0])] = dict(
            prev_obs=prev_obs,
            obs=obs,
            next_obs=next_obs,
            prev_action=prev_action,
            action=action,
            reward=np.float32(reward),
            not_done=np.float32(0.0 if terminated else 1.0),
            frames=set(decode(obs)) | set(decode(next_obs)) | (set(decode(prev_obs)) if prev_action.any() else set()),
        )
        if terminated or truncated:
            obs, _ = env.reset()
            buf.reset(obs)
            frames_written += 1
            prev_obs, prev_action = np.zeros_like(obs), np.zeros(A, np.float32)
        else:
            prev_obs, prev_action, obs = obs, action, next_obs
        if on_step is not None:
            on_step(reference, frames_written)
    return reference, frames_written


def sampleable(reference: dict, frames_written: int, capacity: int) -> set[float]:
    """Transitions whose every frame is among the last ``capacity`` frames written (frame counter = write order)."""
    oldest = frames_written - capacity
    return {key for key, ref in reference.items() if min(ref["frames"]) >= oldest}


def check_batch(batch: Batch, reference: dict) -> list[float]:
    """Every field of every sample equals the reference transition its action names; returns the keys seen."""
    keys = batch.action[:, 0].tolist()
    for field in Batch._fields:
        got = getattr(batch, field).numpy()
        want = np.stack([np.reshape(reference[key][field], got.shape[1:]) for key in keys])
        assert got.dtype == want.dtype, (field, got.dtype, want.dtype)
        np.testing.assert_array_equal(got, want, err_msg=field)
    return keys


# Episode ends of every kind: terminated after 1 step (o_{t-1} never exists), short truncations, longer episodes.
SCHEDULE = [(5, "terminated"), (3, "truncated"), (1, "terminated"), (7, "truncated"), (2, "terminated")]


def test_every_transition_is_sampled_exactly_without_wraparound():
    buf = ReplayBuffer(capacity=100, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=1)
    reference, frames_written = run(buf, stacked(CounterFrameEnv(SCHEDULE)), agent_steps=40)
    assert len(buf) == 40
    seen = check_batch(buf.sample(2000, "cpu"), reference)
    assert set(seen) == set(reference)


@pytest.mark.parametrize("k", [1, 2, 3, 4])
@pytest.mark.parametrize("capacity", [6, 13, 29])
def test_wraparound_samples_only_intact_transitions(k, capacity):
    buf = ReplayBuffer(capacity=capacity, frame_shape=(3, H, W), frame_stack=k, action_dim=A, seed=2)
    lengths = []

    def on_step(reference, frames_written):
        expected = sampleable(reference, frames_written, capacity)
        lengths.append((len(buf), len(expected)))
        if expected:  # after every step, through several wrap-arounds: only intact transitions, each exact
            assert set(check_batch(buf.sample(64, "cpu"), reference)) <= expected

    reference, frames_written = run(buf, stacked(CounterFrameEnv(SCHEDULE), k), 3 * capacity + 5, on_step)
    # len(buf) is the number of intact transitions after every single step
    assert all(got == want for got, want in lengths), lengths
    assert sum(want > 0 for _, want in lengths) > len(lengths) // 2
    expected = sampleable(reference, frames_written, capacity)
    if expected:
        assert set(check_batch(buf.sample(2000, "cpu"), reference)) == expected


def test_first_step_of_an_episode_has_zero_previous_fields():
    buf = ReplayBuffer(capacity=50, frame_shape=(3, H, W), frame_stack=K, action_dim=A)
    reference, frames_written = run(buf, stacked(CounterFrameEnv([(4, "truncated")])), agent_steps=12)
    batch = buf.sample(500, "cpu")
    check_batch(batch, reference)
    # action[0] * 8 is the agent step 1..12; episodes of 4 steps start at steps 1, 5, 9
    first = torch.isin(batch.action[:, 0] * 8, torch.tensor([1.0, 5.0, 9.0]))
    assert first.any() and (~first).any()
    assert (batch.prev_obs[first] == 0).all() and (batch.prev_action[first] == 0).all()
    assert (batch.prev_obs[~first].flatten(1).amax(1) > 0).all()  # channel 2's ramp is never all zero
    assert (batch.prev_action[~first, 0] > 0).all()


def test_terminated_stops_bootstrap_truncated_does_not():
    buf = ReplayBuffer(capacity=50, frame_shape=(3, H, W), frame_stack=K, action_dim=A)
    run(buf, stacked(CounterFrameEnv([(2, "terminated"), (2, "truncated")])), agent_steps=8)
    batch = buf.sample(400, "cpu")
    step = (batch.action[:, 0] * 8).long()  # 1..8; episodes: [1, 2 terminated], [3, 4 truncated], ...
    expected = torch.where(step % 4 == 2, 0.0, 1.0)
    assert torch.equal(batch.not_done[:, 0], expected)
    assert batch.not_done.shape == (400, 1) and batch.reward.shape == (400, 1)


def test_tiny_ring_of_one_step_episodes_exercises_the_fallback():
    """Capacity k + 2 with one-step episodes: half the slots are reset frames, the write head eats the rest."""
    buf = ReplayBuffer(capacity=K + 2, frame_shape=(3, H, W), frame_stack=K, action_dim=A)
    reference, frames_written = run(buf, stacked(CounterFrameEnv([(1, "terminated")])), agent_steps=9)
    expected = sampleable(reference, frames_written, K + 2)
    assert len(buf) == len(expected) == 2
    assert set(check_batch(buf.sample(300, "cpu"), reference)) == expected


def test_sampling_is_uniform_and_seeded():
    def filled(seed):
        buf = ReplayBuffer(capacity=100, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=seed)
        run(buf, stacked(CounterFrameEnv(SCHEDULE)), agent_steps=20)
        return buf

    a, b, c = filled(0), filled(0), filled(1)
    batch_a, batch_b, batch_c = a.sample(64, "cpu"), b.sample(64, "cpu"), c.sample(64, "cpu")
    assert all(torch.equal(x, y) for x, y in zip(batch_a, batch_b))
    assert not torch.equal(batch_a.action, batch_c.action)
    counts = Counter(a.sample(20_000, "cpu").action[:, 0].tolist())
    assert len(counts) == 20
    assert all(800 <= n <= 1200 for n in counts.values()), counts  # 1000 expected, sd 31


def test_batch_layout_and_no_aliasing():
    buf = ReplayBuffer(capacity=30, frame_shape=(3, H, W), frame_stack=K, action_dim=A)
    run(buf, stacked(CounterFrameEnv(SCHEDULE)), agent_steps=10)
    batch = buf.sample(5, torch.device("cpu"))
    assert isinstance(batch, Batch)
    for field in ("prev_obs", "obs", "next_obs"):
        assert getattr(batch, field).shape == (5, 3 * K, H, W) and getattr(batch, field).dtype == torch.uint8
    for field, width in (("prev_action", A), ("action", A), ("reward", 1), ("not_done", 1)):
        assert getattr(batch, field).shape == (5, width) and getattr(batch, field).dtype == torch.float32
    tensors = list(batch)
    for i, x in enumerate(tensors):
        assert x.is_contiguous()
        assert not np.may_share_memory(x.numpy(), buf._storage.frames)
        assert not np.may_share_memory(x.numpy(), buf._storage.actions)
        for y in tensors[i + 1 :]:
            assert not np.may_share_memory(x.numpy(), y.numpy())


def test_memory_report(capsys, monkeypatch):
    buf = ReplayBuffer(capacity=1000, frame_shape=(3, 84, 84), frame_stack=3, action_dim=2)
    assert buf.bytes_per_transition == 3 * 84 * 84 + 2 * 4 + 4 + 1 + 8  # frame, action, reward, terminated, step
    assert buf.nbytes == 1000 * buf.bytes_per_transition
    assert "ReplayBuffer: 1,000 slots x 21,189 B = 21.19 MB" in capsys.readouterr().err
    monkeypatch.setattr(storage, "_available_ram_bytes", lambda: 10**6)
    with pytest.warns(UserWarning, match=re.escape("ReplayBuffer needs 21.19 MB when full, but only 1.00 MB of RAM")):
        ReplayBuffer(capacity=1000, frame_shape=(3, 84, 84), frame_stack=3, action_dim=2)


SHAPE_MESSAGE = "frame_shape must be a tuple of 3 positive ints (C, H, W)"


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(capacity=4), ValueError, "capacity must be an int >= frame_stack + 2 = 5, got 4"),
        (dict(capacity=10.0), TypeError, "capacity must be an int >= frame_stack + 2 = 5, got float 10.0"),
        (dict(frame_stack=0), ValueError, "frame_stack must be an int >= 1, got 0"),
        (dict(action_dim=0), ValueError, "action_dim must be an int >= 1, got 0"),
        (dict(frame_shape=(3, 84)), ValueError, f"{SHAPE_MESSAGE}, got (3, 84)"),
        (dict(frame_shape=(3, 0, 4)), ValueError, f"{SHAPE_MESSAGE}, got (3, 0, 4)"),
        (dict(seed=None), TypeError, "seed must be an int, got NoneType None"),
    ],
)
def test_constructor_errors(kwargs, error, message):
    args = dict(capacity=10, frame_shape=(3, H, W), frame_stack=3, action_dim=A) | kwargs
    with pytest.raises(error, match=f"^{re.escape(message)}$"):
        ReplayBuffer(**args)


def test_usage_errors():
    buf = ReplayBuffer(capacity=10, frame_shape=(3, H, W), frame_stack=K, action_dim=A)
    env = stacked(CounterFrameEnv([(1, "terminated")]))
    obs, _ = env.reset(seed=0)
    action = np.zeros(A, np.float32)
    with pytest.raises(RuntimeError, match=re.escape("add() needs an open episode: call reset(obs)")):
        buf.add(action, 0.0, obs, False, False)
    with pytest.raises(RuntimeError, match=re.escape("sample() needs at least one transition")):
        buf.sample(4, "cpu")
    message = f"obs must be a uint8 array of shape (9, {H}, {W}), got uint8 (3, {H}, {W})"
    with pytest.raises(ValueError, match=re.escape(message)):
        buf.reset(obs[:3])
    with pytest.raises(TypeError, match=re.escape("obs must be a numpy uint8 array")):
        buf.reset(torch.from_numpy(obs))
    zero_padded = obs.copy()
    zero_padded[:6] = 0
    with pytest.raises(ValueError, match=re.escape("obs must be a reset observation: its frame_stack frames must all")):
        buf.reset(zero_padded)
    buf.reset(obs)
    next_obs, reward, terminated, truncated, _ = env.step(action)
    with pytest.raises(ValueError, match=re.escape(f"action must have shape ({A},), got (3,)")):
        buf.add(np.zeros(3), reward, next_obs, terminated, truncated)
    with pytest.raises(ValueError, match=re.escape("next_obs does not follow the previous observation")):
        buf.add(action, reward, np.roll(next_obs, 3, axis=0), terminated, truncated)
    buf.add(action, reward, next_obs, terminated, truncated)
    with pytest.raises(RuntimeError, match=re.escape("add() needs an open episode")):  # terminated: reset() first
        buf.add(action, reward, next_obs, False, False)
    with pytest.raises(ValueError, match=re.escape("batch_size must be an int >= 1, got 0")):
        buf.sample(0, "cpu")


# ---- against the real env: o_{t-1}, o_t, o_{t+1}, a_{t-1} as dmc/cartpole_swingup returned them --------------------


@pytest.fixture(scope="module")
def real_env_buffers():
    """Two buffers (capacity 100, and 12 to wrap around) fed the same 17 steps of dmc/cartpole_swingup."""
    rb = pytest.importorskip("resact_bench")
    try:  # 32 px frames, 40 simulator steps = 5 agent steps (action repeat 8) per episode, so boundaries occur
        env = rb.make("dmc/cartpole_swingup", previous_step=True, image_size=32, episode_env_steps=40)
    except (rb.errors.SimulatorNotInstalledError, rb.errors.RenderingBackendError) as err:
        pytest.skip(f"dmc/cartpole_swingup cannot run here: {err}")
    spec = rb.spec("dmc/cartpole_swingup")
    action_dim = env.action_space.shape[0]
    buffers = [ReplayBuffer(capacity, (3, 32, 32), spec.frame_stack, action_dim, seed=0) for capacity in (100, 12)]
    rng = np.random.default_rng(0)
    reference, episode_starts = {}, 0
    obs, _ = env.reset(seed=0)
    for buf in buffers:
        buf.reset(obs["pixels"])
    for _ in range(17):
        action = rng.uniform(-1, 1, action_dim).astype(np.float32)  # continuous: action[0] names the step
        next_obs, reward, terminated, truncated, _ = env.step(action)
        for buf in buffers:
            buf.add(action, reward, next_obs["pixels"], terminated, truncated)
        reference[float(action[0])] = dict(
            prev_obs=obs["prev_pixels"],
            obs=obs["pixels"],
            next_obs=next_obs["pixels"],
            prev_action=obs["prev_action"],
            action=action,
            reward=np.float32(reward),
            not_done=np.float32(0.0 if terminated else 1.0),
        )
        if terminated or truncated:
            next_obs, _ = env.reset()
            for buf in buffers:
                buf.reset(next_obs["pixels"])
            episode_starts += 1
        obs = next_obs
    env.close()
    assert episode_starts == 3
    return buffers, reference


def test_real_env_stacks_across_episode_boundaries(real_env_buffers):
    (buf, _), reference = real_env_buffers
    assert len(buf) == 17
    batch = buf.sample(500, "cpu")
    assert set(check_batch(batch, reference)) == set(reference)
    assert (batch.prev_obs.flatten(1).amax(1) == 0).any()  # some samples are first steps: zeros, as the env gives


def test_real_env_ring_wraparound(real_env_buffers):
    (_, buf), reference = real_env_buffers  # 17 steps + 4 reset frames = 21 frames into 12 slots
    order = list(reference)
    seen = set(check_batch(buf.sample(500, "cpu"), reference))
    assert len(seen) == len(buf) and seen <= set(order[-11:])  # only recent transitions survive, each exact
    assert set(order[-5:]) <= seen


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_sample_to_cuda_matches_cpu():
    bufs = [ReplayBuffer(capacity=30, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=5) for _ in range(2)]
    for buf in bufs:
        run(buf, stacked(CounterFrameEnv(SCHEDULE)), agent_steps=12)
    on_cpu, on_cuda = bufs[0].sample(16, "cpu"), bufs[1].sample(16, "cuda")
    assert all(x.is_cuda and torch.equal(x.cpu(), y) for x, y in zip(on_cuda, on_cpu))


# ---- memory-mapped storage and checkpoints ----------------------------------------------------------------------


def events(schedule, agent_steps: int, k: int = K) -> list[tuple]:
    """The calls a training loop makes on the buffer for a stream of ``CounterFrameEnv``: ("reset", obs) or
    ("add", action, reward, next_obs, terminated, truncated), every frame unique."""
    env = stacked(CounterFrameEnv(schedule), k)
    obs, _ = env.reset(seed=0)
    calls = [("reset", obs)]
    for i in range(agent_steps):
        action = np.array([i + 1, -(i % 7)], np.float32) / 8
        next_obs, reward, terminated, truncated, _ = env.step(action)
        calls.append(("add", action, reward, next_obs, terminated, truncated))
        if terminated or truncated:
            obs, _ = env.reset()
            calls.append(("reset", obs))
    return calls


def feed(buf: ReplayBuffer, calls: list[tuple], batch_size: int = 16) -> list[Batch | None]:
    """Make the calls in order, sampling a batch after each add() as an agent's update does; return the batches."""
    batches = []
    for call in calls:
        if call[0] == "reset":
            buf.reset(call[1])
            continue
        buf.add(*call[1:])
        batches.append(buf.sample(batch_size, "cpu") if len(buf) else None)
    return batches


def same_batches(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        (x is None and y is None) or (x is not None and y is not None and all(map(torch.equal, x, y)))
        for x, y in zip(a, b)
    )


def test_storage_dir_memory_maps_every_array_and_reopens_it(tmp_path, capsys):
    buf = ReplayBuffer(capacity=30, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=1, storage_dir=tmp_path)
    assert f"memory-mapped in {tmp_path}" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "actions.npy",
        "frames.npy",
        "rewards.npy",
        "step.npy",
        "storage_id",
        "terminated.npy",
    ]
    reference, _ = run(buf, stacked(CounterFrameEnv(SCHEDULE)), agent_steps=20)
    check_batch(buf.sample(200, "cpu"), reference)  # sampling from the mapping: every field exact
    frames = np.load(tmp_path / "frames.npy", mmap_mode="r")
    np.testing.assert_array_equal(frames, buf._storage.frames)  # the file holds the ring itself

    # a buffer of the same geometry reopens the files (their content is kept); another geometry makes new ones
    again = ReplayBuffer(capacity=30, frame_shape=(3, H, W), frame_stack=K, action_dim=A, storage_dir=tmp_path)
    np.testing.assert_array_equal(again._storage.frames, buf._storage.frames)
    other = ReplayBuffer(capacity=31, frame_shape=(3, H, W), frame_stack=K, action_dim=A, storage_dir=tmp_path)
    assert other._storage.frames.shape[0] == 31 and not other._storage.frames.any()
    other.delete_storage()
    assert not tmp_path.exists()


@pytest.mark.parametrize("storage", [False, True], ids=["in-memory", "memory-mapped"])
def test_state_dict_round_trip_continues_the_same_stream(tmp_path, storage):
    calls = events(SCHEDULE, 30)
    cut = 17  # in the middle of an episode: the open episode's last observation is part of the state
    make = lambda d: ReplayBuffer(  # noqa: E731
        capacity=100, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=4, storage_dir=d
    )
    uninterrupted = feed(make(None), calls)
    first = make(tmp_path / "replay" if storage else None)
    before = feed(first, calls[:cut])
    state = pickle.loads(pickle.dumps(first.state_dict()))  # as torch.save / torch.load would
    assert ("arrays" in state) != storage and state["episode_open"]
    resumed = make(tmp_path / "replay" if storage else None)
    resumed.load_state_dict(state)
    assert len(resumed) == len(first)
    assert same_batches(before + feed(resumed, calls[cut:]), uninterrupted)


@pytest.mark.parametrize("kill_after", [3, 11, 40])  # part of the ring, most of it, more than all of it
def test_resume_after_a_kill_when_the_ring_has_wrapped(tmp_path, kill_after):
    """The killed run overwrote slots that the resumed run still samples: the undo log puts them back, so the resumed
    run samples exactly what a run never interrupted samples, step after step."""
    capacity = 13
    calls = events(SCHEDULE, 70)
    make = lambda d=None, seed=3: ReplayBuffer(  # noqa: E731
        capacity=capacity, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=seed, storage_dir=d
    )
    uninterrupted = feed(make(), calls)
    cut = 30  # 30 calls in: the ring has wrapped twice
    killed = make(tmp_path)
    before = feed(killed, calls[:cut])
    state = pickle.loads(pickle.dumps(killed.state_dict()))
    feed(killed, calls[cut : cut + kill_after])  # the run goes on, then dies: its writes stay in the files
    del killed
    assert (tmp_path / f"undo-{state['next_g']}.bin").stat().st_size > 0

    resumed = make(tmp_path)
    resumed.load_state_dict(state)
    assert same_batches(before + feed(resumed, calls[cut:]), uninterrupted)

    if kill_after < 11:  # the few slots overwritten are at the ring's tail, seldom read: no control then
        return
    # without the undo log the resumed run would sample the killed run's later frames in place of the old ones
    naive = make(tmp_path / "naive")
    feed(naive, calls[:cut])
    naive_state = naive.state_dict()
    feed(naive, calls[cut : cut + kill_after])
    (tmp_path / "naive" / f"undo-{naive_state['next_g']}.bin").write_bytes(b"")
    broken = make(tmp_path / "naive")
    broken.load_state_dict(naive_state)
    assert not same_batches(before + feed(broken, calls[cut:]), uninterrupted)


def test_a_second_kill_before_the_next_checkpoint_resumes_again(tmp_path):
    calls = events(SCHEDULE, 60)
    make = lambda: ReplayBuffer(  # noqa: E731
        capacity=11, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=8, storage_dir=tmp_path
    )
    uninterrupted = feed(ReplayBuffer(capacity=11, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=8), calls)
    buf = make()
    before = feed(buf, calls[:25])
    state = pickle.loads(pickle.dumps(buf.state_dict()))
    feed(buf, calls[25:40])
    for until in (33, len(calls)):  # resumed, killed again, resumed again from the same checkpoint
        buf = make()
        buf.load_state_dict(state)
        after = feed(buf, calls[25:until])
    assert same_batches(before + after, uninterrupted)


def test_two_undo_logs_are_kept_but_three_until_the_checkpoint_is_saved(tmp_path):
    """The logs of checkpoint.pt and checkpoint.prev.pt; a checkpoint being taken has both until it is saved."""
    buf = ReplayBuffer(capacity=10, frame_shape=(3, H, W), frame_stack=K, action_dim=A, storage_dir=tmp_path)
    calls = events(SCHEDULE, 40)
    logs = lambda: sorted(p.name for p in tmp_path.glob("undo-*.bin"))  # noqa: E731
    (tmp_path / "undo-3.bin").write_bytes(b"")  # another run's, in a directory used again: goes at the first one
    sinces = []
    for start, stop in ((0, 8), (8, 20), (20, 30)):
        feed(buf, calls[start:stop])
        sinces.append(buf.state_dict()["next_g"])
    # until the state is saved, a kill leaves the previous two checkpoints, which need their logs
    assert logs() == sorted(f"undo-{s}.bin" for s in sinces)
    feed(buf, calls[30:31])  # the caller saved the state before writing again: the oldest log goes
    assert logs() == sorted(f"undo-{s}.bin" for s in sinces[1:])


@pytest.mark.parametrize("then", ["killed", "resumed-from-newest-and-killed", "checkpointing-when-killed"])
@pytest.mark.parametrize("kill_after", [4, 25])
@pytest.mark.parametrize("newest_cut", [36, 52], ids=["checkpoints-closer-than-the-ring", "further"])
def test_resume_from_the_previous_checkpoint_when_the_ring_has_wrapped(tmp_path, then, kill_after, newest_cut):
    """Falling back to checkpoint.prev.pt (checkpoint.pt damaged) puts the ring back as it was at that checkpoint:
    the newest checkpoint's log undoes what was overwritten after it, the previous one's what was overwritten
    between the two; the resumed run then samples exactly what a run never interrupted samples."""
    capacity = 13
    calls = events(SCHEDULE, 90)
    make = lambda d=None: ReplayBuffer(  # noqa: E731
        capacity=capacity, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=6, storage_dir=d
    )
    uninterrupted = feed(make(), calls)
    previous_cut = 30  # the ring has wrapped before each checkpoint
    buf = make(tmp_path)
    before = feed(buf, calls[:previous_cut])
    previous = pickle.loads(pickle.dumps(buf.state_dict()))
    ring_at_previous, length_at_previous = [a.copy() for a in buf._storage.arrays], len(buf)
    feed(buf, calls[previous_cut:newest_cut])
    newest = pickle.loads(pickle.dumps(buf.state_dict()))
    assert (newest["next_g"] - previous["next_g"] > capacity) == (newest_cut == 52)
    feed(buf, calls[newest_cut : newest_cut + kill_after])
    if then == "resumed-from-newest-and-killed":  # checkpoint.pt loaded fine once, and was damaged since
        buf = make(tmp_path)
        buf.load_state_dict(newest)
        feed(buf, calls[newest_cut : newest_cut + kill_after + 7])
    elif then == "checkpointing-when-killed":  # killed before the next checkpoint was saved: .pt and .prev.pt stand
        buf.state_dict()
    del buf

    resumed = make(tmp_path)
    resumed.load_state_dict(previous)
    for array, expected in zip(resumed._storage.arrays, ring_at_previous):
        np.testing.assert_array_equal(array, expected)  # every slot (the ring was full): as at that checkpoint
    assert len(resumed) == length_at_previous
    assert same_batches(before + feed(resumed, calls[previous_cut:]), uninterrupted)


def test_a_checkpoint_older_than_the_previous_one_cannot_be_resumed(tmp_path):
    buf = ReplayBuffer(capacity=10, frame_shape=(3, H, W), frame_stack=K, action_dim=A, storage_dir=tmp_path)
    calls = events(SCHEDULE, 40)
    feed(buf, calls[:8])
    oldest = buf.state_dict()
    for start, stop in ((8, 20), (20, 30)):
        feed(buf, calls[start:stop])
        buf.state_dict()
    feed(buf, calls[30:31])
    with pytest.raises(ValueError, match=re.escape(f"undo-{oldest['next_g']}.bin is missing")):
        ReplayBuffer(
            capacity=10, frame_shape=(3, H, W), frame_stack=K, action_dim=A, storage_dir=tmp_path
        ).load_state_dict(oldest)


def test_load_state_dict_errors(tmp_path):
    buf = ReplayBuffer(capacity=10, frame_shape=(3, H, W), frame_stack=K, action_dim=A, storage_dir=tmp_path / "a")
    feed(buf, events(SCHEDULE, 6))
    state = buf.state_dict()
    with pytest.raises(ValueError, match=re.escape("state is of a ReplayBuffer with {'capacity': 10,")):
        ReplayBuffer(capacity=12, frame_shape=(3, H, W), frame_stack=K, action_dim=A).load_state_dict(state)
    with pytest.raises(ValueError, match=re.escape("state holds no arrays: it is of a buffer with storage_dir")):
        ReplayBuffer(capacity=10, frame_shape=(3, H, W), frame_stack=K, action_dim=A).load_state_dict(state)
    elsewhere = ReplayBuffer(
        capacity=10, frame_shape=(3, H, W), frame_stack=K, action_dim=A, storage_dir=tmp_path / "b"
    )
    with pytest.raises(ValueError, match=re.escape("is not the one this state was saved with")):
        elsewhere.load_state_dict(state)
    (tmp_path / "a" / f"undo-{state['next_g']}.bin").unlink()
    again = ReplayBuffer(capacity=10, frame_shape=(3, H, W), frame_stack=K, action_dim=A, storage_dir=tmp_path / "a")
    with pytest.raises(ValueError, match=re.escape(f"undo-{state['next_g']}.bin is missing")):
        again.load_state_dict(state)


# ---- a copy of the frames on the device ---------------------------------------------------------------------------


def test_device_copy_of_the_frames_gathers_the_same_batches(tmp_path, capsys):
    """With ``device``, sampling on that device gathers from the device copy; the batches are those of a host-only
    buffer, across episode boundaries, wrap-around and a resume after a kill (the copy follows the host arrays)."""
    capacity, calls, cut = 13, events(SCHEDULE, 70), 30
    make = lambda d=None, device=None: ReplayBuffer(  # noqa: E731
        capacity=capacity, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=3, storage_dir=d, device=device
    )
    uninterrupted = feed(make(), calls)
    mirrored = make(device="cpu")
    assert "the frames also on cpu" in capsys.readouterr().err
    assert same_batches(feed(mirrored, calls), uninterrupted)
    assert torch.equal(mirrored._mirror.frames, torch.from_numpy(mirrored._storage.frames))

    killed = make(tmp_path, device="cpu")
    before = feed(killed, calls[:cut])
    state = pickle.loads(pickle.dumps(killed.state_dict()))
    feed(killed, calls[cut : cut + 11])  # the killed run overwrote slots the resumed run still samples
    del killed
    resumed = make(tmp_path, device="cpu")
    resumed.load_state_dict(state)
    assert same_batches(before + feed(resumed, calls[cut:]), uninterrupted)


def test_device_copy_is_used_for_sampling(monkeypatch):
    buf = ReplayBuffer(capacity=30, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=5, device="cpu")
    run(buf, stacked(CounterFrameEnv(SCHEDULE)), agent_steps=12)
    buf._mirror.frames.zero_()  # only the device copy: a batch gathered there is all zeros, one from the host is not
    assert buf.sample(8, "cpu").obs.sum() == 0
    buf._mirror = None
    assert buf.sample(8, "cpu").obs.sum() > 0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_device_copy_on_cuda_matches_the_host_buffer():
    bufs = [
        ReplayBuffer(capacity=30, frame_shape=(3, H, W), frame_stack=K, action_dim=A, seed=5, device=device)
        for device in (None, "cuda")
    ]
    for buf in bufs:
        run(buf, stacked(CounterFrameEnv(SCHEDULE)), agent_steps=40)  # wraps the ring
    on_host, on_device = bufs[0].sample(64, "cpu"), bufs[1].sample(64, "cuda")
    assert bufs[1]._mirror.frames.is_cuda
    assert all(x.is_cuda and torch.equal(x.cpu(), y) for x, y in zip(on_device, on_host))
