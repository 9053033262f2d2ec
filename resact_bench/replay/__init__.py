"""The replay buffer (``buffer.ReplayBuffer``) and its parts: frame storage (``storage``), episode timeline and
stack indexing (``timeline``), memory-mapped files (``mapped``), the undo log that keeps a resumed buffer equal to
the checkpoint (``undo``) and device placement (``device``). It knows nothing about agents."""

from resact_bench.replay.buffer import ReplayBuffer

__all__ = ["ReplayBuffer"]
