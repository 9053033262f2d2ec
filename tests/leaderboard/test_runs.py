"""Finding run directories and reading them: bad input is reported with its path (and line), the rest still read."""

from __future__ import annotations

import csv
import json

from resact_bench.leaderboard.runs import find_run_dirs, load_runs, read_evals, write_evals_csv


def test_parent_dirs_are_walked_and_runs_sorted(tmp_path, write):
    write(tmp_path / "a", "rad", "dmc/finger_spin", 2, [(0, 1.0)])
    write(tmp_path / "a", "rad", "dmc/finger_spin", 1, [(0, 1.0)])
    write(tmp_path / "b" / "deeper", "deeprad", "dmc/cheetah_run", 1, [(0, 1.0)])
    (tmp_path / "a" / "rad" / "dmc__finger_spin" / "seed1" / "tb").mkdir()
    runs, problems = load_runs([tmp_path])
    assert problems == []
    assert [(r.agent, r.task, r.seed) for r in runs] == [
        ("deeprad", "dmc/cheetah_run", 1),
        ("rad", "dmc/finger_spin", 1),
        ("rad", "dmc/finger_spin", 2),
    ]
    # a run directory itself, and the same one reached twice, count once
    run_dir = tmp_path / "a" / "rad" / "dmc__finger_spin" / "seed1"
    dirs, problems = find_run_dirs([run_dir, tmp_path / "a"])
    assert dirs.count(run_dir) == 1 and len(dirs) == 2 and problems == []


def test_what_is_not_a_run_dir_is_reported(tmp_path, write):
    (tmp_path / "empty").mkdir()
    (tmp_path / "file.txt").write_text("x")
    lonely = tmp_path / "lonely"
    lonely.mkdir()
    (lonely / "evals.jsonl").write_text("{}\n")
    runs, problems = load_runs([tmp_path / "empty", tmp_path / "file.txt", lonely, tmp_path / "missing"])
    assert runs == []
    text = [str(p) for p in problems]
    assert text == [
        f"{tmp_path / 'empty'}: not a run directory, and no run directory (a folder holding config.json) below it",
        f"{tmp_path / 'file.txt'}: not a run directory: a file, expected a directory holding config.json (or a folder "
        "above such directories)",
        f"{lonely}: not a run directory: has evals.jsonl but no config.json (run ignored)",
        f"{tmp_path / 'missing'}: does not exist",
    ]


def test_malformed_and_truncated_lines_are_reported_and_the_rest_kept(tmp_path, write):
    run_dir = write(tmp_path, "rad", "dmc/finger_spin", 1, [(0, 1.0), (10_000, 2.0), (20_000, 3.0)])
    evals = run_dir / "evals.jsonl"
    lines = evals.read_text().splitlines()
    lines.insert(1, "this is not json")
    evals.write_text("\n".join(lines) + "\n" + '{"schema": 1, "env_steps": 30000, "return_me')  # cut short
    records, problems = read_evals(run_dir)
    assert [r.env_steps for r in records] == [0, 10_000, 20_000]
    assert [(p.path, p.line) for p in problems] == [(evals, 2), (evals, 5)]
    assert str(problems[0]).startswith(f"{evals}:2: ")
    assert "cut short" in str(problems[1])
    runs, load_problems = load_runs([tmp_path])
    assert len(runs) == 1 and [r.return_mean for r in runs[0].evals] == [1.0, 2.0, 3.0]
    assert [str(p) for p in load_problems] == [str(p) for p in problems]


def test_duplicate_env_steps_keep_the_later_line(tmp_path, write):
    run_dir = write(tmp_path, "rad", "dmc/finger_spin", 1, [(0, 1.0), (10_000, 2.0), (10_000, 5.0)])
    records, problems = read_evals(run_dir)
    assert [(r.env_steps, r.return_mean) for r in records] == [(0, 1.0), (10_000, 5.0)]
    assert len(problems) == 1 and "env_steps 10000 appears on more than one line" in str(problems[0])


def test_bad_config_duplicates_and_runs_without_evals(tmp_path, write):
    good = write(tmp_path / "x", "rad", "dmc/finger_spin", 1, [(0, 1.0)])
    write(tmp_path / "y", "rad", "dmc/finger_spin", 1, [(0, 9.0)])  # same (agent, task, seed) again
    bad = write(tmp_path / "z", "rad", "dmc/finger_spin", 3, [(0, 1.0)])
    (bad / "config.json").write_text('{"schema": 1, "agent": "rad"')
    empty = write(tmp_path / "z", "rad", "dmc/finger_spin", 4, [])
    noprov = write(tmp_path / "z", "rad", "dmc/finger_spin", 5, [(0, 1.0)], provenance=None)
    runs, problems = load_runs([tmp_path])
    assert [(r.path, r.seed) for r in runs] == [(good, 1), (noprov, 5)]
    text = "\n".join(str(p) for p in problems)
    assert f"{bad / 'config.json'}:1: malformed JSON" in text
    assert f"{tmp_path / 'y' / 'rad' / 'dmc__finger_spin' / 'seed1'}: duplicate run" in text
    assert f"{empty}: no valid evaluation record yet (run ignored)" in text
    assert f"{noprov / 'provenance.json'}: missing: hardware and commit of this run unknown" in text
    assert runs[1].hardware == "unknown (no provenance.json)" and runs[1].commit == "unknown"
    assert runs[0].hardware == "Test GPU 80GB" and runs[0].commit == "0123456"


