"""Tests of the batched augmentations: window contents, one offset per sample shared by all tensors, seeding."""

from __future__ import annotations

import re

import pytest
import torch

from resact_bench.augment import center_crop, center_translate, random_crop, random_shift, random_translate

B, C, H, W = 64, 6, 10, 12


def coords(b: int = B, c: int = C, h: int = H, w: int = W, dtype=torch.float32) -> torch.Tensor:
    """Pixel value = 1 + row * w + col (+ a channel offset): the value says where a pixel came from; 0 is "none"."""
    grid = 1 + torch.arange(h * w, dtype=torch.float32).reshape(h, w)
    img = grid + 1000 * torch.arange(c, dtype=torch.float32)[:, None, None]
    return img.expand(b, c, h, w).to(dtype).clone()


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_random_crop_is_the_source_window_with_offsets_shared_across_tensors():
    x = coords()
    y = coords(c=3) * 2  # another tensor: other channels, same samples
    a, b = random_crop(x, y, out_size=7, generator=gen())
    assert a.shape == (B, C, 7, 7) and b.shape == (B, 3, 7, 7)
    tops, lefts = set(), set()
    for i in range(B):
        top, left = divmod(int(a[i, 0, 0, 0]) - 1, W)  # the window's first pixel says where it starts
        assert torch.equal(a[i], x[i, :, top : top + 7, left : left + 7])
        assert torch.equal(b[i], y[i, :, top : top + 7, left : left + 7])  # the same offset for the second tensor
        tops.add(top)
        lefts.add(left)
    assert tops == set(range(H - 7 + 1)) and lefts == set(range(W - 7 + 1))  # every window, bounds included


def test_random_translate_places_the_image_in_a_zero_canvas():
    x = coords()
    a, b = random_translate(x, x + 5, out_size=16, generator=gen())
    assert a.shape == b.shape == (B, C, 16, 16)
    offsets = set()
    for i in range(B):
        rows, cols = torch.nonzero(a[i, 0], as_tuple=True)
        top, left = int(rows.min()), int(cols.min())
        assert torch.equal(a[i, :, top : top + H, left : left + W], x[i])
        assert int((a[i] != 0).sum()) == C * H * W  # zeros everywhere else
        assert torch.equal(b[i, :, top : top + H, left : left + W], x[i] + 5) and int((b[i] != 0).sum()) == C * H * W
        offsets.add((top, left))
    assert {top for top, _ in offsets} == set(range(16 - H + 1))
    assert {left for _, left in offsets} == set(range(16 - W + 1))


def test_random_shift_equals_a_crop_of_the_replicate_padded_image():
    pad = 2
    x = coords(b=24)
    a, b = random_shift(x, x * 3, pad=pad, generator=gen())
    assert a.shape == b.shape == x.shape
    rows, cols = torch.arange(-pad, H + pad).clamp(0, H - 1), torch.arange(-pad, W + pad).clamp(0, W - 1)
    padded = x[:, :, rows][:, :, :, cols]  # replicate padding, built by index
    shifts = set()
    for i in range(24):
        matches = [
            (dy, dx)
            for dy in range(2 * pad + 1)
            for dx in range(2 * pad + 1)
            if torch.equal(a[i], padded[i, :, dy : dy + H, dx : dx + W])
        ]
        assert len(matches) == 1, matches
        dy, dx = matches[0]
        assert torch.equal(b[i], 3 * padded[i, :, dy : dy + H, dx : dx + W])  # the same shift for the second tensor
        shifts.add(matches[0])
    assert len(shifts) > 5


@pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
@pytest.mark.parametrize(
    "fn, kwargs, size",
    [
        (random_crop, {"out_size": 8}, (8, 8)),
        (random_translate, {"out_size": 14}, (14, 14)),
        (random_shift, {}, (H, W)),
    ],
)
def test_random_ops_keep_dtype_and_return_a_tuple(fn, kwargs, size, dtype):
    x = coords(dtype=dtype) if dtype.is_floating_point else (coords() % 251).to(dtype)
    out = fn(x, **kwargs)
    assert isinstance(out, tuple) and len(out) == 1
    assert out[0].shape == (B, C, *size) and out[0].dtype == dtype and out[0].is_contiguous()


