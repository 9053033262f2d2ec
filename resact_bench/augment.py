"""Batched image augmentations for pixel RL, in torch, one random offset per sample.

- ``random_crop``: a random ``out_size`` window of each image (RAD "crop", CURL).
- ``random_translate``: each image placed at a random offset in a zero canvas of ``out_size`` (RAD "translate").
- ``random_shift``: replicate-pad by ``pad`` pixels, then a random crop back to the input size (DrQ, DrQ-v2).
- ``center_crop``, ``center_translate``: the deterministic versions, for evaluation and acting.

Every function takes one or more ``(B, C, H, W)`` tensors of the same ``B``, ``H``, ``W`` (any dtype and device, e.g.
``o_{t-1}``, ``o_t`` and ``o_{t+1}`` of a batch) and applies the SAME offset to all tensors of one sample, so a
frame difference or a latent transition sees one consistent view. Offsets are drawn with ``torch.randint`` from
``generator`` (a ``torch.Generator``; the default generator of the images' device when None), then all samples are
cut at once, with no per-sample Python loop:

- **On the host** (CPU tensors of a dtype numpy holds, without grad: the agents' uint8 frames), by numpy, in one
  thread: one fancy-index gather (crop, shift) or scatter (translate, straight into the zero canvas, no padded copy)
  over a strided view of all windows. Host-side batch work stays off torch's OpenMP pool, whose parallel regions
  each wait for a descheduled thread when another process holds a core: there the torch gather below, which copies
  window by window, collapsed (``benchmarks/README.md``, "Shared cores", has the figures).
- **On a device** (and for dtypes numpy lacks, e.g. bfloat16), by one ``index_select`` over a strided view of all
  windows: one kernel on a GPU.

Both give the same pixels for the same offsets (``tests/test_augment.py`` checks them against a per-sample loop), and
draw the same random numbers.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from numpy.lib.stride_tricks import as_strided

__all__ = ["center_crop", "center_translate", "random_crop", "random_shift", "random_translate"]


def _check(fn: str, imgs: tuple[torch.Tensor, ...]) -> tuple[int, int, int]:
    """(B, H, W) shared by all ``imgs``; raises on anything else."""
    if not imgs:
        raise TypeError(f"{fn}() needs at least one (B, C, H, W) tensor")
    for i, x in enumerate(imgs):
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"{fn}(): image {i} must be a torch.Tensor of shape (B, C, H, W), got {type(x).__name__}")
        if x.ndim != 4:
            raise ValueError(f"{fn}(): image {i} must have shape (B, C, H, W), got {tuple(x.shape)}")
    b, _, h, w = imgs[0].shape
    for i, x in enumerate(imgs[1:], start=1):
        if (x.shape[0], x.shape[2], x.shape[3]) != (b, h, w) or x.device != imgs[0].device:
            raise ValueError(
                f"{fn}(): all images must share B, H, W and device, got {tuple(imgs[0].shape)} on {imgs[0].device} "
                f"and {tuple(x.shape)} on {x.device} (image {i})"
            )
    return b, h, w


def _check_size(fn: str, name: str, value: object, low: int, high: int | None, h: int, w: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{fn}(): {name} must be an int, got {type(value).__name__} {value!r}")
    if value < low or (high is not None and value > high):
        bound = f"between {low} and {high}" if high is not None else f">= {low}"
        raise ValueError(f"{fn}(): {name} must be {bound} for {h}x{w} images, got {value}")
    return value


def _offsets(n: int, high: int, generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    """``n`` offsets in ``[0, high]`` (inclusive: every window is possible)."""
    # RAD's numpy crop draws randint(0, high), never using the last window; DrQ's shift includes it, as we do.
    draw_on = generator.device if generator is not None else device
    return torch.randint(0, high + 1, (n,), generator=generator, device=draw_on).to(device)


# dtypes the host path hands to numpy (torch.Tensor.numpy() shares their memory)
_HOST_DTYPES = frozenset(
    {
        torch.uint8,
        torch.int8,
        torch.int16,
        torch.int32,
        torch.int64,
        torch.float16,
        torch.float32,
        torch.float64,
        torch.bool,
    }
)


def _on_host(x: torch.Tensor) -> bool:
    """Whether ``x`` takes the numpy path: a CPU tensor of a numpy dtype, outside autograd."""
    return x.device.type == "cpu" and x.dtype in _HOST_DTYPES and not x.requires_grad


def _windows(a: np.ndarray, out_h: int, out_w: int, writeable: bool = False) -> np.ndarray:
    """``a`` (B, C, H, W) viewed as (B, H - out_h + 1, W - out_w + 1, C, out_h, out_w): the window at every offset
    of every sample, for any strides of ``a`` (a view: no copy)."""
    b, c, h, w = a.shape
    sb, sc, sh, sw = a.strides
    return as_strided(
        a, (b, h - out_h + 1, w - out_w + 1, c, out_h, out_w), (sb, sh, sw, sc, sh, sw), writeable=writeable
    )


def _crop_host(x: torch.Tensor, top: torch.Tensor, left: torch.Tensor, out_h: int, out_w: int) -> torch.Tensor:
    """``_crop`` by one numpy gather, in this thread: the ``B`` windows copied into a new C-contiguous array."""
    a = x.numpy()
    out = _windows(a, out_h, out_w)[np.arange(a.shape[0]), top.numpy(), left.numpy()]
    return torch.from_numpy(np.ascontiguousarray(out))


def _translate_host(x: torch.Tensor, top: torch.Tensor, left: torch.Tensor, size: int) -> torch.Tensor:
    """Sample ``b`` written at ``(top[b], left[b])`` of a zero ``size x size`` canvas by one numpy scatter."""
    a = x.numpy()
    out = np.zeros((a.shape[0], a.shape[1], size, size), dtype=a.dtype)
    _windows(out, a.shape[2], a.shape[3], writeable=True)[np.arange(a.shape[0]), top.numpy(), left.numpy()] = a
    return torch.from_numpy(out)


def _crop(x: torch.Tensor, top: torch.Tensor, left: torch.Tensor, out_h: int, out_w: int) -> torch.Tensor:
    """Window ``[top[b] : top[b] + out_h, left[b] : left[b] + out_w]`` of each sample ``b``, copied by one gather.

    ``windows`` views the flat buffer as a ``(C, out_h, out_w)`` window starting at every element offset (a view: no
    copy); sample ``b``'s window starts at ``b*C*H*W + top[b]*W + left[b]``, and ``index_select`` copies those ``B``
    windows whole (one kernel on a GPU; host tensors take ``_crop_host``).
    """
    if _on_host(x):
        return _crop_host(x, top, left, out_h, out_w)
    x = x.contiguous()
    b, c, h, w = x.shape
    if b == 0:
        return x.new_empty((0, c, out_h, out_w))
    extent = (c - 1) * h * w + (out_h - 1) * w + out_w  # elements from a window's first to its last, inclusive
    windows = x.view(-1).as_strided((x.numel() - extent + 1, c, out_h, out_w), (1, h * w, w, 1))
    start = torch.arange(b, device=x.device) * (c * h * w) + top * w + left
    return windows.index_select(0, start)  # (B, C, out_h, out_w), contiguous


def random_crop(
    *imgs: torch.Tensor, out_size: int, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, ...]:
    """A random ``out_size x out_size`` window of each sample, the same window across ``imgs``.

    Returns:
        One ``(B, C, out_size, out_size)`` tensor per input, as a tuple (also for a single input).

    Example:
        >>> x = torch.arange(2 * 1 * 4 * 4, dtype=torch.uint8).reshape(2, 1, 4, 4)
        >>> a, b = random_crop(x, x + 100, out_size=3, generator=torch.Generator().manual_seed(0))
        >>> a.shape, bool(((b - a) == 100).all())
        (torch.Size([2, 1, 3, 3]), True)
    """
    b, h, w = _check("random_crop", imgs)
    _check_size("random_crop", "out_size", out_size, 1, min(h, w), h, w)
    top = _offsets(b, h - out_size, generator, imgs[0].device)
    left = _offsets(b, w - out_size, generator, imgs[0].device)
    return tuple(_crop(x, top, left, out_size, out_size) for x in imgs)


def random_translate(
    *imgs: torch.Tensor, out_size: int, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, ...]:
    """Each sample placed at a random offset in a zeroed ``out_size x out_size`` canvas (RAD "translate").

    Placing an ``H x W`` image at ``(dy, dx)`` equals cropping, at ``(out_size - H - dy, out_size - W - dx)``, an
    ``out_size`` window of the image zero-padded by ``out_size - H`` and ``out_size - W`` on each side: so this is a
    zero pad and the same batched crop as ``random_crop``.

    Returns:
        One ``(B, C, out_size, out_size)`` tensor per input, as a tuple (also for a single input).
    """
    b, h, w = _check("random_translate", imgs)
    _check_size("random_translate", "out_size", out_size, max(h, w), None, h, w)
    ph, pw = out_size - h, out_size - w
    dy = _offsets(b, ph, generator, imgs[0].device)  # where each image's top-left corner lands in the canvas
    dx = _offsets(b, pw, generator, imgs[0].device)
    return tuple(
        _translate_host(x, dy, dx, out_size)
        if _on_host(x)
        else _crop(F.pad(x, (pw, pw, ph, ph)), ph - dy, pw - dx, out_size, out_size)
        for x in imgs
    )


def random_shift(
    *imgs: torch.Tensor, pad: int = 4, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, ...]:
    """Shift each sample by up to ``pad`` pixels each way, filling with the edge pixels (DrQ's random shift).

    DrQ-v2 samples a replicate-padded float image with ``grid_sample`` at integer offsets; a replicate pad and a
    crop give the same pixels for any dtype, uint8 included, without the float copy.

    Returns:
        One tensor per input, with the input's shape, as a tuple (also for a single input).
    """
    b, h, w = _check("random_shift", imgs)
    _check_size("random_shift", "pad", pad, 0, None, h, w)
    top = _offsets(b, 2 * pad, generator, imgs[0].device)
    left = _offsets(b, 2 * pad, generator, imgs[0].device)
    return tuple(_crop(_replicate_pad(x, pad), top, left, h, w) for x in imgs)


def _replicate_pad(x: torch.Tensor, pad: int) -> torch.Tensor:
    """``x`` padded by ``pad`` edge pixels on each side of H and W (numpy's "edge" mode on the host)."""
    if _on_host(x):
        return torch.from_numpy(np.pad(x.numpy(), ((0, 0), (0, 0), (pad, pad), (pad, pad)), mode="edge"))
    return F.pad(x, (pad, pad, pad, pad), mode="replicate")


def _one_or_tuple(out: tuple[torch.Tensor, ...]) -> torch.Tensor | tuple[torch.Tensor, ...]:
    return out[0] if len(out) == 1 else out


def center_crop(*imgs: torch.Tensor, out_size: int) -> torch.Tensor | tuple[torch.Tensor, ...]:
    """The central ``out_size x out_size`` window (top-left at ``(H - out_size) // 2``, as RAD's ``center_crop_image``).

    Returns:
        A tensor for one input, a tuple of tensors for several.
    """
    _, h, w = _check("center_crop", imgs)
    _check_size("center_crop", "out_size", out_size, 1, min(h, w), h, w)
    top, left = (h - out_size) // 2, (w - out_size) // 2
    return _one_or_tuple(tuple(x[:, :, top : top + out_size, left : left + out_size] for x in imgs))


def center_translate(*imgs: torch.Tensor, out_size: int) -> torch.Tensor | tuple[torch.Tensor, ...]:
    """The image at the centre of a zeroed ``out_size`` canvas (offset ``(out_size - H) // 2``, as RAD's).

    Returns:
        A tensor for one input, a tuple of tensors for several.
    """
    _, h, w = _check("center_translate", imgs)
    _check_size("center_translate", "out_size", out_size, max(h, w), None, h, w)
    top, left = (out_size - h) // 2, (out_size - w) // 2
    out = []
    for x in imgs:  # one iteration per tensor passed, not per sample
        if _on_host(x):  # numpy, in this thread: acting runs this at batch 1 every step
            canvas = np.zeros((x.shape[0], x.shape[1], out_size, out_size), dtype=x.numpy().dtype)
            canvas[:, :, top : top + h, left : left + w] = x.numpy()
            out.append(torch.from_numpy(canvas))
            continue
        canvas = x.new_zeros((x.shape[0], x.shape[1], out_size, out_size))
        canvas[:, :, top : top + h, left : left + w] = x
        out.append(canvas)
    return _one_or_tuple(tuple(out))
