"""Checkpoints: atomic replacement, verified loads, the previous checkpoint kept, RNG round trip, the episode-boundary
schedule, and the stop on NaN losses."""

import json
import math
import random
import re

import gymnasium as gym
import numpy as np
import pytest
import torch

from resact_bench.errors import CheckpointError, NonFiniteLossError, ResumeError
from resact_bench.training.checkpoint import (
    CHECKPOINT_FORMAT,
    load_checkpoint,
    resume_checkpoint,
    save_checkpoint,
    verify_checkpoint,
)
from resact_bench.training.finite import check_finite
from resact_bench.training.rng_state import rng_state, set_rng_state
from resact_bench.training.schedule import CheckpointSchedule, episode_seed
from resact_bench.training.training_state import Counters, restore_training_state, training_state


def test_save_load_round_trip_and_atomic_replace(tmp_path, monkeypatch):
    assert load_checkpoint(tmp_path) is None
    save_checkpoint(tmp_path, {"env_steps": 10, "w": torch.ones(3)})
    # a crash in the middle of the next save leaves the previous checkpoint whole
    monkeypatch.setattr(torch, "save", lambda obj, f: (f.write(b"partial"), (_ for _ in ()).throw(OSError("killed"))))
    with pytest.raises(OSError, match="killed"):
        save_checkpoint(tmp_path, {"env_steps": 20})
    monkeypatch.undo()
    state = load_checkpoint(tmp_path)
    assert state["env_steps"] == 10 and torch.equal(state["w"], torch.ones(3))


def test_rng_state_round_trip():
    state = rng_state()
    first = (random.random(), np.random.rand(), torch.rand(1).item())
    set_rng_state(state)
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == first


def test_schedule_waits_for_an_episode_boundary():
    schedule = CheckpointSchedule(1000)
    assert not schedule.due(1200, episode_ended=False)
    assert schedule.due(1200, episode_ended=True)
    schedule.taken(1200)
    assert not schedule.due(1800, episode_ended=True)
    assert schedule.due(2000, episode_ended=True)
    assert not CheckpointSchedule(0).due(10**9, episode_ended=True)
    with pytest.raises(ValueError, match=re.escape("checkpoint interval must be an int >= 0 env steps, got -1")):
        CheckpointSchedule(-1)


def test_non_finite_loss_names_the_loss_and_the_last_good_checkpoint(tmp_path):
    check_finite({"qf_loss": torch.tensor(1.0)}, 100, tmp_path)
    with pytest.raises(NonFiniteLossError, match=re.escape(f"No checkpoint was taken yet in {tmp_path}")):
        check_finite({"qf_loss": torch.tensor(float("nan"))}, 100, tmp_path)
    save_checkpoint(tmp_path, {"env_steps": 80})
    with pytest.raises(
        NonFiniteLossError,
        match=re.escape(
            f"training stopped: loss actor_loss=inf at env step 120. The last good checkpoint is "
            f"{tmp_path / 'checkpoint.pt'} (env step 80)"
        ),
    ):
        check_finite({"qf_loss": 0.5, "actor_loss": float("inf")}, 120, tmp_path)


def test_episode_seeds_come_from_the_run_seed_and_the_episode_index():
    seeds = [episode_seed(1, episode) for episode in range(100)]
    assert len(set(seeds)) == 100 and seeds == [episode_seed(1, episode) for episode in range(100)]
    assert not set(seeds) & {episode_seed(2, episode) for episode in range(100)}  # neighbouring seeds share none
    assert all(0 <= s < 2**32 for s in seeds)
    with pytest.raises(ValueError, match=re.escape("seed must be an int >= 0, got -1")):
        episode_seed(-1, 0)


class FakeLog:
    def state_dict(self):
        return {"evals": 3, "wall_time_s": 12.5, "env_steps": 96}


