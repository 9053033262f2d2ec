"""``resact-bench analyze mad|residuals|attention|tsne RUN_DIRS... --out DIR``: the paper's analyses as PNGs.

    resact-bench analyze mad runs/ --out analyses                    # MAD vs return from the records (Fig. 1a)
    resact-bench analyze residuals RUN_DIR [RUN_DIR...] --out analyses --episodes 5   # (Fig. 1b)
    resact-bench analyze attention RUN_DIR [RUN_DIR...] --out analyses --frames 6     # (Fig. 5)
    resact-bench analyze tsne RUN_DIR [RUN_DIR...] --out analyses --episodes 3 --seed 0  # (Fig. 2)

``mad`` reads evaluation records only; the others roll out each run's policy from its ``checkpoint.pt`` (on CPU,
progress on stderr), several runs side by side in one figure. Each writes its PNG and its numbers (JSON, CSV or NPZ)
into ``--out``. Exit status: 0 when written, 1 for input an analysis cannot use (one line on stderr), 2 for a usage
error.
"""

from __future__ import annotations

import argparse
import sys
from importlib import import_module
from pathlib import Path

from resact_bench.errors import ResactBenchError

__all__ = ["build_parser", "main"]


def _budgets(text: str) -> str | list[int]:
    if text in ("task", "all"):
        return text
    try:
        return [int(b) for b in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected task, all or environment steps like 100000,500000, got {text!r}")


def build_parser() -> argparse.ArgumentParser:
    examples = __doc__.split("\n\n")[1]
    parser = argparse.ArgumentParser(
        prog="resact-bench analyze",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="The ResAct paper's analyses of trained agents, each writing a PNG "
        "and the numbers behind it into --out.",
        epilog=f"Examples:\n{examples}",
    )
    commands = parser.add_subparsers(dest="analysis", required=True, metavar="{mad,residuals,attention,tsne}")

    def command(name: str, help: str, episodes: int | None) -> argparse.ArgumentParser:
        sub = commands.add_parser(name, help=help, description=help)
        sub.add_argument(
            "--out",
            type=Path,
            default=Path("analyses"),
            help=f"folder for {name}.png and its numbers (default: analyses)",
        )
        if name == "mad":
            return sub
        sub.add_argument(
            "run_dirs",
            nargs="+",
            type=Path,
            metavar="RUN_DIR",
            help="run directories holding config.json and checkpoint.pt (--checkpoint-every)",
        )
        if episodes is not None:
            sub.add_argument(
                "--episodes",
                type=int,
                default=episodes,
                help=f"episodes of the policy mean to roll out (default: {episodes}); each agent step "
                "renders a frame, about 0.02-0.2 s on a CPU",
            )
        sub.add_argument(
            "--seed",
            type=int,
            default=0,
            help="episode i is reset with seed + i"
            + (", and t-SNE's random_state" if name == "tsne" else "")
            + " (default: 0)",
        )
        sub.add_argument(
            "--agent-file",
            type=Path,
            default=None,
            help="the agent's .py file, imported (default: agents/<agent>.py for an agent of the roster; a run of "
            "another agent needs it)",
        )
        sub.add_argument(
            "--env",
            default=None,
            help="the task to roll out on (default: the run's registry task; a module:suite/task id, whose module is "
            "imported, is taken only from here)",
        )
        return sub

    mad = command("mad", "Mean Action Distance against return, per agent, task and budget (paper Fig. 1a)", None)
    mad.add_argument(
        "paths",
        nargs="+",
        type=Path,
        metavar="RUN_DIRS",
        help="run directories or folders above them, walked recursively",
    )
    mad.add_argument(
        "--budgets",
        type=_budgets,
        default="task",
        help="task (the task's budgets, default), all (every evaluation step), or env steps a,b,...",
    )
    mad.add_argument(
        "--normalise",
        choices=("task", "none"),
        default="task",
        help="task: min-max per task, the paper's (default; with one agent on every task, the records' values, and "
        "mad.json's problems says so); none: the records' values",
    )
    command("residuals", "distributions of actions a_t and residuals a_t - a_{t-1} (paper Fig. 1b)", 5)
    attention = command("attention", "spatial attention maps of the encoder's last conv layer (paper Fig. 5)", None)
    attention.add_argument("--frames", type=int, default=6, help="frames in the strip (default: 6)")
    attention.add_argument(
        "--panels",
        choices=("auto", "current", "odl"),
        default="auto",
        help="odl: o_t stack, o_{t-1} stack, difference (ODL agents only); current: the o_t map "
        "alone; auto: odl where the agent has ODL, else current (default)",
    )
    tsne = command("tsne", "t-SNE of the latents z_t coloured by action and residual (paper Fig. 2)", 3)
    tsne.add_argument(
        "--perplexity", type=float, default=30.0, help="t-SNE perplexity, at most (points - 1) / 3 (default: 30)"
    )
    tsne.add_argument(
        "--dim",
        type=int,
        default=None,
        help="colour by this action dimension (default: by the norm of the action and residual)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``resact-bench analyze``; ``argv`` excludes the program and subcommand names."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    options = {key: value for key, value in vars(args).items() if key not in ("analysis", "run_dirs", "paths")}
    try:
        analysis = getattr(import_module(f"resact_bench.analyze.{args.analysis}"), args.analysis)
        analysis(args.paths if args.analysis == "mad" else args.run_dirs, **options)
    except ResactBenchError as err:
        print(f"resact-bench analyze {args.analysis}: {err}", file=sys.stderr)
        return 1
    print(f"wrote {args.out / (args.analysis + '.png')} and its numbers", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
