"""Stated protocols: runs made under declared settings that differ from the paper's, reported apart from its tables.

A results folder holding ``protocol.json`` declares the protocol of every run below it (the nearest such file
above a run directory wins)::

    {"schema": 1, "name": "cpu-mini", "title": "CPU mini protocol", "budget": 50000,
     "description": "...", "reductions": ["50K environment steps (paper: 100K and 500K)", ...],
     "settings": {"image_size": 64, "batch_size": 64, "bf16": "off", ...},
     "agent_settings": {"rad": {"crop_size": 59}, ...},
     "figures": {"primary": "final", "secondary": "mean_last_3"}}

``settings`` (for every agent) and ``agent_settings`` (per agent) are ``Args`` fields each run's ``config.json`` must
hold with exactly these values; ``reductions`` say, in words, how the protocol departs from the paper's; the
leaderboard prints them in the section's header, so no number of a stated protocol is shown without them. A run that
does not match its protocol is reported as an input problem and left out; so is a pair (a baseline and its
``_resact`` twin on the same task and seed) whose settings differ in anything but RAL/ODL and run logistics.

``figures`` (optional) pre-registers what the section reports: a ``primary`` figure and, optionally, a ``secondary``
one (``aggregate.FIGURES``: ``final``, the score at the budget as the paper's tables; ``mean_last_K``, each run's
mean over its last K evaluations up to the budget, which does not hinge on a single evaluation). Without it the
section shows ``final`` alone, as before.

- ``Protocol`` / ``read_protocol(path)``: one ``protocol.json``.
- ``assign_protocols(runs, problems)``: each run's protocol (``Run.protocol``), the protocols found, and the runs
  kept (those that match).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from resact_bench.errors import InputError
from resact_bench.leaderboard.aggregate import FIGURES, figure_last
from resact_bench.leaderboard.runs import (
    MAX_STEPS,
    PROTOCOL_FILE,
    SLUG,
    Problem,
    Run,
    parse_json,
    protocol_file,
    read_input,
    show,
)
from resact_bench.training.records import COMMAND_FLAGS, RESUME_MAY_CHANGE

__all__ = ["PROTOCOL_FILE", "Protocol", "read_protocol", "assign_protocols", "LOGISTICS"]

LOGISTICS = frozenset({"exp_name", "env", "seed", "preset", "ral", "odl"}) | RESUME_MAY_CHANGE | COMMAND_FLAGS
"""``Args`` fields that may differ between the two sides of a pair: which run it is, how and where it runs and is logged
(``records.RESUME_MAY_CHANGE``: threads, device, checkpoints...), the command's own flags (``records.COMMAND_FLAGS``),
the preset's name (its values are compared field by field), and the two switches of ResAct itself (a baseline file
has no ``ral``/``odl``). Runs of commits before some of these flags existed then pair with later ones."""


@dataclass(frozen=True)
class Protocol:
    name: str
    title: str
    budget: int
    """Environment steps every run of the protocol trains for; its tables are shown at this budget."""
    description: str
    reductions: tuple[str, ...]
    settings: dict[str, Any] = field(default_factory=dict)
    agent_settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    path: Path | None = None
    figures: tuple[str, ...] = ("final",)
    """The pre-registered figures, primary first (``aggregate.FIGURES``); ``("final",)`` where none is declared."""
    figures_declared: bool = False
    """Whether ``protocol.json`` names its figures (the section then says they were pre-registered)."""

    def expected(self, agent: str) -> dict[str, Any]:
        """The ``Args`` values a run of ``agent`` must have under this protocol."""
        return {**self.settings, "total_timesteps": self.budget, **self.agent_settings.get(agent, {})}


def read_protocol(path: str | Path, root: str | Path | None = None) -> Protocol:
    """One ``protocol.json``, a regular file inside ``root`` (the input folder; default: the file's own folder);
    ``ValueError`` naming the file and the field when it is not a valid declaration. Its ``name`` goes into figure
    names and the document, so it must be a slug (``runs.SLUG``); the texts are printed escaped."""
    path = Path(path)
    try:
        data = parse_json(read_input(path, root if root is not None else path.parent))
    except (OSError, InputError) as err:
        raise ValueError(f"{path}: not readable as JSON ({err})") from None
    need = {"name": str, "title": str, "budget": int, "description": str, "reductions": list}
    bad = [k for k, t in need.items() if not isinstance(data.get(k), t) or isinstance(data.get(k), bool)]
    if not isinstance(data, dict) or bad:
        raise ValueError(
            f"{path}: a protocol needs {', '.join(f'{k} ({t.__name__})' for k, t in need.items())}; "
            f"missing or mistyped: {', '.join(bad) if isinstance(data, dict) else 'all'}"
        )
    if not SLUG.fullmatch(data["name"]):
        raise ValueError(
            f"{path}: name {show(data['name'])} is not a slug (letters, digits, '_', '.', '-', at most 100, not "
            "starting with '.' or '-'): it names the protocol's figures, e.g. 'cpu-mini'"
        )
    if not all(isinstance(r, str) for r in data["reductions"]):
        raise ValueError(f"{path}: reductions must be a list of str (each says how the protocol departs)")
    if not 0 < data["budget"] <= MAX_STEPS or not data["reductions"]:
        raise ValueError(
            f"{path}: budget must be > 0 (and at most 10**12) and reductions must say how the protocol departs from "
            "the paper's (a protocol without reductions is the paper's: leave protocol.json out)"
        )
    settings, agent_settings = data.get("settings", {}), data.get("agent_settings", {})
    if (
        not isinstance(settings, dict)
        or not isinstance(agent_settings, dict)
        or not all(isinstance(v, dict) for v in agent_settings.values())
    ):
        raise ValueError(
            f"{path}: settings must be an object of Args fields, agent_settings an object of such objects per agent"
        )
    figures = _read_figures(path, data.get("figures"))
    return Protocol(
        data["name"],
        data["title"],
        data["budget"],
        data["description"],
        tuple(str(r) for r in data["reductions"]),
        settings,
        agent_settings,
        path,
        figures or ("final",),
        figures is not None,
    )


def _read_figures(path: Path, figures: Any) -> tuple[str, ...] | None:
    """``figures`` of a protocol.json as (primary, secondary?); None when it is absent; ``ValueError`` when invalid."""
    if figures is None:
        return None
    known = "; ".join(f"{k}: {v}" for k, v in FIGURES.items())
    if not isinstance(figures, dict) or "primary" not in figures or set(figures) - {"primary", "secondary"}:
        raise ValueError(
            f"{path}: figures must be an object with a primary figure and optionally a secondary one, e.g. "
            f'{{"primary": "final", "secondary": "mean_last_3"}}; got {json.dumps(figures)}'
        )
    for role in ("primary", "secondary"):
        name = figures.get(role, "final")
        if not isinstance(name, str) or figure_last(name) is None:
            raise ValueError(f"{path}: figures.{role}: unknown figure {json.dumps(name)}; the figures are {known}")
    if figures.get("secondary") == figures["primary"]:
        raise ValueError(f"{path}: figures: the secondary figure must differ from the primary ({figures['primary']})")
    return tuple(figures[r] for r in ("primary", "secondary") if r in figures)


def _pair_differences(a: Run, b: Run) -> list[str]:
    args_a, args_b = a.config.get("args", {}), b.config.get("args", {})
    return sorted(
        k for k in (set(args_a) | set(args_b)) - LOGISTICS if args_a.get(k, "<unset>") != args_b.get(k, "<unset>")
    )


def assign_protocols(runs: list[Run], problems: list[Problem]) -> tuple[list[Run], dict[str, Protocol]]:
    """Set ``run.protocol`` from the nearest ``protocol.json`` above each run; return the runs kept and the protocols.

    Appends to ``problems``: an unreadable protocol file (its runs are left out), a run whose ``Args`` differ from its
    protocol's, a pair whose two sides differ in more than RAL/ODL, and two protocol files that share a name.
    """
    protocols: dict[str, Protocol] = {}
    by_file: dict[Path, Protocol | None] = {}
    kept: list[Run] = []
    for run in runs:
        file = protocol_file(run.path, run.root)
        if file is None:
            kept.append(run)
            continue
        if file not in by_file:
            try:
                by_file[file] = read_protocol(file, run.root)
            except ValueError as err:
                problems.append(Problem(file, None, f"{str(err).removeprefix(f'{file}: ')} (its runs are left out)"))
                by_file[file] = None
            proto = by_file[file]
            if proto is not None and proto.name in protocols and protocols[proto.name].path != file:
                problems.append(
                    Problem(
                        file,
                        None,
                        f"protocol name {proto.name!r} is also declared by "
                        f"{protocols[proto.name].path} (its runs are left out)",
                    )
                )
                by_file[file] = None
            elif proto is not None:
                protocols[proto.name] = proto
        proto = by_file[file]
        if proto is None:
            continue
        args = run.config.get("args", {})
        wrong = [
            f"{k}={args.get(k, '<unset>')!r} (protocol: {v!r})"
            for k, v in proto.expected(run.agent).items()
            if args.get(k, "<unset>") != v
        ]
        if wrong:
            problems.append(
                Problem(
                    run.path / "config.json",
                    None,
                    f"does not follow protocol {proto.name!r} ({proto.path}): {', '.join(wrong)} (run left out)",
                )
            )
            continue
        run.protocol = proto.name
        kept.append(run)
    by_key = {(r.protocol, r.agent, r.task, r.seed): r for r in kept if r.protocol}
    for (name, agent, task, seed), run in sorted(by_key.items()):
        twin = by_key.get((name, f"{agent}_resact", task, seed))
        if twin is not None and (diff := _pair_differences(run, twin)):
            problems.append(
                Problem(
                    twin.path / "config.json",
                    None,
                    f"protocol {name!r}: {agent} and {twin.agent} "
                    f"on {task} seed {seed} differ in {', '.join(diff)}, not only in RAL/ODL",
                )
            )
    return kept, protocols