def test_training_state_round_trip(tmp_path):
    from resact_bench.replay.buffer import ReplayBuffer

    def build():
        torch.manual_seed(0)
        net = torch.nn.Linear(3, 2)
        log_alpha = torch.zeros((), requires_grad=True)
        optimizer = torch.optim.Adam([*net.parameters(), log_alpha], lr=0.1)
        buffer = ReplayBuffer(8, (3, 2, 2), 1, 1, seed=0, storage_dir=tmp_path / "replay")
        space = gym.spaces.Box(-1, 1, (1,), np.float32)
        space.seed(0)
        return {"net": net, "log_alpha": log_alpha, "optimizer": optimizer}, buffer, space

    learner, buffer, space = build()
    loss = learner["net"](torch.ones(1, 3)).sum() + learner["log_alpha"]
    loss.backward()
    learner["optimizer"].step()
    buffer.reset(np.zeros((3, 2, 2), np.uint8))
    buffer.add(np.zeros(1), 1.0, np.ones((3, 2, 2), np.uint8), terminated=True, truncated=False)
    space.sample()
    counters = Counters(env_steps=96, agent_steps=12, episodes=6, updates=10, next_eval=128)
    state = training_state(counters, learner, replay_buffer=buffer, log=FakeLog(), action_space=space)
    save_checkpoint(tmp_path, state)
    after = (random.random(), np.random.rand(), torch.rand(1), space.sample(), buffer.sample(4).action)

    learner2, buffer2, space2 = build()  # a new process builds everything afresh, then restores
    checkpoint = load_checkpoint(tmp_path)
    assert checkpoint["env_steps"] == 96 and checkpoint["log"] == FakeLog().state_dict()
    assert restore_training_state(checkpoint, learner2, replay_buffer=buffer2, action_space=space2) == counters
    for name in ("weight", "bias"):
        assert torch.equal(getattr(learner2["net"], name), getattr(learner["net"], name))
    assert learner2["log_alpha"].item() == learner["log_alpha"].item() != 0.0
    assert learner2["optimizer"].state_dict()["state"][0]["step"] == 1
    again = (random.random(), np.random.rand(), torch.rand(1), space2.sample(), buffer2.sample(4).action)
    assert again[:2] == after[:2] and torch.equal(again[2], after[2]) and np.array_equal(again[3], after[3])
    assert torch.equal(again[4], after[4])
    with pytest.raises(
        CheckpointError, match=re.escape("the checkpoint holds no state for critic: it is of another agent")
    ):
        restore_training_state(
            checkpoint, {**learner2, "critic": learner2["net"]}, replay_buffer=buffer2, action_space=space2
        )


def training_like_state(env_steps):
    """The keys and types of ``training_state``'s, with as little in them as ``resume_checkpoint`` checks."""

    def bits():
        return np.random.default_rng(0).bit_generator.state

    return {
        **Counters(env_steps, 0, 0, 0, 0)._asdict(),
        "learner": {},
        "rng": rng_state(),
        "action_space_rng": bits(),
        "replay_buffer": {"next_g": 0, "num_anchors_live": 0, "episode_open": False, "last_obs": None, "rng": bits()},
        "log": {"evals": 0, "wall_time_s": 0.0, "env_steps": env_steps},
    }


def test_resume_checkpoint_starts_afresh_only_without_results(tmp_path):
    assert resume_checkpoint(tmp_path / "never_ran") is None
    (tmp_path / "evals.jsonl").write_text("")
    assert resume_checkpoint(tmp_path) is None  # a run that died before its first evaluation: nothing to lose
    (tmp_path / "evals.jsonl").write_text('{"schema": 1}\n')
    with pytest.raises(ResumeError, match=re.escape(f"--resume: {tmp_path} holds evaluations but no checkpoint.pt")):
        resume_checkpoint(tmp_path)
    save_checkpoint(tmp_path, training_like_state(10))
    assert resume_checkpoint(tmp_path)["env_steps"] == 10
    (tmp_path / "summary.json").write_text(json.dumps({"finished": True}))
    with pytest.raises(ResumeError, match=re.escape("holds a finished run: there is nothing to resume")):
        resume_checkpoint(tmp_path)


