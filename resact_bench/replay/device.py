"""A copy of the ring's frames on a device (a GPU), so batches are gathered there and no batch of frames crosses from
host to device (a batch of 128 at 108 px is 22 MB of frames); each step copies one frame over (tens of kB).

The host arrays stay the source of truth (checkpoints, resume): ``refresh()`` copies them over again.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["DeviceMirror", "resolved"]


def resolved(device: str | torch.device) -> torch.device:
    """``device`` with its index: ``cuda`` means the current CUDA device, as tensors made there report it."""
    device = torch.device(device)
    if device.type == "cuda" and device.index is None:
        return torch.device("cuda", torch.cuda.current_device())
    return device


class DeviceMirror:
    """``capacity`` frames of ``frame_shape`` on ``device``, written as the host ring is."""

    def __init__(self, capacity: int, frame_shape: tuple[int, int, int], device: str | torch.device) -> None:
        self.frames = torch.zeros((capacity, *frame_shape), dtype=torch.uint8, device=resolved(device))

    @property
    def device(self) -> torch.device:
        return self.frames.device

    def write(self, i: int, frame: np.ndarray) -> None:
        self.frames[i].copy_(torch.from_numpy(np.ascontiguousarray(frame)))

    def gather(self, slots: np.ndarray) -> torch.Tensor:
        return self.frames[torch.from_numpy(slots).to(self.device)]

    def refresh(self, host_frames: np.ndarray) -> None:
        self.frames.copy_(torch.from_numpy(np.ascontiguousarray(host_frames)))
