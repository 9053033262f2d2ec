"""resact_bench.training.provenance: the facts a run's provenance.json and a benchmark's machine record share, said
once."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import resact_bench as rb
from resact_bench.perf import hardware
from resact_bench.training import provenance

REPO = Path(__file__).resolve().parents[1]


def test_importing_it_needs_no_torch():
    script = (
        "import sys; import resact_bench.training.provenance, resact_bench.training.records; "
        "assert 'torch' not in sys.modules, 'torch was imported'"
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_git_state_of_a_checkout_and_of_a_folder_outside_one(tmp_path):
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True)
    state = provenance.git_state(REPO / "resact_bench" / "training" / "provenance.py")  # a file: its folder's checkout
    if head.returncode == 0:
        assert state["git_commit"] == head.stdout.strip() and isinstance(state["git_dirty"], bool)
    outside = subprocess.run(["git", "-C", str(tmp_path), "rev-parse"], capture_output=True).returncode != 0
    if outside:
        assert provenance.git_state(tmp_path) == {"git_commit": None, "git_dirty": None}


def test_versions_and_host():
    assert provenance.resact_bench_version() == rb.__version__
    assert provenance.package_version("gymnasium") and provenance.package_version("no-such-distribution-xyz") is None
    facts = provenance.host()
    assert set(facts) == {"hostname", "cpu", "python"} and facts["cpu"] and facts["python"].startswith("3.")
    assert facts["cpu"] == hardware.cpu_model()  # the one probe of the machine, as the bf16 choice reads it


def test_device_facts_and_precision_on_cpu():
    facts = provenance.device_facts("cpu")
    assert facts["device"] == "cpu" and facts["gpu"] is None and isinstance(facts["bf16_supported"], bool)
    assert provenance.precision_of(None, "cpu") == ("fp32", "the agent has no --bf16 flag")
    assert provenance.precision_of("on", "cpu")[0] == "bf16" and provenance.precision_of("off", "cpu")[0] == "fp32"
    assert set(provenance.threads()) >= {"torch_threads", "torch_interop_threads", "available_cores", "env"}
    assert provenance.threads()["available_cores"] == hardware.available_cores()
