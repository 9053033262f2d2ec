"""Each agent file runs end to end as a subprocess (CleanRL's tests/test_mujoco.py), writing run records in the schema.

Budgets are tiny and just past ``--learning-starts``, so that the first updates (critic, actor, targets, DeepMDP's
losses) run; episodes are cut short with ``--episode-env-steps`` and frames shrunk with ``--image-size``. The runs go
two at a time with one torch thread each (the machine has two cores); a test reads the records of its run.
"""

from __future__ import annotations

import concurrent.futures
import json
import platform
from pathlib import Path
from typing import NamedTuple

import pytest

import resact_bench as rb
from resact_bench.agent_files import AGENTS
from resact_bench.training.runlog import read_evals, run_dir_for

TASKS = ("dmc/cartpole_swingup", "dmc/finger_spin")
# Per task, in environment steps: (episode, learning starts, budget, eval every). Cartpole repeats each action 8 times,
# finger 2 times: 2 and 4 agent steps per episode; updates at 3 agent steps, the first at an even one (actor, targets).
TINY = {"dmc/cartpole_swingup": (16, 16, 32, 16), "dmc/finger_spin": (8, 8, 12, 6)}
PARALLEL_RUNS = 2


class Case(NamedTuple):
    agent: str
    task: str
    extra: tuple[str, ...] = ()
    tag: str = ""

    @property
    def id(self) -> str:
        return f"{self.agent}-{self.task.split('/')[1]}{'-' + self.tag if self.tag else ''}"


def flags(case: Case, out_dir: Path) -> list[str]:
    episode, learning_starts, total, eval_every = TINY[case.task]
    # RAD's geometry shrunk alike: render 36, translate the central 32 into a 36 canvas (officially 108, 100, 108)
    sizes = (
        ["--image-size", "36", "--crop-size", "32", "--translate-size", "36"]
        if "rad" in case.agent
        else ["--image-size", "32"]
    )
    return [
        "--env",
        case.task,
        "--seed",
        "3",
        "--total-timesteps",
        str(total),
        "--learning-starts",
        str(learning_starts),
        "--eval-every",
        str(eval_every),
        "--eval-episodes",
        "1",
        "--episode-env-steps",
        str(episode),
        "--batch-size",
        "8",
        "--buffer-size",
        "1000",
        "--device",
        "cpu",
        "--out-dir",
        str(out_dir),
        *sizes,
        *case.extra,
    ]


CASES = [Case(agent, task) for agent in AGENTS for task in TASKS]
CASES[AGENTS.index("sac_pixel_resact") * 2 + 1] = Case("sac_pixel_resact", "dmc/finger_spin", ("--capture-video",))
ABLATION = Case("deeprad_resact", "dmc/cartpole_swingup", ("--no-ral", "--no-odl"), "no-ral-no-odl")
REPEAT = Case("deeprad_resact", "dmc/cartpole_swingup", (), "repeat")  # the same run again, for determinism
# RAD's crop (its cartpole script: render 100, a random 84 window), shrunk: a random 32 window of the 36 px frame
CROP = [Case(a, "dmc/cartpole_swingup", ("--augmentation", "crop"), "crop") for a in ("rad", "deeprad_resact")]
ALL_CASES = [*CASES, ABLATION, REPEAT, *CROP]


class Finished(NamedTuple):
    case: Case
    run_dir: Path
    returncode: int
    output: str


@pytest.fixture(scope="module")
def finished_runs(request, tmp_path_factory, agent_runner) -> dict[Case, Finished]:
    """Run every case that a selected test of this module needs, PARALLEL_RUNS at a time."""
    selected = [item.nodeid for item in request.session.items if getattr(item, "module", None) is request.module]
    wanted = {case for case in ALL_CASES if any(f"[{case.id}]" in nodeid for nodeid in selected)}
    if any("same_seed" in nodeid for nodeid in selected):
        wanted |= {REPEAT, Case("deeprad_resact", "dmc/cartpole_swingup")}
    if any("is_its_parent" in nodeid for nodeid in selected):
        wanted |= {ABLATION, Case("deeprad", "dmc/cartpole_swingup")}

    def launch(case: Case) -> Finished:
        out_dir = tmp_path_factory.mktemp(case.id)
        proc = agent_runner(case.agent, flags(case, out_dir), threads=1)
        run_dir = run_dir_for(out_dir, case.agent, case.task, 3)
        return Finished(case, run_dir, proc.returncode, proc.stdout[-3000:] + proc.stderr[-6000:])

    with concurrent.futures.ThreadPoolExecutor(PARALLEL_RUNS) as pool:
        return {done.case: done for done in pool.map(launch, sorted(wanted))}


