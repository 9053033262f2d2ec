"""A replay buffer that stores each rendered frame once and rebuilds frame stacks by index.

- ``ReplayBuffer``: a ring of single frames plus actions, rewards, termination flags and the step of each slot within
  its episode; ``sample()`` rebuilds ``o_{t-1}``, ``o_t``, ``o_{t+1}`` (stacks of ``k`` frames) and ``a_{t-1}``.
- ``Batch``: the named tuple of torch tensors that ``sample()`` returns.
- ``resume_problem(state, ...)``: why a buffer built with these arguments could not ``load_state_dict(state)``, or
  None; reads only, so a resume can refuse before anything is written.

Why: a transition with three stacked observations at 84x84, ``k = 3`` costs 190 KB when stored whole; one frame costs
21 KB, and the previous observation ResAct needs comes for free.
With ``storage_dir`` the ring lives memory-mapped on disk, so a checkpoint (``state_dict()``) holds only counters and
never copies the frames; ``docs/run_records.md`` ("checkpoint.pt and replay/") says what that costs.

This module checks what the buffer is fed and puts the parts together, one concern each:
``resact_bench.replay.timeline`` (which slots form a valid ``(o_{t-1}, o_t, o_{t+1})`` sample: episode starts, the
ring's wraparound; the sampling generator), ``storage`` (the slot layout, the in-memory backend),
``mapped`` (the memory-mapped backend), ``undo`` (its undo logs, which let a resume undo what a killed
run overwrote) and ``device`` (the copy of the frames on a GPU).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from resact_bench.replay.device import DeviceMirror, resolved
from resact_bench.replay.mapped import MappedStorage
from resact_bench.replay.storage import InMemoryStorage, fmt_bytes, slot_layout
from resact_bench.replay.timeline import Timeline

__all__ = ["Batch", "ReplayBuffer", "resume_problem"]


def resume_problem(
    state: Any,
    *,
    capacity: int,
    frame_shape: tuple[int, int, int],
    frame_stack: int,
    action_dim: int,
    storage_dir: str | os.PathLike | None = None,
) -> str | None:
    """Why ``ReplayBuffer(capacity, frame_shape, frame_stack, action_dim, storage_dir=storage_dir)`` could not be put
    back to ``state`` (another geometry, the ring kept elsewhere, its files made anew or missing, its undo log gone),
    or None. Reads only: building that buffer on a ring that is not the state's would make it anew."""
    if not isinstance(state, Mapping):
        return f"the replay buffer's state is a {type(state).__name__}, not a dict"
    geometry = {"capacity": capacity, "frame_shape": tuple(frame_shape), "frame_stack": frame_stack}
    geometry["action_dim"] = action_dim
    try:
        theirs = {k: tuple(state[k]) if k == "frame_shape" else state[k] for k in geometry}
    except (KeyError, TypeError):
        return "the replay buffer's state lacks its geometry (capacity, frame_shape, frame_stack, action_dim)"
    if theirs != geometry:
        return f"the replay buffer was {theirs}, this run's is {geometry} (other flags: --buffer-size, --image-size)"
    if not isinstance(state.get("next_g"), int):
        return "the replay buffer's state has no int next_g"
    if storage_dir is None:
        if "arrays" not in state:
            return (
                "its replay ring is on disk (replay/), but this run would keep it in memory (--checkpoint-every 0): "
                "resume with --checkpoint-every N > 0"
            )
        return None
    if "storage_id" not in state:
        return (
            "its replay ring is inside the checkpoint, but this run keeps it on disk: resume with --checkpoint-every 0"
        )
    layout = slot_layout(capacity, tuple(frame_shape), action_dim)
    return MappedStorage.resume_problem(Path(storage_dir), layout, state)


class Batch(NamedTuple):
    """A sampled batch; every field is a torch tensor on the requested device, ``B`` samples along dim 0."""

    prev_obs: torch.Tensor
    """``(B, C*k, H, W)`` uint8: ``o_{t-1}``, all zeros where ``t`` is the first step of its episode."""
    obs: torch.Tensor
    """``(B, C*k, H, W)`` uint8: ``o_t``."""
    next_obs: torch.Tensor
    """``(B, C*k, H, W)`` uint8: ``o_{t+1}``."""
    prev_action: torch.Tensor
    """``(B, A)`` float32: ``a_{t-1}``, all zeros where ``t`` is the first step of its episode."""
    action: torch.Tensor
    """``(B, A)`` float32: ``a_t``."""
    reward: torch.Tensor
    """``(B, 1)`` float32: ``r_t``."""
    not_done: torch.Tensor
    """``(B, 1)`` float32: 0.0 iff ``o_{t+1}`` is terminal; a time-limit truncation keeps 1.0 (it bootstraps)."""


