"""Replace one generated block of a campaign README, between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->``.

The tables a README quotes from records (``status.py``'s Status table, ``pairs.py``'s pair figures) are rebuilt from
the committed records rather than kept by hand, which drifted once. ``--check`` in each tool fails when the README's
block is not what the records give, so a test catches a block edited by hand or left stale.
"""

from __future__ import annotations

import sys
from pathlib import Path


def markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def rewrite(readme: Path, name: str, block: list[str], *, check: bool, tool: str, rerun: str) -> int:
    """Put ``block`` between the README's ``name`` markers; with ``check``, only compare. Exit status: 0 up to date
    (or written), 1 out of date (``check``), 2 the README lacks one pair of markers (``tool`` and ``rerun`` name the
    script and the command that fixes it in the messages)."""
    begin, end = markers(name)
    text = readme.read_text()
    if text.count(begin) != 1 or text.count(end) != 1:
        print(f"{tool}: {readme} needs one {begin} line and one {end} line around the generated block", file=sys.stderr)
        return 2
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    new = head + "\n".join([begin, *block, end]) + tail
    if check:
        if new != text:
            print(f"{tool}: {readme}'s {name} block is out of date; run {rerun}", file=sys.stderr)
            return 1
        return 0
    readme.write_text(new)
    return 0