def _damage(path, how):
    data = bytearray(path.read_bytes())
    if how == "flipped":
        data[len(data) // 2 : len(data) // 2 + 64] = bytes(b ^ 0xFF for b in data[len(data) // 2 : len(data) // 2 + 64])
    elif how == "truncated":
        data = data[: len(data) // 2]
    else:
        data = bytearray()
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "how, what",
    [
        ("flipped", "its bytes changed since it was written (the sha256 of its payload does not match)"),
        ("truncated", "it is cut short or padded: "),
        ("empty", "it is empty (0 bytes)"),
    ],
)
def test_a_damaged_checkpoint_says_what_is_wrong_and_that_the_previous_one_is_intact(tmp_path, how, what):
    save_checkpoint(tmp_path, {"env_steps": 10, "w": torch.ones(1000)})
    save_checkpoint(tmp_path, {"env_steps": 20, "w": torch.full((1000,), 2.0)})
    _damage(tmp_path / "checkpoint.pt", how)
    path, previous = tmp_path / "checkpoint.pt", tmp_path / "checkpoint.prev.pt"
    with pytest.raises(CheckpointError, match=re.escape(f"checkpoint {path} cannot be used: {what}")) as err:
        load_checkpoint(tmp_path)
    assert (
        f"The previous checkpoint {previous} (env step 10) is intact: to resume from it, move checkpoint.pt "
        "away, rename checkpoint.prev.pt to checkpoint.pt and run with --resume again"
    ) in str(err.value)
    with pytest.raises(CheckpointError, match="cannot be used"):
        resume_checkpoint(tmp_path)  # what --resume meets: the same message, no torch traceback
    (tmp_path / "checkpoint.pt").unlink()
    (tmp_path / "checkpoint.prev.pt").rename(tmp_path / "checkpoint.pt")
    assert torch.equal(load_checkpoint(tmp_path)["w"], torch.ones(1000))  # the fall-back works


def test_without_an_intact_previous_checkpoint_the_error_says_to_start_again(tmp_path):
    save_checkpoint(tmp_path, {"env_steps": 10})
    _damage(tmp_path / "checkpoint.pt", "truncated")
    with pytest.raises(
        CheckpointError,
        match=re.escape(f"There is no previous checkpoint (checkpoint.prev.pt) to fall back to: move {tmp_path} away"),
    ):
        load_checkpoint(tmp_path)
    save_checkpoint(tmp_path, {"env_steps": 20})  # a damaged checkpoint is never kept as the previous one
    assert not (tmp_path / "checkpoint.prev.pt").exists() and load_checkpoint(tmp_path)["env_steps"] == 20
    save_checkpoint(tmp_path, {"env_steps": 30})
    _damage(tmp_path / "checkpoint.pt", "flipped")
    _damage(tmp_path / "checkpoint.prev.pt", "empty")
    with pytest.raises(CheckpointError, match=re.escape("The previous checkpoint is damaged too (checkpoint ")):
        load_checkpoint(tmp_path)


def test_checkpoint_header_holds_format_size_checksum_and_step(tmp_path):
    path = save_checkpoint(tmp_path, {"env_steps": 7})
    meta = verify_checkpoint(path)
    assert meta["format"] == CHECKPOINT_FORMAT == 3 and meta["env_steps"] == 7 and len(meta["sha256"]) == 64
    assert path.read_bytes().startswith(b"resact-bench checkpoint {")
    (tmp_path / "other.pt").write_bytes(b"\x80\x04 something else")
    with pytest.raises(CheckpointError, match=re.escape("it is not a resact-bench checkpoint")):
        verify_checkpoint(tmp_path / "other.pt")


def test_checkpoints_of_formats_1_and_2_are_refused_unread(tmp_path):
    """Formats 1 (no header) and 2 (a header, NumPy arrays inside) need the full unpickler: never loaded."""
    torch.save({"env_steps": 5}, tmp_path / "checkpoint.pt")  # what resact-bench wrote before checksums
    with pytest.raises(CheckpointError, match=re.escape("it has no header (format 1, before checksums)")) as err:
        load_checkpoint(tmp_path)
    assert "Resume the run with the commit that wrote it (provenance.json's git_commit)" in str(err.value)
    path = save_checkpoint(tmp_path, {"env_steps": 6})
    data = bytearray(path.read_bytes())
    data[: len(b'resact-bench checkpoint {"format":3')] = b'resact-bench checkpoint {"format":2'
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=re.escape("it is of checkpoint format 2, written by a resact-bench")):
        load_checkpoint(tmp_path)


# ---- untrusted checkpoints: data never runs, a checkpoint belongs to its run, a full disk ends clearly


def write_raw_checkpoint(run_dir, payload, fmt=CHECKPOINT_FORMAT):
    """A checkpoint with a valid header and checksum around any pickle: what someone else can always make."""
    import hashlib
    import io

    from resact_bench.training.checkpoint import _header

    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    meta = {"format": fmt, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest(), "env_steps": 10}
    path = run_dir / "checkpoint.pt"
    path.write_bytes(_header(meta) + data)
    return path


