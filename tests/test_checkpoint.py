"""Checkpoints: atomic replacement, verified loads, the previous checkpoint kept, RNG round trip, the episode-boundary
schedule, and the stop on NaN losses."""

import json
import random
import re

import gymnasium as gym
import numpy as np
import pytest
import torch

from resact_bench.checkpoint import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    CheckpointSchedule,
    Counters,
    NonFiniteLossError,
    ResumeError,
    check_finite,
    episode_seed,
    load_checkpoint,
    restore_training_state,
    resume_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
    training_state,
    verify_checkpoint,
)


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
    from resact_bench.replay import ReplayBuffer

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
    with pytest.raises(KeyError, match=re.escape("the checkpoint holds no state for critic: it is of another agent")):
        restore_training_state(
            checkpoint, {**learner2, "critic": learner2["net"]}, replay_buffer=buffer2, action_space=space2
        )


def test_resume_checkpoint_starts_afresh_only_without_results(tmp_path):
    assert resume_checkpoint(tmp_path / "never_ran") is None
    (tmp_path / "evals.jsonl").write_text("")
    assert resume_checkpoint(tmp_path) is None  # a run that died before its first evaluation: nothing to lose
    (tmp_path / "evals.jsonl").write_text('{"schema": 1}\n')
    with pytest.raises(ResumeError, match=re.escape(f"--resume: {tmp_path} holds evaluations but no checkpoint.pt")):
        resume_checkpoint(tmp_path)
    save_checkpoint(tmp_path, {"env_steps": 10})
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
    assert meta["format"] == CHECKPOINT_FORMAT == 2 and meta["env_steps"] == 7 and len(meta["sha256"]) == 64
    assert path.read_bytes().startswith(b"resact-bench checkpoint {")
    (tmp_path / "other.pt").write_bytes(b"\x80\x04 something else")
    with pytest.raises(CheckpointError, match=re.escape("it is not a resact-bench checkpoint")):
        verify_checkpoint(tmp_path / "other.pt")


def test_a_checkpoint_of_format_1_still_loads(tmp_path):
    torch.save({"env_steps": 5}, tmp_path / "checkpoint.pt")  # what resact-bench wrote before checksums
    assert load_checkpoint(tmp_path)["env_steps"] == 5
    _damage(tmp_path / "checkpoint.pt", "truncated")
    with pytest.raises(CheckpointError, match="torch could not read it"):
        load_checkpoint(tmp_path)
