"""``resact-bench leaderboard RUN_DIRS... --out FILE.md``: run directories to a markdown leaderboard with figures.

The repository's leaderboard is regenerated with

    resact-bench leaderboard leaderboard/results --out leaderboard/README.md --full-layout

(``--full-layout``: every table of the paper's layouts, empty ones too; without it, only what holds runs, as for a
folder of one's own runs: ``resact-bench leaderboard runs/quickstart --out runs/quickstart/leaderboard.md``).
(also ``python -m resact_bench leaderboard ...`` or ``python -m resact_bench.leaderboard ...``). It writes the
markdown, its PNG figures into ``figures/`` beside it, and ``evals.csv`` (every evaluation record as one long
table) beside it. Problems with the input (a malformed line of an evals.jsonl, a folder that is not a run
directory, a record that cannot be, a file that is not a regular file inside the input folder) go to stderr and into
the document; the rest is still aggregated (the input is read as untrusted: docs/run_records.md, "Trust"). Exit
status: 0 when the document was written, 1 when an input path does not exist or the paper tables cannot be read (or,
with ``--strict``, when any input problem was found), 2 for a usage error.
"""

from __future__ import annotations

import argparse
import re
import shlex
import sys
from pathlib import Path

__all__ = ["main", "build_parser"]

_FIGURE_PATTERNS = ("curves_*.png", "rliable_*.png")
_MAX_SEED = 2**31  # np.random.seed takes [0, 2**32); the leaderboard adds a small offset per agent to --seed


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="resact-bench leaderboard",
        description="Aggregate run directories into markdown tables in the ResAct paper's layouts, beside the paper's "
        "own numbers, with rliable statistics and PNG figures.",
        epilog="Example: resact-bench leaderboard leaderboard/results --out leaderboard/README.md --full-layout",
    )
    parser.add_argument(
        "run_dirs",
        nargs="+",
        metavar="RUN_DIRS",
        help="run directories (holding config.json) or folders above them, walked recursively",
    )
    parser.add_argument("--out", required=True, type=Path, metavar="FILE.md", help="markdown file to write")
    parser.add_argument(
        "--figures-dir",
        type=Path,
        default=None,
        help="where the PNGs go (default: figures/ beside --out); stale ones there are replaced",
    )
    parser.add_argument("--no-figures", action="store_true", help="write no PNGs (and link none)")
    parser.add_argument(
        "--csv", type=Path, default=None, help="long table of every evaluation record (default: evals.csv beside --out)"
    )
    parser.add_argument("--no-csv", action="store_true", help="write no CSV")
    parser.add_argument(
        "--reps",
        type=int,
        default=10_000,
        help="stratified-bootstrap replications for the rliable CIs (probability of improvement and "
        "performance profiles use at most 2000, learning-curve bands 1000; default: 10000)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the bootstrap (numpy's global random state, which rliable draws from; "
        "0 <= seed < 2**31; default: 0)",
    )
    parser.add_argument(
        "--paper-dir",
        type=Path,
        default=None,
        help="folder of the paper tables (scores.csv, averages.csv, driving.csv; default: "
        "leaderboard/paper of the source tree)",
    )
    parser.add_argument(
        "--full-layout",
        action="store_true",
        help="every group, table, task and budget of the paper's layouts, those without runs too (the committed "
        "leaderboard; default: only the sections, tables and rows that hold runs)",
    )
    parser.add_argument("--strict", action="store_true", help="exit 1 if any input problem was found")
    return parser


def _err(message: str) -> None:
    """One line on stderr; control characters (a file name or value from the input) shown escaped, never sent to
    the terminal."""
    message = re.sub(r"[\x00-\x1f\x7f-\x9f]", lambda m: m.group().encode("unicode_escape").decode(), message)
    print(f"resact-bench leaderboard: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``resact-bench leaderboard``; ``argv`` excludes the program and subcommand names."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    if args.reps < 0:
        build_parser().error(f"--reps must be >= 0, got {args.reps}")
    if not 0 <= args.seed < _MAX_SEED:
        build_parser().error(f"--seed must be in [0, 2**31), got {args.seed}")

    from resact_bench.leaderboard.integrity import check_runs
    from resact_bench.leaderboard.layout import count
    from resact_bench.leaderboard.markdown import Options, render
    from resact_bench.leaderboard.paper import load_paper
    from resact_bench.leaderboard.protocols import assign_protocols
    from resact_bench.leaderboard.runs import load_runs, write_evals_csv

    runs, problems = load_runs(args.run_dirs)
    runs = check_runs(runs, problems)
    runs, protocols = assign_protocols(runs, problems)
    for problem in problems:
        _err(str(problem))
    absent = [p for p in problems if p.message == "does not exist"]
    if absent:
        _err(f"no leaderboard written: {', '.join(str(p.path) for p in absent)} does not exist")
        return 1
    try:
        paper = load_paper(args.paper_dir)
    except FileNotFoundError as err:
        if args.paper_dir is not None:
            _err(str(err))
            return 1
        _err(f"{err}; writing the leaderboard without the paper's rows")
        paper = None

    out: Path = args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    figures = None if args.no_figures else (args.figures_dir or out.parent / "figures")
    if figures is not None and figures.is_dir():
        for pattern in _FIGURE_PATTERNS:  # figures of tasks or budgets that are gone must not linger
            for stale in figures.glob(pattern):
                stale.unlink()
    csv_path = None if args.no_csv else (args.csv or out.parent / "evals.csv")
    if csv_path is not None:
        write_evals_csv(runs, csv_path, relative_to=csv_path.parent)
    options = Options(
        reps=args.reps,
        seed=args.seed,
        figures_dir=figures,
        csv_path=csv_path,
        command="resact-bench leaderboard " + " ".join(shlex.quote(a) for a in argv),
        inputs=tuple(args.run_dirs),
        full_layout=args.full_layout,
    )
    text = render(runs, problems, paper, out, options, protocols)
    out.write_text(text, encoding="utf-8")
    n_figures = len(list(figures.glob("*.png"))) if figures is not None and figures.is_dir() else 0
    print(
        f"wrote {out} ({count(len(runs), 'run')}, {count(len(problems), 'input problem')}, "
        f"{count(n_figures, 'figure')}" + (f", {csv_path}" if csv_path else "") + ")"
    )
    return 1 if args.strict and problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
