"""resact_bench.training.run: the finite-loss check reads losses in batches (no host sync per update) and still stops a
diverged run before it evaluates or checkpoints, naming the env step it diverged at."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from resact_bench.errors import NonFiniteLossError
from resact_bench.training.checkpoint import verify_checkpoint
from resact_bench.training.run import DeferredLossCheck, RunArgs, TrainingRun


def losses(value: float = 1.0) -> dict[str, torch.Tensor]:
    return {"losses/qf_loss": torch.tensor(value), "losses/actor_loss": torch.tensor(0.5)}


def test_losses_are_read_once_per_interval_not_once_per_update(monkeypatch):
    reads = []
    real_tolist = torch.Tensor.tolist
    monkeypatch.setattr(torch.Tensor, "tolist", lambda self: reads.append(self.numel()) or real_tolist(self))
    check = DeferredLossCheck(every=100)
    for step in range(250):
        check.add(losses(), env_steps=8 * step)
    assert check.reads == 2 and len(reads) == 2 and reads == [200, 200]  # 100 updates x 2 losses, read at once
    check.flush()
    assert check.reads == 3 and reads[-1] == 100
    check.flush()  # nothing pending: no read
    assert check.reads == 3


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_bad_loss_raises_naming_the_first_bad_update(tmp_path, bad):
    check = DeferredLossCheck(every=100, run_dir=tmp_path)
    for step in range(30):
        check.add(losses(bad if step in (12, 20) else 1.0), env_steps=8 * step)
    with pytest.raises(NonFiniteLossError, match=r"losses/qf_loss=.*at env step 96\. No checkpoint was taken yet"):
        check.flush()


def test_the_interval_bounds_what_is_kept():
    check = DeferredLossCheck(every=3)
    with pytest.raises(NonFiniteLossError, match="at env step 2"):
        for step in range(5):  # the third add reads, and finds the bad one
            check.add(losses(math.nan if step == 2 else 1.0), env_steps=step)
    assert check.reads == 1


@dataclasses.dataclass
class TinyArgs(RunArgs):
    exp_name: str = "tiny"
    batch_size: int = 4
    buffer_size: int = 200
    learning_starts: int = 0


def tiny_args(tmp_path, **changes) -> TinyArgs:
    flags = dict(total_timesteps=1600, eval_every=1600, eval_episodes=1, image_size=32, episode_env_steps=80)
    flags.update(checkpoint_every=80, device="cpu", out_dir=str(tmp_path))
    return TinyArgs(env="dmc/cartpole_swingup", **{**flags, **changes})


def test_a_run_stops_at_a_bad_loss_before_its_next_checkpoint(tmp_path):
    """The loop of an agent with TrainingRun, its update replaced by losses that go NaN at one update: no checkpoint
    after that update is written, and the error names its env step."""
    run = TrainingRun(tiny_args(tmp_path))
    bad_update = 25  # 10 agent steps an episode (80 env steps, action repeat 8): the third episode
    run.prepare({}, lambda batch, agent_steps, args: losses(math.nan if agent_steps == bad_update else 1.0))
    run.start(lambda obs, deterministic: np.zeros(run.action_dim, np.float32))
    with pytest.raises(NonFiniteLossError, match="at env step 200"):
        while run.training():
            action = run.env.action_space.sample()
            next_obs, reward, terminated, truncated = run.step(action)
            run.replay_buffer.add(action, reward, next_obs["pixels"], terminated, truncated)
            run.update_when_due()
            if terminated or truncated:
                run.next_episode()
            run.evaluate_when_due()
    run.env.close()
    run.eval_env.close()
    assert verify_checkpoint(run.run_dir / "checkpoint.pt")["env_steps"] == 160  # the last before update 25


def test_the_loop_rules_are_the_runs(tmp_path):
    """The warm-up and the updates follow ``LearningStart`` (the step crossing --learning-starts acts at random and
    updates), evaluations come from ``evaluate_when_due`` alone (at each --eval-every and at the budget), and the
    run is whole from its construction on."""
    run = TrainingRun(tiny_args(tmp_path, learning_starts=20, total_timesteps=48, eval_every=16, checkpoint_every=0))
    assert run.progress is not None and run.replay_buffer is not None and run.learning_start.learning_starts == 20
    updates, evaluated = [], []
    run.prepare({}, lambda batch, agent_steps, args: updates.append(agent_steps) or losses())
    run.start(lambda obs, deterministic: evaluated.append(run.env_steps) or np.zeros(run.action_dim, np.float32))
    warm = []
    while run.training():
        warm.append(run.warming_up())
        action = run.env.action_space.sample()
        next_obs, reward, terminated, truncated = run.step(action)
        run.replay_buffer.add(action, reward, next_obs["pixels"], terminated, truncated)
        run.update_when_due()
        if terminated or truncated:
            run.next_episode()
        run.evaluate_when_due()
    run.close()
    # agent steps at env steps 0, 8, ..., 40 (action repeat 8): at random below 20; the third (16 -> 24) crosses 20,
    # so it acts at random and updates: the updates are those of agent steps 3 to 6
    assert warm == [True, True, True, False, False, False]
    assert updates == [3, 4, 5, 6]
    assert sorted(set(evaluated)) == [0, 16, 32, 48]


@pytest.mark.slow
def test_compiled_update_gives_the_eager_numbers():
    """--compile: torch.compile of an agent's update, on CPU, against the eager update from the same weights and
    batch (inductor fuses kernels, so equal to float32 rounding, not bit for bit)."""
    from resact_bench.agent_files import load_agent, make_agent_learner, synthetic_replay

    module = load_agent("sac_pixel")
    args = dataclasses.replace(module.Args(), batch_size=8, image_size=32, compile=True)
    buffer = synthetic_replay(32, steps=60)
    batches = [buffer.sample(8) for _ in range(2)]
    results = []
    for update in (module.update, torch.compile(module.update)):
        learner = make_agent_learner(module, args, seed=0)
        out = []
        for step, batch in enumerate(batches, start=1):  # step 2 updates the actor and temperature too
            torch.manual_seed(step)
            out.append({k: float(v) for k, v in update(batch, step, args, **learner).items()})
        results.append(out)
    eager, compiled = results
    for a, b in zip(eager, compiled):
        assert a.keys() == b.keys()
        for key in a:
            assert b[key] == pytest.approx(a[key], rel=1e-4, abs=1e-6), key
