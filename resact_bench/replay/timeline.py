"""The ring's index timeline: which slots form a sampleable transition and which frames each one reads.

Kept apart from the storage so that the sampling rule (and its use of the generator, which fixes what an agent
learns) can be read and checked without the arrays' bookkeeping.

Timeline (``k = 3``; global slot ``g`` grows forever, the ring position is ``g % capacity``)::

    g       0    1    2    3    4    5    6    7
    frame   f0   f1   f2   f3   f0'  f1'  f2'  f3'     f0, f0' = reset frames
    action  .    a0   a1   a2   .    a0'  a1'  a2'     a_t is stored with the frame it produced
    reward  .    r0   r1   r2   .    r0'  r1'  r2'
    step    0    1    2    3    0    1    2    3       episode start e = g - step

The transition at time ``t`` of an episode is *anchored* at ``g`` with ``step[g] = t + 1``. With ``e = g - step[g]``,
the stack ending at slot ``f`` holds frames ``max(f - k + 1, e), ..., f``: the reset frame pads the stack, as in
Gymnasium's ``FrameStackObservation(padding_type="reset")``. So one gather of the ``k + 2`` frames
``max(g - k - 1 + m, e)``, ``m = 0 .. k + 1``, yields all three stacks::

    o_{t+1} = window[2 : k+2]       (ends at g)        a_t = action[g],  r_t = reward[g]
    o_t     = window[1 : k+1]       (ends at g - 1)    not_done = 1 - terminated[g]
    o_{t-1} = window[0 : k]         (ends at g - 2)    a_{t-1} = action[g - 1]
    o_{t-1} and a_{t-1} are zeros when t = 0 (step[g] = 1), as the PreviousStep wrapper gives at reset.

E.g. anchor ``g = 3`` above (``t = 2``) reads frames ``f0 f0 f1 f2 f3``: ``o_{t-1} = f0 f0 f1``,
``o_t = f0 f1 f2``, ``o_{t+1} = f1 f2 f3``. Anchor ``g = 5`` (``t = 0``) reads ``f0' f0' f0' f0' f1'``.

Valid anchors: a slot with ``step >= 1`` (a reset slot is no transition) whose oldest frame read,
``g - min(step, k + 1)``, has not been overwritten by the write head, i.e. is ``>= max(0, next_g - capacity)``.
The next observation always exists, because it is the anchor itself.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

__all__ = ["Gather", "Timeline"]


class Gather(NamedTuple):
    """The ring positions a batch of anchors reads (see the module docstring)."""

    window: np.ndarray
    """``(B, k + 2)``: the frames of ``o_{t-1}``, ``o_t``, ``o_{t+1}`` together, oldest first."""
    anchor: np.ndarray
    """``(B,)``: the slot of ``a_t``, ``r_t``, ``terminated`` (and the newest frame)."""
    previous: np.ndarray
    """``(B,)``: the slot of ``a_{t-1}``."""
    first: np.ndarray
    """``(B,)`` bool: ``t = 0``, where ``o_{t-1}`` and ``a_{t-1}`` are zeros."""


class Timeline:
    """The write head, the count of live anchors and the sampling generator over a ring's ``step`` array.

    ``step`` is the storage's array (each slot's agent step within its episode, 0 for a reset frame); the timeline
    reads it and never writes it.
    """

    def __init__(self, capacity: int, frame_stack: int, step: np.ndarray, seed: int) -> None:
        self.capacity, self.frame_stack, self.step = capacity, frame_stack, step
        self.rng = np.random.default_rng(int(seed))
        self.next_g = 0  # global index of the next slot to write
        self.num_anchors_live = 0  # live slots with step >= 1

    @property
    def next_slot(self) -> int:
        return self.next_g % self.capacity

    def next_episode_step(self) -> int:
        """The ``step`` of an ``add()`` now: one more than the last slot written, which is this episode's."""
        return int(self.step[(self.next_g - 1) % self.capacity]) + 1

    def advance(self, replaced_step: int, step: int) -> None:
        """Count the slot just written: ``step`` in place of ``replaced_step`` (what the slot held before)."""
        if self.next_g >= self.capacity and replaced_step >= 1:  # overwrote an anchor
            self.num_anchors_live -= 1
        if step >= 1:
            self.num_anchors_live += 1
        self.next_g += 1

    @property
    def oldest_live(self) -> int:
        return max(0, self.next_g - self.capacity)

    def is_valid(self, g: np.ndarray) -> np.ndarray:
        """For global anchors ``g`` (all live): is a transition and reads no overwritten frame."""
        step = self.step[g % self.capacity]
        return (step >= 1) & (g - np.minimum(step, self.frame_stack + 1) >= self.oldest_live)

    def __len__(self) -> int:
        oldest = self.oldest_live
        # Only the k + 1 oldest live slots can read a frame the write head has overwritten.
        tail = np.arange(oldest, min(oldest + self.frame_stack + 1, self.next_g))
        step = self.step[tail % self.capacity]
        lost = np.count_nonzero((step >= 1) & (tail - np.minimum(step, self.frame_stack + 1) < oldest))
        return self.num_anchors_live - int(lost)

    def sample_anchors(self, batch_size: int) -> np.ndarray:
        """Uniform over the valid anchors: draw live slots, redraw the invalid ones (reset slots, the ring's tail)."""
        lo, hi = self.oldest_live, self.next_g
        g = self.rng.integers(lo, hi, size=batch_size)
        bad = ~self.is_valid(g)
        for _ in range(32):
            if not bad.any():
                return g
            g[bad] = self.rng.integers(lo, hi, size=int(bad.sum()))
            bad[bad] = ~self.is_valid(g[bad])
        valid = np.arange(lo, hi)  # rare (a ring mostly made of reset slots): enumerate instead
        valid = valid[self.is_valid(valid)]
        g[bad] = self.rng.choice(valid, size=int(bad.sum()))
        return g

    def gather(self, g: np.ndarray) -> Gather:
        """The ring positions anchors ``g`` read."""
        k, cap = self.frame_stack, self.capacity
        step = self.step[g % cap]
        episode_start = g - step
        window = np.maximum(g[:, None] + np.arange(-k - 1, 1), episode_start[:, None])  # (B, k+2)
        return Gather(window=window % cap, anchor=g % cap, previous=(g - 1) % cap, first=step == 1)

    def state_dict(self) -> dict[str, Any]:
        return {"next_g": self.next_g, "num_anchors_live": self.num_anchors_live, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.next_g = int(state["next_g"])
        self.num_anchors_live = int(state["num_anchors_live"])
        self.rng.bit_generator.state = state["rng"]
