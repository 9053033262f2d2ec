"""Checkpoints: atomic replacement, RNG round trip, the episode-boundary schedule, and the stop on NaN losses."""

import random
import re

import numpy as np
import pytest
import torch

from resact_bench.checkpoint import (
    CheckpointSchedule,
    NonFiniteLossError,
    check_finite,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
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
    with pytest.raises(NonFiniteLossError, match=re.escape(
            f"training stopped: loss actor_loss=inf at env step 120. The last good checkpoint is "
            f"{tmp_path / 'checkpoint.pt'} (env step 80)")):
        check_finite({"qf_loss": 0.5, "actor_loss": float("inf")}, 120, tmp_path)