class WritesMarker:
    """Unpickled by the full unpickler, it runs ``exec``: it writes the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('code ran')",))


def test_a_checkpoint_that_would_run_code_is_refused_unread(tmp_path):
    marker = tmp_path / "marker"
    write_raw_checkpoint(tmp_path, {"env_steps": 10, "log": WritesMarker(marker)})
    with pytest.raises(CheckpointError, match=re.escape("it holds more than tensors and plain data")):
        load_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match=re.escape("it holds more than tensors and plain data")):
        resume_checkpoint(tmp_path)
    assert not marker.exists()


@pytest.mark.parametrize(
    "header, what",
    [
        ({"format": "2", "bytes": 1, "sha256": "0" * 64}, "its header is damaged: it must hold an int format"),
        ({"format": 3, "bytes": "1", "sha256": "0" * 64}, "its header is damaged: it must hold an int format"),
        ([3], "its header is damaged: it must hold an int format"),
        ({"format": 0, "bytes": 1, "sha256": "0" * 64}, "its header names format 0, which never existed"),
    ],
)
def test_a_header_of_the_wrong_types_is_a_checkpoint_error(tmp_path, header, what):
    (tmp_path / "checkpoint.pt").write_bytes(
        b"resact-bench checkpoint " + json.dumps(header).encode().ljust(231) + b"\n" + b"x"
    )
    with pytest.raises(CheckpointError, match=re.escape(what)):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize("payload", [[1, 2], {"learner": {}}, {"env_steps": "10"}])
def test_a_payload_that_is_not_a_training_checkpoint_is_a_checkpoint_error(tmp_path, payload):
    write_raw_checkpoint(tmp_path, payload)
    with pytest.raises(CheckpointError, match=re.escape("not a training checkpoint")):
        load_checkpoint(tmp_path)


def test_resume_refuses_a_checkpoint_without_the_training_state(tmp_path):
    save_checkpoint(tmp_path, {"env_steps": 10})
    with pytest.raises(CheckpointError, match=re.escape("cannot be resumed: its 'agent_steps' is missing")):
        resume_checkpoint(tmp_path)


def write_config(run_dir, agent="rad", task="dmc/cartpole_swingup", seed=1, **args):
    run_dir.mkdir(parents=True, exist_ok=True)
    config = {"agent": agent, "task": task, "seed": seed, "args": {"seed": seed, "actor_lr": 1e-3, **args}}
    (run_dir / "config.json").write_text(json.dumps(config))


def test_a_checkpoint_records_its_run_and_another_runs_is_refused_naming_both(tmp_path):
    one, two = tmp_path / "seed1", tmp_path / "seed2"
    write_config(one, seed=1)
    write_config(two, seed=2)
    save_checkpoint(one, training_like_state(10))
    run = load_checkpoint(one)["run"]
    assert run == {"agent": "rad", "task": "dmc/cartpole_swingup", "seed": 1, "flags": run["flags"]}
    assert len(run["flags"]) == 64
    (two / "checkpoint.pt").write_bytes((one / "checkpoint.pt").read_bytes())  # seed 1's, copied into seed 2's
    message = (
        f"checkpoint {two / 'checkpoint.pt'} is not this run's: it is of agent rad, task dmc/cartpole_swingup, seed 1"
    )
    with pytest.raises(CheckpointError, match=re.escape(message)) as err:
        load_checkpoint(two)
    assert f"but {two}/config.json is of agent rad, task dmc/cartpole_swingup, seed 2" in str(err.value)
    with pytest.raises(CheckpointError, match=re.escape(message)):
        resume_checkpoint(two)
    # another learning flag, the same agent, task and seed: another run too; a flag that may change on resume: the same
    write_config(two, seed=1, actor_lr=3e-4)
    with pytest.raises(CheckpointError, match=re.escape("(differs in flags)")):
        load_checkpoint(two)
    write_config(two, seed=1, device="cuda", threads=4)
    assert load_checkpoint(two)["env_steps"] == 10
    # given agent, task and seed (the run directory's, from the agent's flags) must be the checkpoint's too
    with pytest.raises(CheckpointError, match=re.escape("but --resume was given agent rad, task dmc/cartpole_swingup")):
        resume_checkpoint(two, agent="rad", task="dmc/cartpole_swingup", seed=2)
    # no record of its run where the directory has a config.json: refused; a config.json gone: refused too
    save_checkpoint(two, {**training_like_state(10), "run": None})
    with pytest.raises(CheckpointError, match=re.escape("records no run (agent, task, seed, flags) to match")):
        load_checkpoint(two)
    save_checkpoint(one, training_like_state(20))
    (one / "config.json").unlink()
    with pytest.raises(CheckpointError, match=re.escape(f"cannot be matched to its run: {one} has no config.json")):
        load_checkpoint(one)


def test_a_resume_refuses_a_checkpoint_whose_evaluations_are_missing(tmp_path):
    state = training_like_state(10)
    state["log"]["evals"] = 2
    save_checkpoint(tmp_path, state)
    (tmp_path / "evals.jsonl").write_text("")
    with pytest.raises(
        CheckpointError, match=re.escape("holds 0 valid evaluations, but the checkpoint was taken after 2")
    ):
        resume_checkpoint(tmp_path)


@pytest.mark.parametrize("how", ["OSError", "torch's RuntimeError"])
def test_a_full_disk_names_the_folder_and_the_resume_step_and_leaves_no_temporary_file(tmp_path, monkeypatch, how):
    import errno

    from resact_bench.errors import DiskFullError

    save_checkpoint(tmp_path, {"env_steps": 10, "w": torch.ones(3)})
    before = (tmp_path / "checkpoint.pt").read_bytes()

    class FullDisk:
        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

    def full(obj, f):
        f.write(b"partial")
        f.file = FullDisk()  # the disk fills up under the next write
        if how == "OSError":
            f.write(b"more")
        try:
            f.write(b"more")
        except OSError:
            pass  # torch's zip writer swallows the OSError of a write, and then fails with its own RuntimeError:
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 64 vs 7")

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(DiskFullError) as err:
        save_checkpoint(tmp_path, {"env_steps": 20})
    assert str(err.value).startswith(
        f"no space left on the device of {tmp_path} while writing the checkpoint at env step 20: free some space, "
        "then `"
    )
    assert str(err.value).endswith(f"--resume` continues from env step 10 ({tmp_path / 'checkpoint.pt'}).")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]  # no .checkpoint.pt.tmp left
    assert (tmp_path / "checkpoint.pt").read_bytes() == before


def test_a_state_the_safe_loader_would_refuse_fails_at_the_save(tmp_path):
    with pytest.raises(TypeError, match=re.escape("checkpoint state ['log']['when'] is a datetime.datetime")):
        import datetime

        save_checkpoint(tmp_path, {"env_steps": 1, "log": {"when": datetime.datetime.now()}})
    assert not any(tmp_path.iterdir())


def write_format_2(run_dir, state):
    """A checkpoint as resact-bench wrote it before format 3: a header, NumPy arrays inside, no run."""
    return write_raw_checkpoint(run_dir, state, fmt=2)


def test_an_old_checkpoint_is_converted_only_on_request_and_without_running_code(tmp_path, capsys):
    from resact_bench.cli import main as cli_main

    write_config(tmp_path, seed=1)
    np.random.seed(5)
    old_rng = np.random.get_state()
    state = {**training_like_state(10), "rng": {"numpy": old_rng}}
    state["replay_buffer"] = {"last_obs": np.arange(12, dtype=np.uint8).reshape(3, 2, 2), "next_g": np.int64(7)}
    write_format_2(tmp_path, state)
    torch.save({"env_steps": 5}, tmp_path / "checkpoint.prev.pt")  # format 1
    with pytest.raises(CheckpointError, match=re.escape(f"convert it: `resact-bench upgrade-checkpoint {tmp_path}`")):
        load_checkpoint(tmp_path)
    assert cli_main(["upgrade-checkpoint", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"{tmp_path / 'checkpoint.pt'}: format 2 -> 3 (env step 10" in out
    assert f"the original is kept as {tmp_path / 'checkpoint.prev.pt.format1'}" in out
    upgraded = load_checkpoint(tmp_path)
    assert upgraded["run"]["seed"] == 1 and upgraded["replay_buffer"]["next_g"] == 7
    assert torch.equal(upgraded["replay_buffer"]["last_obs"], torch.arange(12, dtype=torch.uint8).reshape(3, 2, 2))
    set_rng_state({**rng_state(), "numpy": upgraded["rng"]["numpy"]})
    np.random.set_state(old_rng)
    expected = np.random.rand()
    set_rng_state({**rng_state(), "numpy": upgraded["rng"]["numpy"]})
    assert np.random.rand() == expected
    assert (tmp_path / "checkpoint.pt.format2").is_file()
    assert verify_checkpoint(tmp_path / "checkpoint.prev.pt")["format"] == 3
    assert cli_main(["upgrade-checkpoint", str(tmp_path)]) == 0  # again: nothing to do
    assert "already of format 3, left alone" in capsys.readouterr().out


def test_an_old_checkpoint_that_would_run_code_is_not_converted(tmp_path, capsys):
    from resact_bench.cli import main as cli_main

    write_config(tmp_path)
    marker = tmp_path / "marker"
    path = write_format_2(tmp_path, {"env_steps": 10, "log": WritesMarker(marker)})
    before = path.read_bytes()
    assert cli_main(["upgrade-checkpoint", str(tmp_path)]) == 1
    assert "holds more than tensors, plain data and NumPy arrays" in capsys.readouterr().err
    assert not marker.exists() and path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt", "config.json", "run.lock"]


@pytest.mark.parametrize("occupant", ["folder", "symlink"])
def test_an_old_checkpoint_is_not_converted_where_its_original_cannot_be_kept(tmp_path, capsys, occupant):
    from resact_bench.cli import main as cli_main

    write_config(tmp_path)
    path = write_format_2(tmp_path, {**training_like_state(10)})
    before = path.read_bytes()
    kept, outside = tmp_path / "checkpoint.pt.format2", tmp_path.parent / f"{tmp_path.name}-outside"
    outside.write_text("keep me")
    kept.mkdir() if occupant == "folder" else kept.symlink_to(outside)
    assert cli_main(["upgrade-checkpoint", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert f"{kept}, where the original of {path} would be kept, is not a regular file" in err, err
    assert path.read_bytes() == before and outside.read_text() == "keep me"


@pytest.mark.parametrize(
    "change, why",
    [
        (lambda s: s["rng"].update(python=5), "its RNG state ('rng') cannot be put back (TypeError: "),
        (lambda s: s["rng"].update(torch=torch.zeros(3, dtype=torch.uint8)), "its RNG state ('rng') cannot be put"),
        (lambda s: s.update(action_space_rng={"bit_generator": "MT19937", "state": 1}), "its action space's RNG"),
        (lambda s: s["replay_buffer"]["rng"]["state"].update(state="x"), "its replay buffer's RNG state cannot be"),
        (lambda s: s["replay_buffer"].pop("episode_open"), "its replay buffer's 'episode_open' is None, where a bool"),
        (lambda s: s.update(episodes=-3), "its 'episodes' < 0, where a count belongs"),
        (lambda s: s["log"].update(wall_time_s=math.inf), "its log's 'wall_time_s' is inf, where a finite number"),
    ],
)
def test_a_state_that_cannot_be_put_back_is_refused_before_anything_is_restored(tmp_path, change, why):
    """A checkpoint the safe loader reads, of the right keys and types, whose RNG or replay state cannot be restored
    (or would give records of null wall times): one line from the resume, before the lock or the ring is touched,
    never a traceback from restore_training_state."""
    state = training_like_state(10)
    change(state)
    save_checkpoint(tmp_path, state)
    message = f"checkpoint {tmp_path / 'checkpoint.pt'} cannot be resumed: {why}"
    with pytest.raises(CheckpointError, match=re.escape(message)):
        resume_checkpoint(tmp_path)


def test_an_undo_log_of_slots_outside_the_ring_is_a_checkpoint_error(tmp_path):
    """replay/undo-<since>.bin is data from the run directory: a record naming a slot past the ring ends the resume in
    one line (a CheckpointError, which the run prints), never in an IndexError's traceback."""
    from resact_bench.replay.buffer import ReplayBuffer

    buffer = ReplayBuffer(8, (3, 2, 2), 1, 1, seed=0, storage_dir=tmp_path / "replay")
    buffer.reset(np.zeros((3, 2, 2), np.uint8))
    space = gym.spaces.Box(-1, 1, (1,), np.float32)
    state = training_state(Counters(8, 1, 0, 0, 8), {}, replay_buffer=buffer, log=FakeLog(), action_space=space)
    save_checkpoint(tmp_path, state)
    checkpoint = load_checkpoint(tmp_path)
    undo = tmp_path / "replay" / f"undo-{checkpoint['replay_buffer']['next_g']}.bin"
    record = np.zeros(1, buffer._storage.undo.dtype)
    record["slot"] = 10**9
    undo.write_bytes(record.tobytes())
    again = ReplayBuffer(8, (3, 2, 2), 1, 1, seed=0, storage_dir=tmp_path / "replay")
    message = "the checkpoint's replay buffer or RNG state cannot be put back (IndexError: index 1000000000 is out of"
    with pytest.raises(CheckpointError, match=re.escape(message)):
        restore_training_state(checkpoint, {}, replay_buffer=again, action_space=space)
