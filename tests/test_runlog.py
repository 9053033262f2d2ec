"""Tests of run records: the schema of every file, atomic eval lines, refusal to overwrite, and read_evals."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import subprocess
from pathlib import Path

import pytest
import torch

import resact_bench as rb
from resact_bench.training import runlog
from resact_bench.training.evaluate import EvalResult
from resact_bench.training.runlog import EvalsProblem, RunLogger, read_evals, run_dir_for

REPO = Path(__file__).resolve().parents[1]


@dataclasses.dataclass
class Args:
    env: str = "dmc/cartpole_swingup"
    seed: int = 3
    device: str = "cpu"
    out_dir: Path = Path("runs")
    budgets: tuple[int, ...] = (100, 200)


RESULT = EvalResult(
    returns=[10.0, 20.0],
    return_mean=15.0,
    return_std=5.0,
    mad_mean=0.25,
    episode_env_steps=[1000, 1000],
    metrics={"success": 0.5},
    wall_time_s=1.5,
)
EVAL_FIELDS = {
    "schema",
    "env_steps",
    "agent_steps",
    "wall_time_s",
    "episodes",
    "return_mean",
    "return_std",
    "returns",
    "mad_mean",
    "metrics",
    "time",
}


def make_logger(tmp_path, **kwargs) -> RunLogger:
    return RunLogger(tmp_path / "runs", "rad_resact", "dmc/cartpole_swingup", 3, Args(), source=REPO, **kwargs)


def test_files_follow_schema_1(tmp_path):
    log = make_logger(tmp_path)
    assert log.run_dir == tmp_path / "runs" / "rad_resact" / "dmc__cartpole_swingup" / "seed3"
    log.scalar("losses/critic", 1.0, env_steps=500)
    log.log_eval(1000, 125, RESULT)
    log.log_eval(2000, 250, dataclasses.replace(RESULT, mad_mean=math.nan))
    log.close()

    config = json.loads((log.run_dir / "config.json").read_text())
    assert config == {
        "schema": 1,
        "agent": "rad_resact",
        "task": "dmc/cartpole_swingup",
        "seed": 3,
        "args": {"env": "dmc/cartpole_swingup", "seed": 3, "device": "cpu", "out_dir": "runs", "budgets": [100, 200]},
        "task_spec": rb.spec("dmc/cartpole_swingup").to_dict(),
    }

    prov = json.loads((log.run_dir / "provenance.json").read_text())
    assert set(prov) == {
        "schema",
        "git_commit",
        "git_dirty",
        "resact_bench_version",
        "python",
        "torch_version",
        "device",
        "cpu",
        "gpu",
        "bf16_supported",
        "bf16_reason",
        "precision",
        "precision_reason",
        "threads",
        "allocator",
        "hostname",
        "started_at",
        "argv",
    }
    assert isinstance(prov["bf16_supported"], bool) and prov["bf16_reason"]
    assert (prov["precision"], prov["precision_reason"]) == ("fp32", "the agent has no --bf16 flag")
    assert prov["threads"]["torch_threads"] == torch.get_num_threads() and "OMP_WAIT_POLICY" in prov["threads"]["env"]
    assert prov["schema"] == 1 and prov["device"] == "cpu" and prov["gpu"] is None
    assert prov["allocator"].startswith("allocator: "), prov["allocator"]  # what this process did, or that it did not
    assert prov["resact_bench_version"] == rb.__version__ and prov["torch_version"].startswith("2.")
    assert prov["started_at"].endswith("+00:00") and prov["cpu"]
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:
        assert prov["git_commit"] == head.stdout.strip() and isinstance(prov["git_dirty"], bool)

    text = (log.run_dir / "evals.jsonl").read_text()
    assert text.endswith("\n") and text.count("\n") == 2
    first, second = (json.loads(line) for line in text.splitlines())
    assert set(first) == EVAL_FIELDS
    assert first["schema"] == 1 and (first["env_steps"], first["agent_steps"], first["episodes"]) == (1000, 125, 2)
    assert (first["return_mean"], first["return_std"], first["returns"]) == (15.0, 5.0, [10.0, 20.0])
    assert first["mad_mean"] == 0.25 and first["metrics"] == {"success": 0.5}
    assert 0.0 <= first["wall_time_s"] <= second["wall_time_s"]
    assert second["mad_mean"] is None  # NaN is not JSON: written as null

    summary = json.loads((log.run_dir / "summary.json").read_text())
    assert summary["schema"] == 1 and summary["finished"] is True and summary["env_steps"] == 2000
    assert summary["wall_time_s"] >= second["wall_time_s"]
    assert read_evals(log.run_dir) == ([first, second], [])


def test_tensorboard_x_axis_is_env_steps(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    with make_logger(tmp_path) as log:
        log.scalars({"losses/critic": 2.0, "losses/actor": -1.0}, env_steps=800)
        log.log_eval(1000, 125, RESULT)
    events = EventAccumulator(str(log.run_dir / "tb"))
    events.Reload()
    assert [(e.step, e.value) for e in events.Scalars("losses/critic")] == [(800, 2.0)]
    assert [(e.step, e.value) for e in events.Scalars("eval/return_mean")] == [(1000, 15.0)]
    assert {"eval/mad_mean", "eval/success", "eval/return_std"} <= set(events.Tags()["scalars"])


def test_each_eval_line_is_one_write_then_fsync(tmp_path, monkeypatch):
    log = make_logger(tmp_path)
    calls, real_write, real_fsync = [], runlog.os.write, runlog.os.fsync

    def write(fd, data):
        if fd == log._evals_fd:
            calls.append(("write", bytes(data)))
        return real_write(fd, data)

    def fsync(fd):
        if fd == log._evals_fd:
            calls.append(("fsync", None))
        return real_fsync(fd)

    monkeypatch.setattr(runlog.os, "write", write)
    monkeypatch.setattr(runlog.os, "fsync", fsync)
    log.log_eval(1000, 125, RESULT)
    log.log_eval(2000, 250, RESULT)
    monkeypatch.undo()
    log.close()
    assert [kind for kind, _ in calls] == ["write", "fsync", "write", "fsync"]
    lines = (log.run_dir / "evals.jsonl").read_bytes().splitlines(keepends=True)
    assert [data for kind, data in calls if kind == "write"] == lines  # each whole line, newline included


def test_refuses_to_overwrite_results(tmp_path):
    log = make_logger(tmp_path)
    log.log_eval(1000, 125, RESULT)
    # an unfinished run (crashed, or still running): its evals are results too
    before = {p.name: p.read_bytes() for p in log.run_dir.iterdir() if p.is_file()}
    with pytest.raises(FileExistsError, match=re.escape("already holds the results of an unfinished run")):
        make_logger(tmp_path)
    log.close()
    with pytest.raises(
        FileExistsError,
        match=re.escape(f"{log.run_dir} already holds the results of a finished run; refusing to overwrite them."),
    ):
        make_logger(tmp_path)
    after = {p.name: p.read_bytes() for p in log.run_dir.iterdir() if p.is_file()}
    assert after["evals.jsonl"] == before["evals.jsonl"] and after["config.json"] == before["config.json"]


def test_finished_run_without_evals_is_kept_but_a_crash_before_the_first_eval_is_not(tmp_path):
    make_logger(tmp_path).close(finished=True)
    with pytest.raises(FileExistsError, match="a finished run"):
        make_logger(tmp_path)
    (run_dir_for(tmp_path / "runs", "rad_resact", "dmc/cartpole_swingup", 3) / "summary.json").unlink()
    make_logger(tmp_path).close()  # no evals, no summary: nothing to lose, so it starts afresh


def test_resume_appends(tmp_path):
    log = make_logger(tmp_path)
    log.log_eval(1000, 125, RESULT)
    log.close(finished=False)
    config = (log.run_dir / "config.json").read_bytes()
    with make_logger(tmp_path, resume=True) as resumed:
        resumed.log_eval(2000, 250, RESULT)
    records, problems = read_evals(log.run_dir)
    assert [r["env_steps"] for r in records] == [1000, 2000] and problems == []
    assert (log.run_dir / "config.json").read_bytes() == config
    assert json.loads((log.run_dir / "summary.json").read_text())["finished"] is True


def test_resume_state_cuts_the_log_back_to_the_checkpoint(tmp_path, monkeypatch):
    """A resumed run recomputes the evaluations after its checkpoint: they are dropped, none twice, none missing."""
    clock = [100.0]
    monkeypatch.setattr(runlog.time, "monotonic", lambda: clock[0])
    log = make_logger(tmp_path)
    for steps in (0, 1000):
        clock[0] += 5.0
        log.log_eval(steps, steps // 8, RESULT)
    log.scalar("charts/episodic_return", 1.0, env_steps=1600)
    state = log.state_dict()  # a checkpoint at env step 1600, after two evaluations and 10 s
    assert state == {"evals": 2, "wall_time_s": 10.0, "env_steps": 1600}
    clock[0] += 5.0
    log.log_eval(2000, 250, RESULT)  # after the checkpoint; then the run is killed (no summary)
    kept = (log.run_dir / "evals.jsonl").read_bytes().splitlines(keepends=True)[:2]

    clock[0] = 7.0  # another process: another clock
    with make_logger(tmp_path, resume_state=state) as resumed:
        assert (log.run_dir / "evals.jsonl").read_bytes().splitlines(keepends=True) == kept  # byte for byte
        assert resumed.wall_time_s == 10.0  # continues from the checkpoint's
        clock[0] += 3.0
        record = resumed.log_eval(2000, 250, RESULT)
        assert resumed.state_dict()["evals"] == 3
    assert record["wall_time_s"] == 13.0
    records, problems = read_evals(log.run_dir)
    assert [r["env_steps"] for r in records] == [0, 1000, 2000] and problems == []
    summary = json.loads((log.run_dir / "summary.json").read_text())
    assert summary["finished"] is True and summary["env_steps"] == 2000 and summary["wall_time_s"] == 13.0


def test_resume_state_skips_bad_lines_and_refuses_a_shorter_log(tmp_path):
    log = make_logger(tmp_path)
    log.log_eval(0, 0, RESULT)
    log.close(finished=False)
    path = log.run_dir / "evals.jsonl"
    good = path.read_bytes()
    path.write_bytes(good + b"not json\n" + good.replace(b'"env_steps":0', b'"env_steps":8') + good[:20])
    make_logger(tmp_path, resume_state={"evals": 2, "wall_time_s": 1.0, "env_steps": 8}).close(finished=False)
    assert [r["env_steps"] for r in read_evals(log.run_dir)[0]] == [0, 8]
    assert b"not json" not in path.read_bytes() and path.read_bytes().endswith(b"\n")  # only whole valid lines
    with pytest.raises(ValueError, match=re.escape("holds 2 valid evaluations, but the checkpoint was taken after 3")):
        make_logger(tmp_path, resume_state={"evals": 3, "wall_time_s": 1.0, "env_steps": 8})


def test_close_and_context_manager(tmp_path):
    with pytest.raises(KeyError):
        with make_logger(tmp_path) as log:
            log.scalar("x", 1.0, env_steps=5)
            raise KeyError("crash inside the run")
    assert json.loads((log.run_dir / "summary.json").read_text()) == {
        "schema": 1,
        "finished": False,
        "env_steps": 5,
        "wall_time_s": pytest.approx(0.0, abs=5.0),
    }
    log.close()  # idempotent: summary unchanged
    assert json.loads((log.run_dir / "summary.json").read_text())["finished"] is False
    with pytest.raises(RuntimeError, match=re.escape(f"RunLogger for {log.run_dir} is closed")):
        log.log_eval(1, 1, RESULT)


def test_unregistered_task_names_and_bad_arguments(tmp_path):
    log = RunLogger(tmp_path, "sac_pixel", "my_pkg.tasks:mine/reach", 0, Args(), source=tmp_path)
    log.close()
    assert log.run_dir == tmp_path / "sac_pixel" / "mine__reach" / "seed0"
    config = json.loads((log.run_dir / "config.json").read_text())
    assert config["task"] == "mine/reach" and config["task_spec"] is None
    prov = json.loads((log.run_dir / "provenance.json").read_text())
    if (
        not (tmp_path / ".git").exists()
        and subprocess.run(["git", "-C", str(tmp_path), "rev-parse"], capture_output=True).returncode != 0
    ):
        assert prov["git_commit"] is None and prov["git_dirty"] is None  # not a checkout
    with pytest.raises(TypeError, match=re.escape("args must be a dataclass instance (or a dict), got int")):
        RunLogger(tmp_path, "sac_pixel", "dmc/cartpole_swingup", 0, 5)
    with pytest.raises(ValueError, match=re.escape("agent must be a non-empty name without '/', got 'a/b'")):
        RunLogger(tmp_path, "a/b", "dmc/cartpole_swingup", 0, Args())


def test_read_evals_keeps_good_lines_and_reports_bad_ones(tmp_path):
    with make_logger(tmp_path) as log:
        for steps in (1000, 2000, 3000):
            log.log_eval(steps, steps // 8, RESULT)
    path = log.run_dir / "evals.jsonl"
    good = path.read_text().splitlines()
    wrong_type = json.loads(good[0]) | {"env_steps": "1000"}
    other_schema = json.loads(good[0]) | {"schema": 2}
    missing = {k: v for k, v in json.loads(good[0]).items() if k != "returns"}
    path.write_bytes(
        "\n".join(
            [
                good[0],
                '{"schema": 1, "env_st',
                good[1],
                "",
                json.dumps(wrong_type),
                json.dumps(other_schema),
                json.dumps(missing),
                "[1, 2]",
            ]
        ).encode()
        + b"\n\xff\xfe\n"
        + good[2][: len(good[2]) // 2].encode()  # the last line, cut short by a crash
    )
    records, problems = read_evals(log.run_dir)
    assert [r["env_steps"] for r in records] == [1000, 2000]
    assert [(p.path, p.line) for p in problems] == [(path, n) for n in (2, 4, 5, 6, 7, 8, 9, 10)]
    messages = [p.message for p in problems]
    assert messages[0].startswith("not valid JSON: Unterminated string")
    assert messages[1:7] == [
        "empty line",
        "field 'env_steps' must be int, got str '1000'",
        "schema 2; this reader knows schema 1",
        "field 'returns' is missing",
        "expected a JSON object, got list",
        "not UTF-8: invalid start byte (byte 1)",
    ]
    assert messages[7].startswith("last line cut short, no final newline (the run was interrupted while writing): ")
    assert str(problems[0]) == f"{path}:2: {messages[0]}"


def test_read_evals_without_a_file(tmp_path):
    records, problems = read_evals(tmp_path)
    assert records == [] and problems == [EvalsProblem(tmp_path / "evals.jsonl", None, problems[0].message)]
    assert str(problems[0]).startswith(f"{tmp_path / 'evals.jsonl'}: no evals.jsonl")


@pytest.mark.parametrize("bf16, precision", [("off", "fp32"), ("on", "bf16")])
def test_provenance_records_the_precision_the_run_chose(tmp_path, bf16, precision):
    @dataclasses.dataclass
    class WithBf16(Args):
        bf16: str = "off"

    log = RunLogger(tmp_path / "runs", "rad_resact", "dmc/cartpole_swingup", 3, WithBf16(bf16=bf16), source=REPO)
    log.close()
    prov = json.loads((log.run_dir / "provenance.json").read_text())
    assert prov["precision"] == precision and prov["precision_reason"].startswith(
        "fp32 (bf16='off', the default)" if bf16 == "off" else "bf16 forced (bf16='on')"
    )


def test_each_resume_is_recorded_in_provenance(tmp_path):
    """config.json stays the start's; provenance.json's resumes gains one entry per resume: its own provenance, the
    env step it resumed from, and the flags it gave otherwise (paths compared as config.json holds them)."""
    log = make_logger(tmp_path)
    log.log_eval(0, 0, RESULT)
    state = log.state_dict()
    log.close(finished=False)
    first = json.loads((log.run_dir / "provenance.json").read_text())
    config = (log.run_dir / "config.json").read_bytes()
    moved = dataclasses.replace(Args(), device="cpu", out_dir=tmp_path / "runs")  # the same directory, spelt absolute
    with RunLogger(
        tmp_path / "runs", "rad_resact", "dmc/cartpole_swingup", 3, moved, source=REPO, resume_state=state
    ) as resumed:
        resumed.log_eval(1000, 125, RESULT)
    make_logger(tmp_path, resume=True).close(finished=False)  # a resume without a checkpoint's state
    provenance = json.loads((log.run_dir / "provenance.json").read_text())
    assert (log.run_dir / "config.json").read_bytes() == config
    assert {k: v for k, v in provenance.items() if k != "resumes"} == first
    one, two = provenance["resumes"]
    assert one["env_steps"] == 0 and one["changed_flags"] == {"out_dir": ["runs", str(tmp_path / "runs")]}
    assert two["env_steps"] is None and two["changed_flags"] == {}
    assert "schema" not in one and one["git_commit"] == first["git_commit"] and one["started_at"] >= first["started_at"]


def test_records_nested_too_deep_for_json_are_problems_never_a_crash(tmp_path):
    """A provenance.json, config.json or evals.jsonl line nested past Python's recursion limit (a hostile copy): the
    resume leaves provenance.json as it is, the flag check has no config to compare with, and read_evals skips the
    line, naming it; none of them raises."""
    from resact_bench.training.records import flag_changes

    deep = "[" * 100_000 + "]" * 100_000
    log = make_logger(tmp_path)
    log.log_eval(0, 0, RESULT)
    state = log.state_dict()
    log.close(finished=False)
    run_dir = log.run_dir
    (run_dir / "provenance.json").write_text(f'{{"schema": 1, "deep": {deep}}}')
    with make_logger(tmp_path, resume_state=state) as resumed:
        resumed.log_eval(1000, 125, RESULT)
    assert (run_dir / "provenance.json").read_text() == f'{{"schema": 1, "deep": {deep}}}'
    (run_dir / "config.json").write_text(f'{{"args": {{"deep": {deep}}}}}')
    assert flag_changes(run_dir, {"seed": 3}) is None
    with open(run_dir / "evals.jsonl", "a") as f:
        f.write(deep + "\n")
    records, problems = read_evals(run_dir)
    assert [r["env_steps"] for r in records] == [0, 1000]
    assert [str(p) for p in problems] == [f"{run_dir / 'evals.jsonl'}:3: not valid JSON here: nested too deep"]
