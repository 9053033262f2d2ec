"""benchmarks/gpu_check.py: its --quick run on CPU writes the JSON and markdown it documents, its CPU numerics pass and
every CUDA-only part says it was skipped; on a CUDA machine, an agent's update makes no host sync."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parent.parent
CHECK = REPO / "benchmarks" / "gpu_check.py"


def run(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(CHECK), *args], capture_output=True, text=True, timeout=timeout, cwd=REPO
    )


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("gpu-check")
    proc = run("--quick", "--out", str(out))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return json.loads((out / "gpu_check.json").read_text()), (out / "gpu_check.md").read_text()


def test_quick_writes_every_part(quick):
    result, md = quick
    assert result["schema"] == 1 and result["quick"] is True
    assert set(result) >= {"machine", "numerics", "updates", "end_to_end", "concurrency", "wall_s", "command"}
    for title in ("## numerics", "## updates", "## end_to_end", "## concurrency"):
        assert title in md
    assert result["machine"]["cuda"] == torch.cuda.is_available()


def test_quick_numerics_pass_and_cover_every_agent(quick):
    from resact_bench.agent_files import AGENTS

    numerics = quick[0]["numerics"]
    assert numerics["passed"] is True
    rows = numerics["rows"]
    assert {r["agent"] for r in rows} >= set(AGENTS)
    for agent in AGENTS:
        comparisons = {r["comparison"]: r for r in rows if r["agent"] == agent}
        assert {"cuda fp32 vs cpu fp32", "cuda tf32 vs cpu fp32", "cuda bf16 vs cuda fp32"} <= set(comparisons)
        if not torch.cuda.is_available():
            assert all(comparisons[c]["status"] == "skipped: no CUDA" for c in comparisons if c.startswith("cuda"))
            substitute = comparisons["cpu channels_last vs cpu fp32 (substitute)"]
            assert substitute["status"] == "passed" and substitute["required"] is True
            assert substitute["max_rel_diff"] < 1e-3 and substitute["losses"]
            assert any(k.startswith("[2].") and "actor" in k for k in substitute["losses"])  # the delayed actor ran
    for comparison in ("device replay vs host replay", "augment on cuda vs host"):
        (row,) = [r for r in rows if r["comparison"] == comparison]
        assert row["status"] == ("passed" if torch.cuda.is_available() else "skipped: no CUDA")


def test_quick_times_updates_and_runs(quick):
    from resact_bench.agent_files import AGENTS

    result = quick[0]
    rows = result["updates"]["rows"]
    assert [r["agent"] for r in rows] == list(AGENTS)
    assert all(r["eager_ms"] > 0 for r in rows)
    if not torch.cuda.is_available():
        assert all(r["compile_status"].startswith("skipped: no CUDA") for r in rows)
        assert all(r["sync_free"] == "skipped: no CUDA" for r in rows)
        assert result["end_to_end"]["substitute"].startswith("substitute: cpu")
    e2e = result["end_to_end"]["row"]
    assert e2e["processes"] == 1 and e2e["status"] == "passed" and e2e["mean_sps"] > 0
    concurrency = result["concurrency"]["rows"]
    assert [r["processes"] for r in concurrency] == [1, 2]
    pair = concurrency[1]
    assert pair["status"] == "passed" and len(pair["sps"]) == 2 and pair["worst_over_solo"] > 0


@pytest.mark.slow
def test_the_compile_harness_runs_on_cpu(tmp_path):
    """torch.compile of an agent's update (dynamo with the eager backend: no code generation, so it is quick)."""
    proc = run(
        "--quick",
        "--parts",
        "updates",
        "--agents",
        "sac_pixel",
        "--compile-on-cpu",
        "--compile-backend",
        "eager",
        "--out",
        str(tmp_path),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (row,) = json.loads((tmp_path / "gpu_check.json").read_text())["updates"]["rows"]
    assert row["compile_status"] == "compiled (eager)" and row["compiled_ms"] > 0 and row["graphs"] >= 1


def _load_numerics():
    """``benchmarks/agent_numerics.py``, the check's inputs (it imports only the library)."""
    spec = importlib.util.spec_from_file_location("agent_numerics_for_tests", CHECK.parent / "agent_numerics.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("name", ["sac_pixel_resact", "deeprad_resact"])
def test_an_update_on_cuda_makes_no_host_sync(name):
    """With its batch already on the GPU, one update (critic, actor, temperature, targets) queues work without ever
    waiting for the GPU: torch.cuda.set_sync_debug_mode("error") raises at any synchronising call."""
    from resact_bench.agent_files import load_agent, make_agent_learner
    from resact_bench.perf.fastpath import select_fast_path
    from resact_bench.replay.buffer import ReplayBuffer

    check = _load_numerics()
    module = load_agent(name)
    args = check.small_args(module, True, 8)
    size = args.image_size
    buffer = check.fill(ReplayBuffer(200, (3, size, size), 3, 6, seed=0, device="cuda"), size)
    fast = select_fast_path("cuda", bf16="off", channels_last=True)
    learner = make_agent_learner(module, args, device="cuda")
    fast.prepare(*[m for m in learner.values() if isinstance(m, torch.nn.Module)])
    with fast.autocast():
        module.update(buffer.sample(8, "cuda"), 1, args, **learner)  # warm-up: cuDNN's first calls may sync
    batch = buffer.sample(8, "cuda")
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        with fast.autocast():
            losses = module.update(batch, 2, args, **learner)
    finally:
        torch.cuda.set_sync_debug_mode("default")
    assert all(v.is_cuda for v in losses.values())
