"""The learner's fast path (--channels-last, --bf16) against plain fp32, on every agent's own update.

``benchmarks/agent_numerics.py``'s ``check_agent_fast_path`` builds an agent's learner (``make_learner``), runs two
updates (critic only, then with the delayed actor) from the same weights on the same fixed batches in fp32 and in the
fast setting, and compares every loss (``resact_bench.perf.fp32_check.check_against_fp32``). The benchmark's learner
section runs the same check at batch 128 beside its timings.
"""

from __future__ import annotations

import importlib.util

import pytest
import torch

from resact_bench.perf.fastpath import select_fast_path
from resact_bench.perf.fp32_check import TOLERANCES

from .conftest import AGENTS, REPO, load_agent

_spec = importlib.util.spec_from_file_location("agent_numerics_for_tests", REPO / "benchmarks" / "agent_numerics.py")
numerics = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(numerics)

BATCH = 4


def small_args(module):
    """The agent's defaults at batch 4 on 32 px inputs (RAD's translate: a 32 px window in a 40 px canvas)."""
    return numerics.small_args(module, True, BATCH)


@pytest.mark.parametrize("name", AGENTS)
def test_fast_path_losses_match_fp32(name):
    module = load_agent(name)
    # --channels-last in fp32 (--bf16 off, the default): a layout change, equal to fp32 to rounding on every CPU. Not
    # --bf16 auto, which on a CPU with bf16 in hardware (avx512_bf16/amx_bf16) is bf16, and bf16 is meant to differ from
    # fp32 by more than this tolerance (next test); the benchmark's learner section measures it.
    fast = select_fast_path("cpu", bf16="off")
    assert fast.channels_last and fast.dtype == torch.float32
    check = numerics.check_agent_fast_path(module, small_args(module), fast, BATCH)
    assert check.passed, str(check)
    assert check.outputs and all(key.startswith(("[0].losses/", "[1].losses/")) for key in check.outputs)
    assert "[1].losses/actor_loss" in check.outputs and "[0].losses/actor_loss" not in check.outputs  # delayed actor
    assert check.max_norm_rel_diff < 1e-3


def test_the_check_catches_a_lower_precision():
    """bf16 forced (emulated on a CPU without it) changes the losses by far more than the fp32 tolerance: the check
    must say so. Guards against a check that compares a setting with itself."""
    module = load_agent("sac_pixel")
    fast = select_fast_path("cpu", bf16="on")
    assert fast.dtype == torch.bfloat16
    check = numerics.check_agent_fast_path(module, small_args(module), fast, BATCH)
    rtol, atol = TOLERANCES["fp32"]
    assert check.max_rel_diff > rtol and check.max_abs_diff > atol, str(check)


def test_update_is_deterministic_given_the_seed():
    """The same learner seed and batches give bit-identical losses (the check's reference is reproducible)."""
    module = load_agent("rad_resact")
    plain = select_fast_path("cpu", bf16="off", channels_last=False)
    check = numerics.check_agent_fast_path(module, small_args(module), plain, BATCH)
    assert check.passed and check.max_abs_diff == 0.0, str(check)