@pytest.mark.parametrize(
    "fn, kwargs", [(random_crop, {"out_size": 8}), (random_translate, {"out_size": 14}), (random_shift, {"pad": 3})]
)
def test_random_ops_follow_the_generator(fn, kwargs):
    x = coords()
    first, again, other = (fn(x, **kwargs, generator=gen(seed)) for seed in (1, 1, 2))
    assert torch.equal(first[0], again[0]) and not torch.equal(first[0], other[0])
    torch.manual_seed(3)
    default = fn(x, **kwargs)
    torch.manual_seed(3)
    assert torch.equal(default[0], fn(x, **kwargs)[0])  # no generator: torch's default one


def test_center_versions():
    x = coords()
    crop = center_crop(x, out_size=7)
    assert isinstance(crop, torch.Tensor) and torch.equal(crop, x[:, :, 1:8, 2:9])  # top (10-7)//2, left (12-7)//2
    canvas = center_translate(x, out_size=16)
    assert isinstance(canvas, torch.Tensor) and canvas.shape == (B, C, 16, 16)
    assert torch.equal(canvas[:, :, 3:13, 2:14], x) and int((canvas != 0).sum()) == x.numel()
    pair = center_crop(x, x + 1, out_size=7)
    assert isinstance(pair, tuple) and torch.equal(pair[1], crop + 1)
    assert isinstance(center_translate(x, x, out_size=12), tuple)


@pytest.mark.parametrize(
    "call, error, message",
    [
        (
            lambda x: random_crop(x, out_size=11),
            ValueError,
            "random_crop(): out_size must be between 1 and 10 for 10x12 images, got 11",
        ),
        (lambda x: random_crop(x, out_size=8.0), TypeError, "random_crop(): out_size must be an int, got float 8.0"),
        (
            lambda x: random_translate(x, out_size=11),
            ValueError,
            "random_translate(): out_size must be >= 12 for 10x12 images, got 11",
        ),
        (lambda x: random_shift(x, pad=-1), ValueError, "random_shift(): pad must be >= 0 for 10x12 images, got -1"),
        (
            lambda x: center_crop(x[0], out_size=4),
            ValueError,
            "center_crop(): image 0 must have shape (B, C, H, W), got (6, 10, 12)",
        ),
        (lambda x: random_crop(out_size=4), TypeError, "random_crop() needs at least one (B, C, H, W) tensor"),
        (
            lambda x: random_crop(x, x.numpy(), out_size=4),
            TypeError,
            "random_crop(): image 1 must be a torch.Tensor of shape (B, C, H, W), got ndarray",
        ),
        (
            lambda x: random_shift(x, x[:, :, :8]),
            ValueError,
            "random_shift(): all images must share B, H, W and device, got (64, 6, 10, 12) on cpu and "
            "(64, 6, 8, 12) on cpu (image 1)",
        ),
    ],
)
def test_errors(call, error, message):
    with pytest.raises(error, match=f"^{re.escape(message)}$"):
        call(coords())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_images_with_a_cpu_generator_match_cpu():
    x = coords()
    on_cpu = random_crop(x, out_size=7, generator=gen(4))[0]
    on_cuda = random_crop(x.cuda(), out_size=7, generator=gen(4))[0]
    assert on_cuda.is_cuda and torch.equal(on_cuda.cpu(), on_cpu)


# Equality with a per-sample loop, on both paths: numpy on the host (CPU tensors of a numpy dtype) and torch's gather
# (devices, bfloat16, tensors in autograd), forced here on CPU. Same offsets, same pixels, same random numbers.

from resact_bench import augment  # noqa: E402


def drawn(seed: int, b: int, high_h: int, high_w: int) -> tuple[list[int], list[int]]:
    """The offsets the random ops draw from ``gen(seed)``: rows first, then columns, each in [0, high]."""
    g = gen(seed)
    return (
        torch.randint(0, high_h + 1, (b,), generator=g).tolist(),
        torch.randint(0, high_w + 1, (b,), generator=g).tolist(),
    )


