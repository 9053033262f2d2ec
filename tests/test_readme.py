"""The README stays true: its task table is the registry's, and CI runs its install and test commands."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from resact_bench.cli import README_BEGIN, README_END, task_table_markdown
from resact_bench.training.checkpoint import verify_checkpoint

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def _bash_blocks(text: str) -> list[str]:
    return re.findall(r"```bash\n(.*?)```", text, flags=re.S)


def test_task_table_is_generated_from_the_registry():
    block = README.split(README_BEGIN, 1)[1].split(README_END, 1)[0]
    assert block.strip() == task_table_markdown().strip(), "run `resact-bench tasks --update-readme README.md`"


def test_readme_has_exactly_two_setup_commands():
    setup = README.split("## Set up", 1)[1].split("\n## ", 1)[0]
    assert len(_bash_blocks(setup)) == 2


def test_ci_runs_the_readme_test_command():
    test_command = _bash_blocks(README.split("## Set up", 1)[1])[1].strip()
    ci = (ROOT / ".ci" / "run").read_text()
    ci_block = ci.split("# --- the README's test command", 1)[1].split("# --- end of the README's test command", 1)[0]
    ci_lines = [line.strip() for line in ci_block.splitlines()[1:] if line.strip()]
    # the README's one line, minus the apt-get step (CI installs the same packages itself, as root, without sudo)
    readme_steps = [step.strip() for step in test_command.split("&&")]
    assert readme_steps[0].startswith("sudo apt-get install -y")
    ci_steps = [step.strip() for line in ci_lines for step in line.split("&&")]
    assert ci_steps == readme_steps[1:]
    packages = readme_steps[0].removeprefix("sudo apt-get install -y").split()
    assert all(p in ci for p in packages)


def test_cli_lists_tasks():
    out = subprocess.run(
        [sys.executable, "-m", "resact_bench", "tasks", "--group", "hard5"], capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == [
        "dmc/quadruped_walk",
        "dmc/pendulum_swingup",
        "dmc/hopper_hop",
        "dmc/finger_turn_hard",
        "dmc/walker_run",
    ]
    bad = subprocess.run(
        [sys.executable, "-m", "resact_bench", "tasks", "--group", "nope"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "unknown group 'nope'" in bad.stderr


def test_cpu_mini_status_table_is_generated_from_its_records(tmp_path):
    """The results README's Status table is status.py's, from the committed records; a row edited by hand fails."""
    folder = ROOT / "leaderboard" / "results" / "cpu-mini"
    copy = shutil.copytree(folder, tmp_path / "cpu-mini")
    check = [sys.executable, str(folder.parent / "status.py"), str(copy), "--check"]
    done = subprocess.run(check, check=False, capture_output=True, text=True)
    assert done.returncode == 0, (
        done.stderr + "; run `python leaderboard/results/status.py leaderboard/results/cpu-mini`"
    )
    readme = copy / "README.md"
    readme.write_text(readme.read_text().replace("| `sac_pixel` | 1 | 204.3 |", "| `sac_pixel` | 1 | 240.3 |", 1))
    done = subprocess.run(check, check=False, capture_output=True, text=True)
    assert done.returncode == 1 and "out of date" in done.stderr


def test_cpu_mini_pair_figures_are_pairs_py_output():
    """The pair figures the results README quotes beyond the leaderboard's (Mann-Whitney, Welch, curve means) are
    what pairs.py prints from the committed records."""
    folder = ROOT / "leaderboard" / "results" / "cpu-mini"
    command = [sys.executable, str(folder.parent / "pairs.py"), str(folder), "--mean-from", "15000"]
    done = subprocess.run(command, check=False, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    readme = (folder / "README.md").read_text()
    for printed, quoted in [
        ("rad_resact: 3 runs; at 50,000: 252.3 ± 18.7", "+ResAct 252.3 ± 18.7"),
        ("rad: 3 runs; at 50,000: 211.5 ± 16.8", "RAD 211.5 ± 16.8"),
        ("Mann-Whitney U = 9, p = 0.05 one-sided, 0.10 two-sided", "(U = 9) gives p = 0.05 one-sided, 0.10 two-sided"),
        ("Welch t = 2.82 (4.0 df), p = 0.049 two-sided", "p = 0.049 two-sided (t = 2.82, 4.0 df"),
        ("sac_pixel: 5 runs; at 50,000: 192.8 ± 12.5", "pixel SAC 192.8 ± 12.5"),
        ("sac_pixel_resact: 5 runs; at 50,000: 183.4 ± 38.6", "+ResAct 183.4 ± 38.6"),
        ("evaluations at 15,000-50,000: 190.0", "RAD 173.0, +ResAct 190.0"),
        ("evaluations at 15,000-50,000: 167.4", "pixel SAC 158.7, +ResAct 167.4"),
    ]:
        assert printed in done.stdout and quoted in readme, (printed, quoted)


def quick_start_command() -> str:
    """The quick start's agent command, as the README's first Set up block gives it after the install steps."""
    setup = _bash_blocks(README.split("## Set up", 1)[1])[0].strip()
    return setup.split('pip install -e ".[all]" && ', 1)[1]


def test_the_quick_start_pins_what_its_numbers_depend_on():
    command = quick_start_command().split()
    assert command[:2] == ["python", "agents/sac_pixel.py"]
    flags = dict(zip(command[2::2], command[3::2]))
    assert flags["--threads"] == "1"  # the float sums, so the records, depend on the thread count
    assert int(flags["--eval-episodes"]) >= 5  # a mean of episodes, not one lucky one
    assert "--checkpoint-every" not in flags  # checkpoints on (the default): a final checkpoint.pt for the analyses


@pytest.mark.slow
def test_the_quick_start_as_written_does_what_the_readme_says(tmp_path):
    """The README's quick start command, word for word (in a fresh folder holding only ``agents/``, no thread
    variables set): its step-0 return, the return it passes by step 2,400, the results and the final checkpoint it
    names, and every analysis on its run."""
    (tmp_path / "agents").symlink_to(ROOT / "agents")
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    command = quick_start_command().replace("python ", f"{sys.executable} ", 1)
    done = subprocess.run(command, shell=True, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=3600)
    assert done.returncode == 0, done.stderr[-3000:]
    run_dir = tmp_path / "runs/quickstart/sac_pixel/dmc__cartpole_swingup/seed1"
    assert f"results in {run_dir.relative_to(tmp_path)}" in done.stdout
    assert "resact-bench leaderboard runs/quickstart --out runs/quickstart/leaderboard.md" in done.stdout
    records = [json.loads(line) for line in (run_dir / "evals.jsonl").read_text().splitlines()]
    returns = {r["env_steps"]: r["return_mean"] for r in records}
    assert list(returns) == list(range(0, 4001, 400)) and all(r["episodes"] == 5 for r in records)
    assert 10 < returns[0] < 20, returns  # "about 15 (the pole hangs)"
    assert max(v for step, v in returns.items() if step <= 2400) > 125, returns  # "passes 125 ... by step 2,400"
    assert verify_checkpoint(run_dir / "checkpoint.pt")["env_steps"] == 4000  # the final networks
    analyses = tmp_path / "analyses"
    for analysis in (
        ["mad", str(tmp_path / "runs/quickstart")],
        ["residuals", str(run_dir), "--episodes", "1"],
        ["attention", str(run_dir), "--frames", "2"],
        ["tsne", str(run_dir), "--episodes", "1"],
    ):
        done = subprocess.run(
            [sys.executable, "-m", "resact_bench", "analyze", *analysis, "--out", str(analyses)],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=1200,
        )
        assert done.returncode == 0, (analysis, done.stderr[-3000:])
