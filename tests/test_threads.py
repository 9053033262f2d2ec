"""The thread policy (resact_bench.perf.threads): passive OpenMP waiting set before torch loads, the intra-op thread
count and its reason. Each case runs in a fresh interpreter: the wait policy is read once, when torch loads libgomp."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from resact_bench.perf import threads

THREAD_VARS = ("OMP_NUM_THREADS", "OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "MKL_NUM_THREADS")


def fresh(code: str, **env: str) -> dict:
    """Run ``code`` in a new interpreter with no thread variables but ``env``; it prints one JSON line."""
    environ = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    environ.update(env)
    proc = subprocess.run([sys.executable, "-c", code], env=environ, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


REPORT = textwrap.dedent("""
    import json, os, torch
    from resact_bench.perf import hardware, threads
    calls = []
    for device, requested in CALLS:  # configure_threads may be called again: each call sets the count anew
        reason = threads.configure_threads(device, requested)
        calls.append({"reason": reason, "threads": torch.get_num_threads(),
                      "policy_env": threads.policy_env(device, requested, {})})
    print(json.dumps({"calls": calls, "passive": threads.openmp_waits_passively(),
                      "env": os.environ.get("OMP_WAIT_POLICY"), "cores": hardware.available_cores()}))
""")
EARLY = "from resact_bench.perf.threads import set_openmp_env; assert set_openmp_env()"


def report(*calls: tuple[str, int | None]) -> str:
    return REPORT.replace("CALLS", repr(list(calls) or [("cpu", None)]))


def test_importing_the_module_loads_no_torch():
    out = fresh("import json, sys; import resact_bench.perf.threads; print(json.dumps('torch' in sys.modules))")
    assert out is False


def test_set_before_torch_gives_passive_waiting_and_every_core():
    out = fresh(EARLY + report(("cpu", None), ("cpu", 3), ("cuda:0", None)))
    assert out["passive"] and out["env"] == "PASSIVE"
    default, requested, cuda = out["calls"]
    assert default["threads"] == out["cores"] and "passive OpenMP waiting" in default["reason"]
    assert default["reason"].startswith(f"torch threads: {out['cores']} (") and "\n" not in default["reason"]
    # the variables that reproduce it in a subprocess that calls nothing
    assert default["policy_env"] == {"OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": str(out["cores"])}
    assert requested["threads"] == 3 and "as requested" in requested["reason"]
    assert cuda["threads"] == 1 and "GPU" in cuda["reason"] and cuda["policy_env"]["OMP_NUM_THREADS"] == "1"


def test_set_after_torch_is_too_late_and_falls_back_to_one_thread():
    out = fresh("import torch\nfrom resact_bench.perf.threads import set_openmp_env; set_openmp_env()" + report())
    assert out["env"] == "PASSIVE" and not out["passive"]  # set for children, not for this process
    (call,) = out["calls"]
    assert call["threads"] == 1
    if out["cores"] > 1:
        assert "torch was loaded before resact_bench.perf.threads.set_openmp_env()" in call["reason"]


def test_without_the_call_spinning_openmp_gets_one_thread():
    out = fresh(report())
    assert not out["passive"] and out["calls"][0]["threads"] == 1 and out["env"] is None


def test_the_environment_decides_what_it_sets():
    out = fresh(report(), OMP_NUM_THREADS="2", OMP_WAIT_POLICY="PASSIVE")
    assert out["passive"] and out["calls"][0]["threads"] == 2
    assert "OMP_NUM_THREADS=2 from the environment" in out["calls"][0]["reason"]
    out = fresh(
        "from resact_bench.perf.threads import set_openmp_env; assert not set_openmp_env()" + report(),
        OMP_WAIT_POLICY="ACTIVE",
    )  # kept: the user asked for spinning
    assert out["env"] == "ACTIVE" and not out["passive"] and out["calls"][0]["threads"] == 1
    out = fresh("from resact_bench.perf.threads import set_openmp_env; set_openmp_env()" + report(), GOMP_SPINCOUNT="0")
    assert out["env"] is None and out["passive"] and out["calls"][0]["threads"] == out["cores"]


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_a_bad_request_is_refused(bad):
    with pytest.raises(ValueError, match="requested must be an int >= 1 or None"):
        threads.configure_threads("cpu", bad)


def test_policy_env_respects_what_the_environment_decides():
    assert threads.policy_env("cpu", environ={"OMP_WAIT_POLICY": "ACTIVE"}) == {"OMP_NUM_THREADS": "1"}
    assert threads.policy_env("cpu", environ={"OMP_NUM_THREADS": "3"}) == {
        "OMP_WAIT_POLICY": "PASSIVE",
        "OMP_NUM_THREADS": "3",
    }
    assert threads.policy_env("cpu", requested=2, environ={}) == {"OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": "2"}