def tensorboard_tags(run_dir: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir / "tb"))
    events.Reload()
    return set(events.Tags()["scalars"])


@pytest.mark.parametrize("case", [*CASES, ABLATION, *CROP], ids=lambda case: case.id)
def test_agent_runs_end_to_end(finished_runs, case):
    run = finished_runs[case]
    assert run.returncode == 0, run.output
    episode, learning_starts, total, eval_every = TINY[case.task]
    action_repeat = rb.spec(case.task).action_repeat

    records, problems = read_evals(run.run_dir)  # the leaderboard's reader: every line in the schema
    assert problems == []
    assert [r["env_steps"] for r in records] == list(range(0, total + 1, eval_every))  # from step 0, exact multiples
    assert [r["agent_steps"] for r in records] == [r["env_steps"] // action_repeat for r in records]
    for record in records:
        assert record["schema"] == 1 and record["episodes"] == 1 and len(record["returns"]) == 1
        assert record["return_mean"] == record["returns"][0] and record["metrics"] == {}
        assert record["mad_mean"] is not None and record["mad_mean"] >= 0
    assert [r["wall_time_s"] for r in records] == sorted(r["wall_time_s"] for r in records)

    summary = json.loads((run.run_dir / "summary.json").read_text())
    assert summary["finished"] is True and summary["env_steps"] == total
    config = json.loads((run.run_dir / "config.json").read_text())
    assert (config["agent"], config["task"], config["seed"]) == (case.agent, case.task, 3)
    assert config["args"]["total_timesteps"] == total and config["args"]["learning_starts"] == learning_starts
    assert config["task_spec"]["episode_env_steps"] == episode  # the overrides the run used, not the table's
    assert config["task_spec"]["image_size"] == (36 if "rad" in case.agent else 32)
    assert config["args"].get("augmentation") == (
        "crop" if case in CROP else "translate" if "rad" in case.agent else None
    )
    provenance = json.loads((run.run_dir / "provenance.json").read_text())
    assert provenance["device"] == "cpu" and provenance["precision"] == "fp32"  # the default, whatever the CPU
    if (
        platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
    ):  # resact_bench.perf.allocator's policy, applied
        assert provenance["allocator"].startswith("allocator: glibc malloc keeps freed blocks"), provenance["allocator"]

    tags = tensorboard_tags(run.run_dir)  # the first update logs its losses: the updates ran
    assert {"losses/qf_loss", "losses/actor_loss", "losses/alpha", "charts/episodic_return"} <= tags
    assert ("losses/transition_loss" in tags) == ("deep" in case.agent)
    assert ("losses/reward_loss" in tags) == ("deep" in case.agent)
    if "--capture-video" in case.extra:
        from PIL import Image

        videos = sorted((run.run_dir / "videos").glob("eval_*.gif"))
        assert [v.name for v in videos] == sorted(f"eval_{r['env_steps']}.gif" for r in records)
        with Image.open(videos[0]) as gif:  # the first episode's frames, one per agent step
            assert gif.n_frames == episode // action_repeat and gif.size == (32, 32)


def same_numbers(first: Finished, second: Finished) -> tuple[list[dict], list[dict]]:
    assert first.returncode == 0 and second.returncode == 0, first.output + second.output
    strip = lambda record: {k: v for k, v in record.items() if k not in ("wall_time_s", "time")}  # noqa: E731
    return tuple([strip(r) for r in read_evals(run.run_dir)[0]] for run in (first, second))


def test_same_seed_twice_gives_the_same_evaluations(finished_runs):
    """On CPU, with one thread: the same seed gives the same numbers (returns, MAD), eval after eval."""
    a, b = same_numbers(finished_runs[Case("deeprad_resact", "dmc/cartpole_swingup")], finished_runs[REPEAT])
    assert len(a) == 3 and a == b
    assert len({json.dumps(r["returns"]) for r in a}) > 1  # the evaluations differ from each other: training happened


def test_resact_without_ral_and_odl_is_its_parent(finished_runs):
    """deeprad_resact --no-ral --no-odl reproduces deeprad number for number: the file adds ResAct and nothing else."""
    a, b = same_numbers(finished_runs[ABLATION], finished_runs[Case("deeprad", "dmc/cartpole_swingup")])
    assert len(a) == 3 and a == b
