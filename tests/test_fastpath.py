"""The CPU fast path (resact_bench.perf: fastpath, precision, threads, fp32_check): channels_last, autocast, bf16
detection, thread settings and the check against fp32."""

from __future__ import annotations

import re

import pytest
import torch
import torch.nn as nn

from resact_bench.perf import hardware, precision
from resact_bench.perf.fastpath import select_fast_path, to_channels_last
from resact_bench.perf.fp32_check import TOLERANCES, check_against_fp32, compare_outputs, tolerance
from resact_bench.perf.precision import autocast, bf16_support
from resact_bench.perf.threads import set_threads


def small_net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(
        nn.Conv2d(6, 8, 3, stride=2),
        nn.ReLU(),
        nn.Conv2d(8, 8, 3),
        nn.ReLU(),
        nn.Flatten(),
        nn.Linear(8 * 5 * 5, 4),
        nn.LayerNorm(4),
    )


def test_to_channels_last():
    net, x, v = small_net(), torch.rand(2, 6, 15, 15), torch.rand(2, 3)
    out = to_channels_last(net, x, v)
    assert out[0] is net and net[0].weight.is_contiguous(memory_format=torch.channels_last)
    assert out[1].is_contiguous(memory_format=torch.channels_last) and torch.equal(out[1], x)
    assert out[2] is v  # not 4-d: unchanged
    assert x.is_contiguous()  # the caller's tensor is not modified
    with pytest.raises(TypeError, match="expected torch.nn.Module or torch.Tensor, got list"):
        to_channels_last([1])


def test_autocast():
    a, b = torch.rand(4, 4), torch.rand(4, 4)
    with autocast(torch.float32):
        assert (a @ b).dtype == torch.float32
    with autocast(torch.bfloat16, "cpu"):
        assert (a @ b).dtype == torch.bfloat16
    with pytest.raises(ValueError, match="dtype must be torch.float32, torch.bfloat16 or torch.float16"):
        autocast(torch.int8)


def test_bf16_support_reasons(monkeypatch):
    supported, reason = bf16_support("cpu")
    assert isinstance(supported, bool) and reason
    if not torch.backends.mkldnn.is_available():
        pytest.skip("this torch has no oneDNN")
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset({"avx2", "amx_bf16"}))
    monkeypatch.setattr(precision, "_mkldnn_bf16_supported", lambda: True)
    assert bf16_support("cpu") == (
        True,
        f"the CPU has bf16 in hardware (amx_bf16; torch CPU capability {torch.backends.cpu.get_cpu_capability()})",
    )
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset({"avx512f"}))
    supported, reason = bf16_support("cpu")
    assert not supported and "emulate bf16 with AVX-512, no faster than fp32" in reason
    monkeypatch.setattr(precision, "_mkldnn_bf16_supported", lambda: False)
    supported, reason = bf16_support("cpu")
    assert not supported and "reference kernels, several times slower than fp32" in reason


def test_select_fast_path():
    supported, why = bf16_support("cpu")
    default = select_fast_path("cpu")
    assert default.channels_last and default.dtype == torch.float32 and default.name == "channels_last"
    assert default.reason.startswith("fp32 (bf16='off', the default)")
    auto = select_fast_path("cpu", bf16="auto")
    assert auto.channels_last and auto.dtype == (torch.bfloat16 if supported else torch.float32)
    assert why in auto.reason and auto.reason.startswith("bf16 (bf16='auto')" if supported else "fp32 (bf16='auto')")
    off = select_fast_path("cpu", bf16="off", channels_last=False)
    assert off.name == "fp32" and off.to_dict()["dtype"] == "float32"
    on = select_fast_path("cpu", bf16="on")
    assert on.name == "channels_last+bf16" and on.reason.startswith("bf16 forced")
    assert (on.num_threads, on.interop_threads) == (torch.get_num_threads(), torch.get_num_interop_threads())
    with pytest.raises(ValueError, match=re.escape("bf16 must be 'auto', 'on' or 'off', got 'yes'")):
        select_fast_path("cpu", bf16="yes")


def test_default_is_fp32_with_tf32_on_a_bf16_gpu(monkeypatch):
    """On a (mocked) CUDA device with bf16 hardware the default stays fp32, as the official code; TF32 is allowed."""
    monkeypatch.setattr(precision, "bf16_support", lambda device="cpu": (True, "Mock H100 supports bf16"))
    before = torch.get_float32_matmul_precision()
    try:
        torch.set_float32_matmul_precision("highest")
        default = select_fast_path("cuda")
        assert default.dtype == torch.float32 and "TF32 allowed" in default.reason
        assert torch.get_float32_matmul_precision() == "high"
    finally:
        torch.set_float32_matmul_precision(before)
    assert select_fast_path("cuda", bf16="auto").dtype == torch.bfloat16  # opt-in only
    assert precision.precision("off", "cuda")[0] == torch.float32
    assert not precision.allow_tf32("cpu")