def test_config_must_name_agent_task_and_seed(tmp_path, write):
    run_dir = write(tmp_path, "rad", "dmc/finger_spin", 1, [(0, 1.0)])
    (run_dir / "config.json").write_text(json.dumps({"schema": 1, "agent": "rad", "task": 3, "seed": "1"}))
    runs, problems = load_runs([tmp_path])
    assert runs == []
    assert str(problems[0]) == (
        f"{run_dir / 'config.json'}: needs a str agent, a str task and an int seed; got task=3, seed='1' (run ignored)"
    )


def test_long_csv_has_one_row_per_evaluation(tmp_path, write):
    write(tmp_path / "runs", "rad", "highway/carla_highway", 1, [(0, 1.0, {"distance_m": 3.0}), (10, 2.0)])
    write(tmp_path / "runs", "rad", "dmc/finger_spin", 2, [(0, 4.0)])
    runs, _ = load_runs([tmp_path / "runs"])
    path = write_evals_csv(runs, tmp_path / "evals.csv", relative_to=tmp_path)
    rows = list(csv.DictReader(open(path, encoding="utf-8")))
    assert [(r["task"], r["seed"], r["env_steps"], r["return_mean"], r["metric:distance_m"]) for r in rows] == [
        ("dmc/finger_spin", "2", "0", "4.0", ""),
        ("highway/carla_highway", "1", "0", "1.0", "3.0"),
        ("highway/carla_highway", "1", "10", "2.0", ""),
    ]
    assert rows[0]["git_commit"] == "0123456789abcdef" and rows[0]["hardware"] == "Test GPU 80GB"
    assert rows[0]["run_dir"] == "runs/rad/dmc__finger_spin/seed2"


def test_long_csv_strings_from_records_are_inert(tmp_path, write):
    """A folder's name or a provenance's hardware from someone else's tree reaches the CSV without a terminal escape
    sequence or a spreadsheet formula."""
    provenance = {"gpu": '=HYPERLINK("http://x")', "device": "@cuda\x1b]0;owned\x07", "git_commit": None}
    run = write(tmp_path / "runs\x1b[2J\x9b31m", "rad", "dmc/finger_spin", 1, [(0, 4.0)], provenance=provenance)
    runs, _ = load_runs([tmp_path])
    assert [r.path for r in runs] == [run]
    path = write_evals_csv(runs, tmp_path / "evals.csv", relative_to=tmp_path)
    text = path.read_text(encoding="utf-8")
    assert not any(ch in text for ch in "\x1b\x07\x9b"), repr(text)
    (row,) = csv.DictReader(open(path, encoding="utf-8"))
    assert row["hardware"] == '\'=HYPERLINK("http://x")' and row["device"] == "'@cuda ]0;owned "
    assert row["run_dir"] == "runs [2J 31m/rad/dmc__finger_spin/seed1"


def test_reads_what_runlog_writes(tmp_path):
    """The writer of the run records (resact_bench.training.runlog) and this reader agree on the schema."""
    import dataclasses

    from resact_bench.training.evaluate import EvalResult
    from resact_bench.training.runlog import RunLogger

    @dataclasses.dataclass
    class Args:
        seed: int = 1

    log = RunLogger(tmp_path, "deeprad_resact", "dmc/finger_spin", 3, Args(seed=3), device="cpu", source=tmp_path)
    for env_steps, ret in ((0, 1.0), (50_000, 120.0)):
        log.log_eval(
            env_steps,
            env_steps // 2,
            EvalResult(
                returns=[ret, ret],
                return_mean=ret,
                return_std=0.0,
                mad_mean=0.1,
                episode_env_steps=[1000, 1000],
                metrics={"success": 1.0},
                wall_time_s=0.1,
            ),
        )
    log.close()
    runs, problems = load_runs([tmp_path])
    assert problems == [] and len(runs) == 1
    run = runs[0]
    assert (run.agent, run.task, run.seed, run.finished) == ("deeprad_resact", "dmc/finger_spin", 3, True)
    assert [(r.env_steps, r.agent_steps, r.return_mean, r.episodes, r.metrics) for r in run.evals] == [
        (0, 0, 1.0, 2, {"success": 1.0}),
        (50_000, 25_000, 120.0, 2, {"success": 1.0}),
    ]
    assert run.config["task_spec"]["max_score"] == 1000.0 and run.hardware.startswith("CPU: ")


def test_a_summary_that_cannot_be_read_leaves_its_run_out_never_counted_as_finished(tmp_path, write):
    # records.run_status's one answer: such a run is broken (whether it finished is unknown), not finished
    kept = write(tmp_path, "rad", "dmc/finger_spin", 1, [(0, 1.0), (1000, 2.0)])
    cut = write(tmp_path, "rad", "dmc/finger_spin", 2, [(0, 1.0), (1000, 2.0)])
    (cut / "summary.json").write_text('{"schema": 1, "finished": tr')
    wrong = write(tmp_path, "rad", "dmc/finger_spin", 3, [(0, 1.0), (1000, 2.0)])
    (wrong / "summary.json").write_text('{"schema": 1, "env_steps": 1000}')
    unfinished = write(tmp_path, "rad", "dmc/finger_spin", 4, [(0, 1.0)], finished=False)
    runs, problems = load_runs([tmp_path])
    assert [(r.path, r.finished) for r in runs] == [(kept, True), (unfinished, False)]
    text = [str(p) for p in problems]
    assert len(text) == 2, text
    assert text[0].startswith(f"{cut / 'summary.json'}: malformed JSON: ")
    assert text[0].endswith(": whether the run finished is unknown (run ignored)")
    assert text[1] == f"{wrong / 'summary.json'}: field 'finished' is missing (run ignored)"
