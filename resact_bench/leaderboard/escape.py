"""Strings from records into markdown and CSV, inert: what a run directory or a ``protocol.json`` says is shown, never
obeyed.

Identifiers (agents, tasks, groups, protocol names) are validated as slugs when read (``runs.SLUG``, ``runs.TASK``);
every other string from a record that reaches the document goes through one of these:

- ``md_text(text)``: plain text for a table cell or a sentence: ``\\``, ``|``, ``<``, ``>``, ``[``, ``]`` and
  backticks backslash-escaped (no table broken, no HTML, link, image or code span made), control characters and
  newlines as spaces, a leading ``#``, ``-``, ``+``, ``=`` escaped so a line cannot become a heading or a list
  (``*`` and ``_`` are left: emphasis can neither link, load nor break a table).
- ``md_prose(text)``: a protocol's description or reduction: ``md_text`` outside inline code spans, which are kept
  (their content is literal in markdown) when the backticks pair up; otherwise ``md_text`` of all of it.
- ``md_code(text)``: an inline code span holding ``text`` literally (a problem's ``path:line: message``), fenced with
  more backticks than ``text`` holds in a row.
- ``csv_text(text)``: a cell of ``evals.csv``: control characters as spaces (no terminal escape sequence reaches a
  ``cat`` of the file), and a leading ``=``, ``+``, ``-``, ``@`` behind a ``'`` (a spreadsheet never reads the cell
  as a formula: OWASP's CSV-injection advice).
"""

from __future__ import annotations

import re

__all__ = ["csv_text", "md_code", "md_prose", "md_text"]

_SPECIAL = re.compile(r"([\\|<>\[\]`])")
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]+")  # C0, DEL, C1 (a terminal's 8-bit CSI) and breaks
_LEADING = re.compile(r"^(\s*)([#\-+=])")


def _flat(text: str) -> str:
    return _CONTROL.sub(" ", str(text))


def md_text(text: str) -> str:
    """``text`` as literal markdown text, on one line.

    >>> md_text("a|b <img src=x> [x](javascript:y) `c`")
    'a\\\\|b \\\\<img src=x\\\\> \\\\[x\\\\](javascript:y) \\\\`c\\\\`'
    """
    return _LEADING.sub(r"\1\\\2", _SPECIAL.sub(r"\\\1", _flat(text)))


def md_prose(text: str) -> str:
    """``text`` with its paired inline code spans kept and everything else ``md_text``.

    >>> md_prose("on `dmc/cartpole_swingup` | <b>")
    'on `dmc/cartpole_swingup` \\\\| \\\\<b\\\\>'
    """
    parts = _flat(text).split("`")
    if len(parts) % 2 == 0:  # an odd number of backticks: no pairing to trust
        return md_text(text)
    kept = "`".join(part if i % 2 else _SPECIAL.sub(r"\\\1", part) for i, part in enumerate(parts))
    return _LEADING.sub(r"\1\\\2", kept)


def md_code(text: str) -> str:
    """``text`` as one inline code span, on one line, whatever backticks it holds.

    >>> md_code("a.json:3: bad"), md_code("x`y")
    ('`a.json:3: bad`', '`` x`y ``')
    """
    text = _flat(text)
    longest = max((len(run) for run in re.findall(r"`+", text)), default=0)
    if not longest:
        return f"`{text}`"
    fence = "`" * (longest + 1)
    return f"{fence} {text} {fence}"


_FORMULA = re.compile(r"^[=+\-@]")


def csv_text(text: str) -> str:
    """``text`` as an inert CSV cell, on one line.

    >>> csv_text("runs/\\x1b[2Jseed1"), csv_text("=HYPERLINK(1)"), csv_text("CPU: AMD EPYC")
    ('runs/ [2Jseed1', "'=HYPERLINK(1)", 'CPU: AMD EPYC')
    """
    flat = _flat(text)
    return "'" + flat if _FORMULA.match(flat) else flat