def _check_int(name: str, value: object, minimum: int, minimum_text: str = "") -> int:
    expected = f"an int >= {minimum_text or minimum}"
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be {expected}, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be {expected}, got {value!r}")
    return int(value)


class ReplayBuffer:
    """Uniform replay of pixel transitions that stores each frame once.

    Every call to ``reset()`` or ``add()`` writes one slot of a ring of ``capacity`` slots: the newest frame of the
    observation (its last ``C`` channels), and for ``add()`` the action, reward and termination flag that led to it.
    Each slot also records ``step``, its agent step within the episode (0 for the reset frame). A transition is
    anchored at the slot of its next frame; ``resact_bench.replay.timeline`` shows which frames it reads and which
    anchors are valid. ``sample()`` never returns any other index, and ``len()`` counts exactly the valid anchors.

    ``capacity`` counts frame slots: one per agent step plus one per episode start (for ``dmc/cartpole_swingup``,
    125 agent steps per episode, 0.8% of the slots hold reset frames).

    Args:
        capacity: Frame slots in the ring; at least ``frame_stack + 2`` (one full window).
        frame_shape: ``(C, H, W)`` of one frame, e.g. ``(3, 84, 84)``.
        frame_stack: ``k``, the frames per observation; observations have ``C * k`` channels, oldest frame first.
        action_dim: ``A``, the length of an action.
        seed: Seed of the sampling generator.
        storage_dir: If given, every array lives memory-mapped in ``<storage_dir>/<name>.npy`` (e.g.
            ``run_dir/replay/``), created if absent and reopened if there (a resumed run finds its ring); the pages are
            on disk, not in RAM. ``state_dict()`` then holds only counters; see "Checkpoints" below.
        device: If given, the frames are kept on this device too (a GPU: ``torch.device("cuda")``), and
            ``sample(batch_size, device)`` on the same device gathers the batch there
            (``resact_bench.replay.device``). Costs ``capacity x frame bytes`` of device memory.

    Checkpoints: ``state_dict()`` returns the counters, the episode bookkeeping and the sampling generator's state
    (plus a copy of the arrays when there is no ``storage_dir``); ``load_state_dict()`` puts the buffer back to that
    moment. With ``storage_dir`` it flushes the ring to disk and starts an undo log, with which ``load_state_dict()``
    undoes what a killed run overwrote since, back to the newest checkpoint or the one before it
    (``checkpoint.prev.pt``; ``resact_bench.replay.undo``).

    Example:
        >>> import numpy as np
        >>> buf = ReplayBuffer(capacity=8, frame_shape=(3, 2, 2), frame_stack=2, action_dim=1)
        >>> frame = lambda v: np.full((3, 2, 2), v, dtype=np.uint8)
        >>> buf.reset(np.concatenate([frame(0), frame(0)]))             # the reset frame, repeated k times
        >>> buf.add(np.array([0.5]), 1.0, np.concatenate([frame(0), frame(1)]), terminated=False, truncated=False)
        >>> buf.add(np.array([-0.5]), 2.0, np.concatenate([frame(1), frame(2)]), terminated=True, truncated=False)
        >>> len(buf), buf.bytes_per_transition
        (2, 29)
        >>> batch = buf.sample(4, "cpu")
        >>> batch.obs.shape, batch.prev_action.shape, batch.not_done.shape
        (torch.Size([4, 6, 2, 2]), torch.Size([4, 1]), torch.Size([4, 1]))
    """

    def __init__(
        self,
        capacity: int,
        frame_shape: tuple[int, int, int],
        frame_stack: int,
        action_dim: int,
        seed: int = 0,
        storage_dir: str | os.PathLike | None = None,
        device: str | torch.device | None = None,
    ) -> None:
        self.frame_stack = _check_int("frame_stack", frame_stack, 1)
        min_capacity = self.frame_stack + 2  # one full window: o_{t-1} .. o_{t+1}
        self.capacity = _check_int("capacity", capacity, min_capacity, f"frame_stack + 2 = {min_capacity}")
        self.action_dim = _check_int("action_dim", action_dim, 1)
        if (
            not isinstance(frame_shape, (tuple, list))
            or len(frame_shape) != 3
            or any(isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 1 for d in frame_shape)
        ):
            raise ValueError(f"frame_shape must be a tuple of 3 positive ints (C, H, W), got {frame_shape!r}")
        self.frame_shape = tuple(int(d) for d in frame_shape)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise TypeError(f"seed must be an int, got {type(seed).__name__} {seed!r}")

        self.obs_shape = (self.frame_shape[0] * self.frame_stack, *self.frame_shape[1:])
        self.storage_dir = None if storage_dir is None else Path(storage_dir)
        layout = slot_layout(self.capacity, self.frame_shape, self.action_dim)
        self._storage = InMemoryStorage(layout) if self.storage_dir is None else MappedStorage(self.storage_dir, layout)
        self._timeline = Timeline(self.capacity, self.frame_stack, self._storage.step, seed)
        self._mirror = None if device is None else DeviceMirror(self.capacity, self.frame_shape, device)
        self._last_obs: np.ndarray | None = None  # the stack last seen, to check the next one follows it
        self._episode_open = False  # reset() was called and no add() has ended the episode since

        self.bytes_per_transition = self._storage.bytes_per_slot
        self._report_memory()
        self._storage.warn_if_short(self.capacity, self.frame_shape)

    @property
    def nbytes(self) -> int:
        """Bytes allocated by the ring (pages are touched as the ring fills)."""
        return self._storage.nbytes

    def _report_memory(self) -> None:
        c, h, w = self.frame_shape
        where = self._storage.where
        if self._mirror is not None:
            where += f"; the frames also on {self._mirror.device} ({fmt_bytes(self._mirror.frames.numel())})"
        print(
            f"ReplayBuffer: {self.capacity:,} slots x {self.bytes_per_transition:,} B = {fmt_bytes(self.nbytes)} "
            f"(one {c}x{h}x{w} uint8 frame per slot; stacks of {self.frame_stack} rebuilt by index{where})",
            file=sys.stderr,
        )

    # ---- writing -------------------------------------------------------------------------------------------------

    def _check_obs(self, name: str, obs: object) -> np.ndarray:
        if not isinstance(obs, np.ndarray):
            raise TypeError(f"{name} must be a numpy uint8 array of shape {self.obs_shape}, got {type(obs).__name__}")
        if obs.dtype != np.uint8 or obs.shape != self.obs_shape:
            raise ValueError(f"{name} must be a uint8 array of shape {self.obs_shape}, got {obs.dtype} {obs.shape}")
        return obs

    def _write(self, frame: np.ndarray, action: np.ndarray | None, reward: float, terminated: bool, step: int) -> None:
        timeline = self._timeline
        replaced = int(self._storage.step[timeline.next_slot])
        self._storage.write(timeline.next_g, frame, action, reward, terminated, step)
        if self._mirror is not None:
            self._mirror.write(timeline.next_slot, frame)
        timeline.advance(replaced, step)

    def reset(self, obs: np.ndarray) -> None:
        """Start an episode with its reset observation, the stack of ``k`` copies of the reset frame.

        Raises:
            ValueError: ``obs`` has the wrong shape or dtype, or its ``k`` frames differ (the buffer pads stacks with
                the reset frame, as the env's frame stack does; a zero-padded stack could not be reproduced).
        """
        obs = self._check_obs("obs", obs)
        c = self.frame_shape[0]
        frame = obs[-c:]
        if any(not np.array_equal(obs[j * c : (j + 1) * c], frame) for j in range(self.frame_stack - 1)):
            raise ValueError(
                "obs must be a reset observation: its frame_stack frames must all equal the reset frame "
                "(FrameStackObservation with padding_type='reset'), but they differ"
            )
        self._write(frame, None, 0.0, False, 0)
        self._last_obs = obs.copy()
        self._episode_open = True

    def add(self, action: np.ndarray, reward: float, next_obs: np.ndarray, terminated: bool, truncated: bool) -> None:
        """Record one agent step: the action taken, its reward, and the observation ("pixels") the env returned.

        If the episode ended (``terminated`` or ``truncated``), call ``reset()`` before the next ``add()``.

        Raises:
            RuntimeError: no episode is open (``reset()`` was not called, or the last ``add()`` ended the episode).
            ValueError: a shape or dtype is wrong, or ``next_obs`` does not follow the previous observation (its first
                ``k - 1`` frames must be the last ``k - 1`` frames of the previous stack).
        """
        if not self._episode_open:
            raise RuntimeError(
                "add() needs an open episode: call reset(obs) with the reset observation first, and again after "
                "every add() with terminated or truncated True"
            )
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (self.action_dim,):
            raise ValueError(f"action must have shape ({self.action_dim},), got {action.shape}")
        next_obs = self._check_obs("next_obs", next_obs)
        c = self.frame_shape[0]
        if not np.array_equal(next_obs[:-c], self._last_obs[c:]):
            raise ValueError(
                "next_obs does not follow the previous observation: its first frame_stack - 1 frames must equal the "
                "last frame_stack - 1 frames of the observation passed before (pass the env's 'pixels', not "
                "'prev_pixels'; call reset() at every episode start)"
            )
        self._write(next_obs[-c:], action, float(reward), bool(terminated), self._timeline.next_episode_step())
        self._last_obs = next_obs.copy()
        self._episode_open = not (terminated or truncated)

    # ---- checkpoints ---------------------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue later from this moment, for ``load_state_dict()``.

        With ``storage_dir``: the counters, the episode bookkeeping and the sampling generator's state (kilobytes);
        the arrays are flushed to their files, and an undo log starts. Save the state before the next ``add()`` or
        ``reset()``: that write takes the checkpoint as saved and drops the log it no longer needs. Without
        ``storage_dir``: also a copy of every array.
        """
        timeline = self._timeline.state_dict()
        state: dict[str, Any] = {
            "capacity": self.capacity,
            "frame_shape": self.frame_shape,
            "frame_stack": self.frame_stack,
            "action_dim": self.action_dim,
            "next_g": timeline["next_g"],
            "num_anchors_live": timeline["num_anchors_live"],
            "episode_open": self._episode_open,
            "last_obs": None if self._last_obs is None else self._last_obs.copy(),
            "rng": timeline["rng"],
        }
        return {**state, **self._storage.state_dict(self._timeline.next_g)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Return to the moment ``state_dict()`` returned ``state`` (in this process or a later one).

        Raises:
            ValueError: ``state`` is of a buffer of another geometry, or its arrays are elsewhere: a buffer with
                ``storage_dir`` needs the same files (the storage id tells), whose undo log must still be there.
        """
        geometry = ("capacity", "frame_shape", "frame_stack", "action_dim")
        mine = (self.capacity, self.frame_shape, self.frame_stack, self.action_dim)
        theirs = tuple(tuple(state[k]) if k == "frame_shape" else state[k] for k in geometry)
        if theirs != mine:
            raise ValueError(
                f"state is of a ReplayBuffer with {dict(zip(geometry, theirs))}, "
                f"this one has {dict(zip(geometry, mine))}"
            )
        self._storage.load_state_dict(state)
        self._timeline.load_state_dict(state)
        self._episode_open = bool(state["episode_open"])
        self._last_obs = None if state["last_obs"] is None else np.array(state["last_obs"], dtype=np.uint8)
        if self._mirror is not None:  # the host arrays are the truth: the device copy follows them
            self._mirror.refresh(self._storage.frames)

    def delete_storage(self) -> None:
        """Remove ``storage_dir`` and its files (once the run that needed them is over); the buffer is unusable then."""
        if self.storage_dir is None:
            return
        self._storage.delete()
        self._timeline.step = None
        self._mirror = None

    # ---- reading -------------------------------------------------------------------------------------------------

    def __len__(self) -> int:
        """Transitions that can be sampled now."""
        return len(self._timeline)

    def sample(self, batch_size: int, device: str | torch.device = "cpu") -> Batch:
        """Sample ``batch_size`` transitions uniformly, with replacement, as torch tensors on ``device``.

        The frames are gathered on ``device`` when the buffer keeps them there (``device`` of the constructor), else
        on the host and copied over.

        Raises:
            ValueError: ``batch_size`` is not a positive int.
            RuntimeError: the buffer holds no transition yet.
        """
        batch_size = _check_int("batch_size", batch_size, 1)
        if len(self) == 0:
            raise RuntimeError("sample() needs at least one transition: add() some steps first")
        at = self._timeline.gather(self._timeline.sample_anchors(batch_size))
        store, k = self._storage, self.frame_stack

        device = resolved(device)
        if self._mirror is not None and device == self._mirror.device:  # gathered on the device
            frames = self._mirror.gather(at.window)  # (B, k+2, C, H, W)
        else:
            frames = torch.from_numpy(store.frames[at.window]).to(device)  # (B, k+2, C, H, W)
        shape = (batch_size, *self.obs_shape)
        not_first = torch.from_numpy(~at.first).to(device)
        prev_action = store.actions[at.previous] * (~at.first)[:, None]
        return Batch(
            prev_obs=frames[:, 0:k].reshape(shape) * not_first[:, None, None, None],
            obs=frames[:, 1 : k + 1].reshape(shape).contiguous(),
            next_obs=frames[:, 2 : k + 2].reshape(shape).contiguous(),
            prev_action=torch.from_numpy(prev_action).to(device),
            action=torch.from_numpy(store.actions[at.anchor]).to(device),
            reward=torch.from_numpy(store.rewards[at.anchor][:, None]).to(device),
            not_done=torch.from_numpy(1.0 - store.terminated[at.anchor][:, None].astype(np.float32)).to(device),
        )

    def __repr__(self) -> str:
        return (
            f"ReplayBuffer(capacity={self.capacity}, frame_shape={self.frame_shape}, frame_stack={self.frame_stack}, "
            f"action_dim={self.action_dim}, len={len(self)})"
        )
