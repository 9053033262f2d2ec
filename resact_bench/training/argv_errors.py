"""Parser errors in one line: what tyro reports in a multi-line box, said as ``prog: error: --flag value: ...``.

- ``parse_or_exit(parse, args_type, argv)``: run ``parse()`` (the tyro call); if it fails, print one line per mistake
  of ``argv`` naming the flag, the value and what is accepted (``argv_problems``), and exit 2, as ``check_args`` does
  for values out of range. ``--help`` and a successful parse are untouched.
- ``argv_problems(args_type, argv)``: those lines, from ``argv`` and the fields of the ``Args`` dataclass alone.

Why: tyro's boxes (6 to 15 lines, wrapped at 80 columns) bury the one fact a user needs, and the README promises one
line per mistake. The lines are derived from the dataclass' fields and annotations, so every agent's extra flags are
covered; a failure the diagnosis does not recognise is still one line, tyro's own text with the box taken off.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import io
import os
import re
import sys
import types
import typing
from collections.abc import Callable, Sequence
from typing import Any, Literal, TypeVar, Union

__all__ = ["argv_problems", "parse_or_exit"]

T = TypeVar("T")

_AGENT_HINTS = {  # flags of resact-bench sweep that an agent is given by mistake
    "--seeds": "an agent runs one seed (--seed N); for several: "
    "resact-bench sweep --agents AGENT --envs TASK --seeds 3",
    "--envs": "an agent runs one task (--env TASK); for several: resact-bench sweep --agents AGENT --envs TASK,TASK",
    "--agents": "this is one agent's file; for several agents: resact-bench sweep --agents A,B --envs TASK",
}


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _kind(annotation: Any) -> tuple[str, Any]:
    """What a field's annotation accepts: ("bool", None), ("choice", values), ("int"|"float"|"str", optional)."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    optional = False
    if origin in (Union, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        optional = len(rest) < len(args)
        if len(rest) == 1:
            annotation = rest[0]
            origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if annotation is bool:
        return "bool", None
    if origin is Literal:
        return "choice", tuple(str(a) for a in args)
    for kind in (int, float, str):
        if annotation is kind:
            return kind.__name__, optional
    return "other", optional


def _value_problem(flag: str, kind: str, extra: Any, value: str) -> str | None:
    """Why ``value`` is not a value of ``flag``, or None."""
    if kind == "choice":
        return None if value in extra else f"{flag} {value}: must be one of {', '.join(extra)}"
    none = " or None" if extra is True else ""
    if extra is True and value == "None":
        return None
    if kind == "int":
        try:
            int(value)
        except ValueError:
            hint = ""
            match = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([kKmM])", value)
            if match:
                number = float(match.group(1)) * (1_000 if match.group(2) in "kK" else 1_000_000)
                hint = f", e.g. {int(number)} (suffixes like k are not read)"
            elif re.fullmatch(r"\d+\.0*|\d+e\d+", value):
                hint = f", e.g. {int(float(value))}"
            return f"{flag} {value}: must be an int{none}{hint}"
    elif kind == "float":
        try:
            float(value)
        except ValueError:
            return f"{flag} {value}: must be a number{none}"
    return None


def argv_problems(args_type: type, argv: Sequence[str]) -> list[str]:
    """One line per mistake of ``argv`` for the dataclass ``args_type``: an unknown flag (with the nearest known
    one), a value the flag's type does not take (with what it takes), a switch given a value, a missing value.

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Args:
        ...     seed: int = 1
        ...     overlap: bool = False
        >>> for line in argv_problems(Args, ["--seed", "1e3", "--overlap", "yes", "--sed", "2"]):
        ...     print(line)
        --seed 1e3: must be an int, e.g. 1000
        --overlap yes: --overlap is a switch, it takes no value: give --overlap or --no-overlap
        --sed: no such flag; did you mean --seed?
    """
    hints = typing.get_type_hints(args_type)
    fields = {f.name: _kind(hints.get(f.name, f.type)) for f in dataclasses.fields(args_type)}
    flags: dict[str, tuple[str, str, Any]] = {}  # what one types -> (field, kind, extra)
    for name, (kind, extra) in fields.items():
        flags[_flag(name)] = (name, kind, extra)
        if kind == "bool":
            flags["--no-" + name.replace("_", "-")] = (name, kind, extra)
    problems: list[str] = []
    tokens = list(argv)
    i = 0
    while i < len(tokens):
        token = tokens[i]
        i += 1
        if token in ("-h", "--help"):
            continue
        if not token.startswith("--"):
            previous = tokens[i - 2] if i >= 2 else ""
            if previous in flags and flags[previous][1] == "bool":
                name = flags[previous][0].replace("_", "-")
                problems.append(
                    f"{previous} {token}: {previous} is a switch, it takes no value: give --{name} or --no-{name}"
                )
            else:
                problems.append(f"{token}: not a flag (flags start with --; a value goes right after its flag)")
            continue
        flag, eq, inline = token.partition("=")
        if flag not in flags:
            close = difflib.get_close_matches(flag, list(flags), n=1, cutoff=0.75)
            hint = _AGENT_HINTS.get(flag) or (f"did you mean {close[0]}?" if close else "see --help for the flags")
            problems.append(f"{flag}: no such flag; {hint}")
            if i < len(tokens) and not tokens[i].startswith("--") and not eq:
                i += 1  # its value goes with it
            continue
        _, kind, extra = flags[flag]
        if kind == "bool":
            if eq:
                name = flag.removeprefix("--no-").removeprefix("--")
                problems.append(f"{token}: {flag} is a switch, it takes no value: give --{name} or --no-{name}")
            continue
        if eq:
            value = inline
        elif i < len(tokens) and not (tokens[i].startswith("--") and len(tokens[i]) > 2):
            value = tokens[i]
            i += 1
        else:
            what = f"one of {', '.join(extra)}" if kind == "choice" else f"a{'n' if kind == 'int' else ''} {kind}"
            problems.append(f"{flag}: needs a value ({what})")
            continue
        problem = _value_problem(flag, kind, extra, value)
        if problem:
            problems.append(problem)
    return problems


def _unboxed(text: str) -> str:
    """tyro's box as one line: its frame and rules dropped, its lines joined."""
    lines = []
    for line in text.splitlines():
        line = line.strip().strip("│╭╮╰╯─").strip()
        if line and not line.startswith(("For full helptext", "Argument helptext")):
            lines.append(line)
    return re.sub(r"\s+", " ", " ".join(lines)).strip() or "the flags could not be parsed (see --help)"


def parse_or_exit(parse: Callable[[], T], args_type: type, argv: Sequence[str], prog: str | None = None) -> T:
    """``parse()``, or, where it fails, one line per mistake on stderr and exit 2 (module docstring)."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return parse()
    except SystemExit as err:
        if not err.code:  # --help, or a clean exit: what tyro said goes out as it was
            sys.stderr.write(captured.getvalue())
            raise
        prog = prog or os.path.basename(sys.argv[0]) or "agent"
        problems = argv_problems(args_type, argv) or [_unboxed(captured.getvalue())]
        for problem in problems:
            print(f"{prog}: error: {problem}", file=sys.stderr)
        raise SystemExit(2) from None
