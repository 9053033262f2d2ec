"""What the benchmark scripts share around their measurements: the JSON's header, the section loop, the tables they
print, the JSON they write, and their comma-list flags. ``bench.py`` and ``shared_cores.py`` print and write the same
way through it; ``gpu_check.py`` takes its header and JSON writing from here too.

- ``result_header(schema, quick, **fields)``: ``schema``, ``command``, ``started_at``, ``quick``, then ``fields``.
- ``run_sections(result, names, run, table)``: each section timed, with the load average before and after, its
  table printed as it ends.
- ``cell(value)`` / ``format_table(name, section, columns)``: a section as a markdown table under its reference.
- ``write_json(path, result)``: the JSON (``resact_bench.training.runlog``'s ``jsonable``: NaN becomes null).
- ``parse_names(parser, text, choices, flag)``: a comma-separated flag, each name checked.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from resact_bench.perf.hardware import load_average

__all__ = ["cell", "format_table", "parse_names", "result_header", "run_sections", "write_json"]

Columns = list[tuple[str, str]]
"""A table's columns: (row key, column label)."""


def result_header(schema: int, quick: bool, **fields: Any) -> dict[str, Any]:
    """The JSON's first keys: its ``schema``, the ``command`` that wrote it, when it started (UTC) and ``quick``."""
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    return {
        "schema": schema,
        "command": [Path(sys.executable).name, *sys.argv],
        "started_at": started,
        "quick": quick,
        **fields,
    }


def cell(value: Any) -> str:
    """A table cell: 3 significant digits below 10, thousands separators above 1000, bytes in MB/GB from 10 MB."""
    if value is None:
        return "-"
    if isinstance(value, dict):
        return " ".join(f"{k}={v}" for k, v in value.items()) or "(none)"
    if isinstance(value, list):
        return ", ".join(cell(v) for v in value)
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        if value >= 10_000_000:
            return f"{value / 1e9:.2f} GB" if value >= 1e9 else f"{value / 1e6:.1f} MB"
        return f"{value:,}"
    if isinstance(value, float):
        if value >= 1000:
            return f"{value:,.0f}"
        if value >= 100:
            return f"{value:.1f}"
        return f"{value:.2f}" if value >= 10 else f"{value:.3g}"
    return str(value)


def format_table(name: str, section: dict[str, Any], columns: Columns) -> str:
    """``## name``, the section's reference and notes, then its rows as a markdown table (a row with ``skipped``
    shows its task and the reason)."""
    lines = [f"## {name}", f"reference: {section['reference']}", f"notes: {section['notes']}", ""]
    header = [label for _, label in columns]
    body = []
    for row in section["rows"]:
        if "skipped" in row:
            body.append([row.get("task", "?"), f"skipped: {row['skipped'][:90]}"] + [""] * (len(columns) - 2))
        else:
            body.append([cell(row.get(key)) for key, _ in columns])
    widths = [max(len(h), *(len(r[i]) for r in body)) if body else len(h) for i, h in enumerate(header)]
    lines.append("| " + " | ".join(h.ljust(w) for h, w in zip(header, widths)) + " |")
    lines.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    lines += ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |" for r in body]
    return "\n".join(lines)


def run_sections(
    result: dict[str, Any],
    names: list[str],
    run: Callable[[str], dict[str, Any]],
    table: Callable[[str, dict[str, Any]], str],
) -> None:
    """Run each section (``run(name)``) into ``result["sections"]``, with its wall time and the load average before
    and after it; print its ``table`` as it ends."""
    for name in names:
        start, before = time.perf_counter(), load_average()
        section = run(name)
        section.update(wall_s=time.perf_counter() - start, loadavg_before=before, loadavg_after=load_average())
        result["sections"][name] = section
        print(table(name, section) + "\n", flush=True)


def write_json(path: Path, result: dict[str, Any]) -> None:
    """Write ``result`` to ``path`` (its folder made), NaN and infinities as null; say so."""
    from resact_bench.training.runlog import jsonable

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(jsonable(result), indent=1, allow_nan=False) + "\n")
    print(f"wrote {path}")


def parse_names(parser: argparse.ArgumentParser, text: str, choices: tuple[str, ...], flag: str) -> list[str]:
    """The names of a comma-separated flag; an unknown one, or none, is a usage error naming the choices."""
    names = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in names if s not in choices]
    if unknown or not names:
        parser.error(f"{flag}: unknown {unknown}; choose from {', '.join(choices)}")
    return names
