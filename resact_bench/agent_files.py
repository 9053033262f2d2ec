"""The agent files (``agents/<name>.py``) as the library sees them: the roster, importing one, timing its update.

- ``BASELINES`` / ``AGENTS``: the paper's four baselines in its Table 1 order, and all eight agents (each baseline
  followed by its ``_resact`` twin). One roster for the commands, benchmarks and tests.
- ``load_agent(name)``: ``agents/<name>.py`` imported as a module (its ``__main__`` block, the training loop, does not
  run), with a clear error listing the agent files when there is none of that name.
- ``make_agent_learner(module, args)``: the agent's ``make_learner`` for frames of ``args.image_size``, seeded.
- ``synthetic_replay(image_size)``: a ``ReplayBuffer`` of random frames: the same sampling and stacking work as a real
  run's (convolutions do not read content).
- ``seconds_per_update(module, args, device)``: the mean wall time of the agent's update, measured.
- ``declared_defaults(name)``: a roster agent's ``Args`` defaults read from its source, without importing it (no torch,
  and no file a record names is ever run).

The agent files stay single-file scripts (CleanRL style); what the library needs of one is its ``Args`` dataclass and
the module-level ``make_learner(args, input_shape, action_dim, device)`` and ``update(batch, step, args, **learner)``.
"""

from __future__ import annotations

import ast
import importlib.util
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "AGENTS_DIR",
    "BASELINES",
    "AGENTS",
    "ACTION_DIM",
    "FRAME_STACK",
    "load_agent",
    "make_agent_learner",
    "synthetic_replay",
    "seconds_per_update",
    "declared_defaults",
]

AGENTS_DIR = Path(__file__).resolve().parent.parent / "agents"
BASELINES = ("sac_pixel", "deepmdp", "rad", "deeprad")
"""The paper's baselines in its Table 1 order; each has an ``<name>_resact`` twin."""
AGENTS = tuple(name for base in BASELINES for name in (base, f"{base}_resact"))

FRAME_STACK = 3
ACTION_DIM = 6  # dmc/cheetah_run's: an update's cost hardly depends on it


def load_agent(name: str, agents_dir: str | Path | None = None) -> Any:
    """``<agents_dir>/<name>.py`` (default: the repository's ``agents/``) imported as a module, ``__main__`` not run."""
    path = Path(agents_dir or AGENTS_DIR) / f"{name}.py"
    if not path.is_file():
        known = sorted(p.stem for p in path.parent.glob("*.py"))
        raise FileNotFoundError(f"no agent file {path}; the agent files there are: {', '.join(known) or 'none'}")
    spec = importlib.util.spec_from_file_location(f"resact_bench_agent_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_agent_learner(
    module: Any, agent_args: Any, seed: int = 0, device: str = "cpu", action_dim: int = ACTION_DIM
) -> dict[str, Any]:
    """``module.make_learner`` for frames of ``agent_args.image_size`` (84 where None), seeded: the same weights for
    the same seed. The networks' input is what the agent's loop gives them: the translate canvas where the agent has
    one (RAD's translate), else the frame stack."""
    import torch

    size = agent_args.image_size or 84
    obs_shape = (3 * FRAME_STACK, size, size)
    input_shape = (
        (obs_shape[0], agent_args.translate_size, agent_args.translate_size)
        if hasattr(agent_args, "translate_size")
        else obs_shape
    )
    torch.manual_seed(seed)
    return module.make_learner(agent_args, input_shape, action_dim, device)


def synthetic_replay(
    image_size: int, steps: int = 300, episode: int = 50, seed: int = 0, action_dim: int = ACTION_DIM
) -> Any:
    """A ``ReplayBuffer`` holding ``steps`` agent steps of random frames, actions and rewards, episodes of
    ``episode`` steps."""
    from resact_bench.replay.buffer import ReplayBuffer

    rng = np.random.default_rng(seed)
    frame = (3, image_size, image_size)
    buffer = ReplayBuffer(steps + steps // episode + 2, frame, FRAME_STACK, action_dim, seed=seed)
    for t in range(steps):
        if t % episode == 0:
            stack = np.concatenate([rng.integers(0, 256, frame, dtype=np.uint8)] * FRAME_STACK)
            buffer.reset(stack)  # a reset stack: k copies of its frame
        stack = np.concatenate([stack[3:], rng.integers(0, 256, frame, dtype=np.uint8)])  # the next frame stack
        buffer.add(
            rng.uniform(-1, 1, action_dim).astype(np.float32),
            float(rng.standard_normal()),
            stack,
            False,
            (t + 1) % episode == 0,
        )
    return buffer


def prepared_learner(
    module: Any, agent_args: Any, seed: int = 0, device: str = "cpu", *, bf16: str | None = None
) -> tuple[dict[str, Any], Any]:
    """``make_agent_learner`` in the agent's fast path (``--channels-last``; ``--bf16``, or ``bf16`` if given), as a
    run trains it: the learner, and the ``FastPath`` whose ``autocast()`` its updates run in."""
    import torch

    from resact_bench.perf.fastpath import select_fast_path

    fast = select_fast_path(
        device,
        bf16=getattr(agent_args, "bf16", "off") if bf16 is None else bf16,
        channels_last=getattr(agent_args, "channels_last", True),
    )
    learner = make_agent_learner(module, agent_args, seed=seed, device=device)
    fast.prepare(*[m for m in learner.values() if isinstance(m, torch.nn.Module)])
    return learner, fast


def seconds_per_update(module: Any, agent_args: Any, device: str = "cpu", updates: int = 2) -> float:
    """Mean seconds of the agent's update at ``agent_args.batch_size`` on ``device``, in its default fast path
    (``--channels-last``, ``--bf16``), after one warm-up update; ``updates`` even so the delayed actor counts half."""
    import torch

    learner, fast = prepared_learner(module, agent_args, device=device)
    buffer = synthetic_replay(agent_args.image_size or 84, steps=max(60, 2 * agent_args.batch_size // 3))

    def one(step: int) -> None:
        batch = buffer.sample(agent_args.batch_size, device)
        with fast.autocast():
            module.update(batch, step, agent_args, **learner)
        if torch.device(device).type == "cuda":
            torch.cuda.synchronize(device)

    one(1)
    start = time.perf_counter()
    for step in range(2, 2 + updates):
        one(step)
    return (time.perf_counter() - start) / updates


def _literal_fields(path: Path, class_name: str) -> dict[str, Any]:
    """The fields of ``class_name`` in ``path`` whose defaults are literals (``1e-3``, ``"off"``, ``None``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    cls = next((n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == class_name), None)
    fields: dict[str, Any] = {}
    for node in cls.body if cls else []:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value is not None:
            try:
                fields[node.target.id] = ast.literal_eval(node.value)
            except ValueError:
                fields[node.target.id] = _EXPRESSION  # (the file's own name): not a setting to compare
    return fields


_EXPRESSION = object()


def declared_defaults(name: str) -> dict[str, Any] | None:
    """``agents/<name>.py``'s ``Args`` defaults (with ``RunArgs``'s, which it extends) as its source declares them, for
    the roster's agents only; None for any other name. Read, never imported: the leaderboard labels a run by its
    settings without the learning stack, and a name from a record never selects code to run."""
    if name not in AGENTS:
        return None
    run_args = _literal_fields(Path(__file__).resolve().parent / "training" / "run.py", "RunArgs")
    fields = {**run_args, **_literal_fields(AGENTS_DIR / f"{name}.py", "Args")}
    return {k: v for k, v in fields.items() if v is not _EXPRESSION}
