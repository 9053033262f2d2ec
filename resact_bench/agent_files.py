"""The agent files (``agents/<name>.py``) as the library sees them: what one provides, the roster, importing one,
timing its update.

- ``AgentFile``: what an agent file provides to the library, at module level: ``Args``, ``make_learner``, ``update``,
  ``network_input`` (what its networks see of the frames) and ``act`` (its action rule). The one statement of it:
  the training loop of each file uses these names, and the library calls them without running that loop (the
  analyses rebuild a run's policy, the benchmarks and ``resact-bench reproduce`` time the update).
- ``agent_problems(module)``: what a file lacks of ``AgentFile``, each name with what it should be.
- ``BASELINES`` / ``AGENTS``: the paper's four baselines in its Table 1 order, and all eight agents (each baseline
  followed by its ``_resact`` twin). One roster for the commands, benchmarks and tests.
- ``load_agent(name)``: ``agents/<name>.py`` imported as a module (its ``__main__`` block, the training loop, does not
  run) and checked against ``AgentFile``, with a clear error listing the agent files when there is none of that name.
- ``network_input_shape(agent, args, obs_shape)``: what the agent's networks see of frames of ``obs_shape``.
- ``make_agent_learner(module, args)``: the agent's ``make_learner`` for frames of ``args.image_size``, seeded.
- ``synthetic_replay(image_size)``: a ``ReplayBuffer`` of random frames: the same sampling and stacking work as a real
  run's (convolutions do not read content).
- ``seconds_per_update(module, args, device)``: the mean wall time of the agent's update, measured.
- ``declared_defaults(name)``: a roster agent's ``Args`` defaults read from its source, without importing it (no torch,
  and no file a record names is ever run).
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import inspect
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

__all__ = [
    "AGENTS_DIR",
    "BASELINES",
    "AGENTS",
    "ACTION_DIM",
    "FRAME_STACK",
    "AgentFile",
    "agent_problems",
    "load_agent",
    "network_input_shape",
    "make_agent_learner",
    "prepared_learner",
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


class AgentFile(Protocol):
    """What an agent file provides to the library, at module level (``agents/*.py`` are eight of them).

    ``Args``: a dataclass extending ``resact_bench.training.run.RunArgs`` (the flags every run shares) with the
    algorithm's flags, a one-line help string under each, a numeric flag's range declared with it
    (``training.validate.Bounds``); its defaults are the experiment's. A run records its fields (``config.json``),
    from which the analyses build ``Args`` again. Each function is stated by its signature and one phrase, which is
    also what ``load_agent`` says of a file without it.
    """

    Args: type

    def make_learner(self, args: Any, input_shape: tuple[int, ...], action_dim: int, device: Any) -> dict[str, Any]:
        """the networks and optimizers by name (what a checkpoint saves), "actor" among them, for networks that see
        input_shape (see network_input_shape)"""

    def update(self, batch: Any, agent_steps: int, args: Any, **learner: Any) -> Mapping[str, Any]:
        """one update, the agent_steps-th agent step's, on a replay batch (ReplayBuffer.sample), the learner's
        parts as keywords; the losses by name"""

    def network_input(self, args: Any, frames: Any) -> Any:
        """a batch of frame stacks as stored (uint8, B x 3 frame_stack x H x W) as the networks see them when
        acting: the frames themselves, or RAD's central crop at the centre of its canvas; applied alike to o_t and
        o_{t-1}"""

    def act(self, actor: Any, args: Any, obs: Mapping[str, Any], deterministic: bool, device: Any) -> np.ndarray:
        """the action rule: one action (numpy) for one observation of an rb.make(..., previous_step=True) env, on
        network_input of its frames: a policy sample, or the policy mean when deterministic (evaluations, analyses)"""


_FUNCTIONS = ("make_learner", "update", "network_input", "act")


def _should_be(name: str) -> str:
    """``AgentFile``'s statement of ``name``: its call and what it does."""
    stub = getattr(AgentFile, name)
    parameters = list(inspect.signature(stub).parameters.values())[1:]  # no self: a module's function
    call = f"{name}({', '.join(str(p).split(':')[0] for p in parameters)})"
    return f"`{call}`: {' '.join(inspect.getdoc(stub).split())}"


def agent_problems(module: Any) -> list[str]:
    """What ``module`` (an imported agent file) lacks of ``AgentFile``, one entry per name; empty when nothing."""
    from resact_bench.training.run import RunArgs  # torch: the agent file imported it already

    problems = [
        f"no module-level {name}, which should be {_should_be(name)}"
        for name in _FUNCTIONS
        if not callable(getattr(module, name, None))
    ]
    args = getattr(module, "Args", None)
    if not (isinstance(args, type) and dataclasses.is_dataclass(args) and issubclass(args, RunArgs)):
        what = "no module-level Args" if args is None else "an Args that is no dataclass extending RunArgs"
        problems.append(f"{what}, which should be a dataclass extending resact_bench.training.run.RunArgs")
    return problems


def load_agent(name: str, agents_dir: str | Path | None = None) -> AgentFile:
    """``<agents_dir>/<name>.py`` (default: the repository's ``agents/``) imported as a module, ``__main__`` not run.

    Raises:
        FileNotFoundError: there is no such file (the message lists the agent files there).
        AgentFileError: the file lacks a name of ``AgentFile`` (the message says which, and what it should be).
    """
    path = Path(agents_dir or AGENTS_DIR) / f"{name}.py"
    if not path.is_file():
        known = sorted(p.stem for p in path.parent.glob("*.py"))
        raise FileNotFoundError(f"no agent file {path}; the agent files there are: {', '.join(known) or 'none'}")
    spec = importlib.util.spec_from_file_location(f"resact_bench_agent_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    problems = agent_problems(module)
    if problems:
        from resact_bench.errors import AgentFileError  # not at the top: the leaderboard imports this module light

        raise AgentFileError(
            f"{path}: the agent file has {'; '.join(problems)} (resact_bench.agent_files.AgentFile; the files in "
            "agents/ have each)"
        )
    return module


def network_input_shape(agent: AgentFile, args: Any, obs_shape: tuple[int, int, int]) -> tuple[int, int, int]:
    """What ``agent``'s networks see of frame stacks of ``obs_shape`` (its ``network_input`` of a zero batch): the
    ``input_shape`` of its ``make_learner``, as its training loop computes it."""
    import torch

    return tuple(agent.network_input(args, torch.zeros((1, *obs_shape), dtype=torch.uint8)).shape[1:])


def make_agent_learner(
    module: Any, agent_args: Any, seed: int = 0, device: str = "cpu", action_dim: int = ACTION_DIM
) -> dict[str, Any]:
    """``module.make_learner`` for frames of ``agent_args.image_size`` (84 where None), seeded: the same weights for
    the same seed, for the input the agent's networks see (``network_input_shape``)."""
    import torch

    size = agent_args.image_size or 84
    input_shape = network_input_shape(module, agent_args, (3 * FRAME_STACK, size, size))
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
        device, bf16=agent_args.bf16 if bf16 is None else bf16, channels_last=agent_args.channels_last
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