def frames(b: int, dtype: torch.dtype, contiguous: bool, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Two (b, C, H, W) batches of random pixels; not contiguous: central windows of larger frames, as the agents'
    center_crop gives them."""
    g = gen(seed)
    big = torch.randint(0, 256, (2, b, C, H + 4, W + 6), generator=g, dtype=torch.uint8).to(dtype)
    pair = (big[0], big[1]) if contiguous else (big[0, :, :, 2 : 2 + H, 3 : 3 + W], big[1, :, :, 2 : 2 + H, 3 : 3 + W])
    if contiguous:
        pair = tuple(x[:, :, :H, :W].contiguous() for x in pair)
    return pair


@pytest.fixture(params=["host", "torch"])
def path(request, monkeypatch):
    if request.param == "torch":
        monkeypatch.setattr(augment, "_on_host", lambda x: False)
    return request.param


CASES = [
    (dtype, contiguous, b) for dtype in (torch.uint8, torch.float32) for contiguous in (True, False) for b in (17, 1)
] + [(torch.uint8, True, 0)]


@pytest.mark.parametrize("dtype, contiguous, b", CASES)
def test_random_crop_equals_a_per_sample_loop(path, dtype, contiguous, b):
    x, y = frames(b, dtype, contiguous)
    a, c = random_crop(x, y, out_size=7, generator=gen(5))
    tops, lefts = drawn(5, b, H - 7, W - 7)
    for out, src in ((a, x), (c, y)):
        assert out.shape == (b, C, 7, 7) and out.dtype == dtype and out.is_contiguous()
        for i, (t, l) in enumerate(zip(tops, lefts)):
            assert torch.equal(out[i], src[i, :, t : t + 7, l : l + 7])


@pytest.mark.parametrize("dtype, contiguous, b", CASES)
def test_random_translate_equals_a_per_sample_loop(path, dtype, contiguous, b):
    x, y = frames(b, dtype, contiguous)
    a, c = random_translate(x, y, out_size=16, generator=gen(6))
    dys, dxs = drawn(6, b, 16 - H, 16 - W)  # where each image lands in the canvas
    for out, src in ((a, x), (c, y)):
        assert out.shape == (b, C, 16, 16) and out.dtype == dtype and out.is_contiguous()
        expected = torch.zeros((b, C, 16, 16), dtype=dtype)
        for i, (dy, dx) in enumerate(zip(dys, dxs)):
            expected[i, :, dy : dy + H, dx : dx + W] = src[i]
        assert torch.equal(out, expected)


@pytest.mark.parametrize("dtype, contiguous, b", CASES)
def test_random_shift_equals_a_per_sample_loop(path, dtype, contiguous, b):
    pad = 3
    x, y = frames(b, dtype, contiguous)
    a, c = random_shift(x, y, pad=pad, generator=gen(7))
    tops, lefts = drawn(7, b, 2 * pad, 2 * pad)
    rows, cols = torch.arange(-pad, H + pad).clamp(0, H - 1), torch.arange(-pad, W + pad).clamp(0, W - 1)
    for out, src in ((a, x), (c, y)):
        assert out.shape == (b, C, H, W) and out.dtype == dtype and out.is_contiguous()
        padded = src[:, :, rows][:, :, :, cols]  # replicate padding, built by index
        for i, (t, l) in enumerate(zip(tops, lefts)):
            assert torch.equal(out[i], padded[i, :, t : t + H, l : l + W])


@pytest.mark.parametrize("contiguous", [True, False])
def test_center_translate_is_the_same_on_both_paths(path, contiguous):
    x, y = frames(3, torch.uint8, contiguous)
    a, c = center_translate(x, y, out_size=16)
    for out, src in ((a, x), (c, y)):
        expected = torch.zeros((3, C, 16, 16), dtype=torch.uint8)
        expected[:, :, 3 : 3 + H, 2 : 2 + W] = src
        assert torch.equal(out, expected)


def test_the_host_path_is_numpy_and_the_torch_path_takes_the_rest():
    x = coords(b=4)
    assert augment._on_host(x) and augment._on_host(x.to(torch.uint8))
    assert not augment._on_host(x.to(torch.bfloat16)) and not augment._on_host(x.requires_grad_())
    # bfloat16 (no numpy dtype) takes torch's gather and gives the pixels of the float32 host path
    u = coords(b=8) % 200  # integers below 256: exact in bfloat16
    for fn, kwargs in (
        (random_crop, {"out_size": 7}),
        (random_translate, {"out_size": 16}),
        (random_shift, {"pad": 2}),
    ):
        host = fn(u, **kwargs, generator=gen(9))[0]
        on_torch = fn(u.to(torch.bfloat16), **kwargs, generator=gen(9))[0]
        assert on_torch.dtype == torch.bfloat16 and torch.equal(on_torch.float(), host)


def test_the_host_and_torch_paths_draw_the_same_numbers(monkeypatch):
    x = coords()
    torch.manual_seed(11)
    host = random_translate(x, out_size=16)[0], torch.rand(1)
    monkeypatch.setattr(augment, "_on_host", lambda x: False)
    torch.manual_seed(11)
    on_torch = random_translate(x, out_size=16)[0], torch.rand(1)
    assert torch.equal(host[0], on_torch[0]) and torch.equal(host[1], on_torch[1])  # and the next draw too
