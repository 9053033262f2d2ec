"""The allocator policy (resact_bench.perf.allocator): with it, a freed 100 MB tensor's memory serves the next one
without page faults; without it, glibc maps and faults it in afresh each time. Each case runs in a fresh interpreter."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import textwrap

import pytest

from resact_bench.perf.allocator import TUNING_ENV

MALLOC_VARS = (*TUNING_ENV, "GLIBC_TUNABLES", "LD_PRELOAD")  # the variables the policy defers to, cleared

FAULTS = textwrap.dedent("""
    import json, resource, sys, torch
    from resact_bench.perf.allocator import keep_freed_memory
    line = keep_freed_memory() if sys.argv[1] == "policy" else None
    def faults_per_tensor(rounds=7):  # the median over tensors: a one-off growth of the heap is not the policy
        counts = []
        for _ in range(rounds):
            start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            x = torch.ones(25_000_000)  # 100 MB, written: every page touched
            del x
            counts.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start)
        return sorted(counts)[rounds // 2], counts
    faults_per_tensor()  # the first ones fault in either case
    faults, counts = faults_per_tensor()
    print(json.dumps({"line": line, "faults": faults, "counts": counts}))
""")


def fresh(mode: str, **env: str) -> dict:
    environ = {k: v for k, v in os.environ.items() if k not in MALLOC_VARS}
    environ.update(env)
    proc = subprocess.run(
        [sys.executable, "-c", FAULTS, mode], env=environ, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


glibc_only = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="the policy sets glibc's malloc"
)


@glibc_only
def test_the_policy_reuses_freed_tensor_memory_without_page_faults():
    default, policy = fresh("default"), fresh("policy")
    pages = 100e6 / os.sysconf("SC_PAGE_SIZE")
    assert default["faults"] > 0.5 * pages, default  # glibc's default: each 100 MB tensor mapped and faulted anew
    assert policy["faults"] < 0.01 * pages, policy  # kept: the freed block is the next tensor's
    assert policy["line"].startswith("allocator: glibc malloc keeps freed blocks up to 1024 MiB"), policy["line"]


@glibc_only
@pytest.mark.parametrize(
    ("env", "reason"),
    [
        ({"MALLOC_MMAP_THRESHOLD_": "131072"}, "MALLOC_MMAP_THRESHOLD_ set in the environment"),
        ({"GLIBC_TUNABLES": "glibc.malloc.trim_threshold=131072"}, "GLIBC_TUNABLES sets glibc.malloc"),
    ],
)
def test_an_allocator_chosen_in_the_environment_is_left_alone(env, reason):
    out = fresh("policy", **env)
    assert out["line"] == f"allocator: left as it is ({reason})"
    pages = 100e6 / os.sysconf("SC_PAGE_SIZE")
    assert out["faults"] > 0.5 * pages, out  # the user's small threshold holds: nothing was raised