def test_set_threads():
    before = torch.get_num_threads(), torch.get_num_interop_threads()
    assert set_threads() == before
    assert set_threads(before[0], before[1]) == before  # the current counts: always allowed
    try:
        assert set_threads(1)[0] == 1
    finally:
        torch.set_num_threads(before[0])
    with pytest.raises(ValueError, match=re.escape("num_threads must be an int >= 1 or None, got 0")):
        set_threads(0)


def test_channels_last_matches_fp32_with_the_same_random_draws():
    net, x = small_net(), torch.rand(4, 6, 15, 15)
    params_before = [p.detach().clone() for p in net.parameters()]
    ids_before = [id(p) for p in net.parameters()]

    def losses(obs):
        z = net(obs)
        noise = torch.randn_like(z)  # a draw inside, like SAC's rsample
        loss = (z + noise).square().mean()
        grads = torch.autograd.grad(loss, list(net.parameters()))
        return {"loss": loss, "grad_conv0": grads[0], "noise": noise}

    torch.manual_seed(123)
    expected_next = torch.rand(3)
    torch.manual_seed(123)
    check = check_against_fp32(losses, (x,), rtol=1e-4, atol=1e-6, fast=select_fast_path(bf16="off"), modules=(net,))
    assert torch.equal(torch.rand(3), expected_next)  # the caller's generator is untouched
    assert check.passed and check.setting == "channels_last", str(check)
    assert set(check.outputs) == {"loss", "grad_conv0", "noise"}
    assert check.outputs["noise"]["max_abs_diff"] == 0.0  # the same noise in both runs
    assert check.max_rel_diff < 1e-3 and check.max_norm_rel_diff < 1e-5
    # the modules are restored exactly: same Parameter objects, values, and contiguous layout; inputs untouched
    assert [id(p) for p in net.parameters()] == ids_before
    assert all(torch.equal(p, q) and p.is_contiguous() for p, q in zip(net.parameters(), params_before))
    assert x.is_contiguous()


def test_bf16_differences_are_measured_and_judged():
    a, b = torch.rand(64, 64), torch.rand(64, 64)
    fast = select_fast_path(bf16="on")  # a matmul, cheap in bf16 on any CPU
    strict = check_against_fp32(lambda a, b: (a @ b, (a @ b).sum()), (a, b), rtol=1e-6, atol=0.0, fast=fast)
    assert not strict.passed and strict.max_rel_diff > 1e-4 and set(strict.outputs) == {"[0]", "[1]"}
    loose = check_against_fp32(lambda a, b: (a @ b).sum(), (a, b), rtol=2e-2, atol=0.0, fast=fast)
    assert loose.passed and 0 < loose.max_rel_diff < 2e-2
    assert "passed" in str(loose) and "FAILED" in str(strict)


def test_check_errors_and_nan():
    fast = select_fast_path(bf16="off")
    nan = check_against_fp32(lambda: torch.tensor([1.0, float("nan")]), (), rtol=1.0, atol=1.0, fast=fast)
    assert not nan.passed and nan.max_rel_diff == float("inf")
    with pytest.raises(TypeError, match="fn must return tensors or numbers"):
        check_against_fp32(lambda: "loss", (), rtol=0, atol=0, fast=fast)
    flip = iter([{"a": 1.0}, {"b": 1.0}])
    with pytest.raises(ValueError, match=re.escape("fn returned ['a'] in fp32 but ['b'] in the fast setting")):
        check_against_fp32(lambda: next(flip), (), rtol=0, atol=0, fast=fast)
    with pytest.raises(ValueError, match=re.escape("rtol must be a number >= 0, got -1")):
        check_against_fp32(lambda: 1.0, (), rtol=-1, atol=0, fast=fast)


def test_compare_outputs_judges_results_computed_apart():
    """The comparison gpu_check.py makes between devices: two results computed elsewhere, same names, same rules."""
    ref = {"[1].critic_loss": 1.0, "[2].actor_loss": -2.0}
    close = compare_outputs(ref, {"[1].critic_loss": 1.0 + 1e-6, "[2].actor_loss": -2.0}, *TOLERANCES["fp32"], "cuda")
    assert close.passed and close.setting == "cuda" and set(close.outputs) == set(ref)
    assert close.outputs["[2].actor_loss"]["max_abs_diff"] == 0.0
    far = compare_outputs(ref, {"[1].critic_loss": 1.1, "[2].actor_loss": float("nan")}, *TOLERANCES["tf32"])
    assert not far.passed and far.max_rel_diff == float("inf")
    assert tolerance(torch.float32) == TOLERANCES["fp32"] and tolerance(torch.bfloat16) == TOLERANCES["bf16"]
    with pytest.raises(ValueError, match=re.escape("fn returned ['a'] in fp32 but ['b'] in the fast setting")):
        compare_outputs({"a": 1.0}, {"b": 1.0}, 0, 0)
