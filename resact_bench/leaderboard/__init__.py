"""The leaderboard: run directories to markdown tables in the ResAct paper's layouts, beside the paper's numbers.

Regenerate the repository's leaderboard with

    resact-bench leaderboard leaderboard/results --out leaderboard/README.md --full-layout

Modules, in the order data flows through them:

- ``runs``: find run directories, read config/provenance/summary and evals.jsonl (bad lines reported, not fatal).
- ``integrity``: check what each run directory claims (its path, its summary, its recorded task spec) before scoring.
- ``protocols``: runs below a ``protocol.json`` (a stated protocol, e.g. ``cpu-mini``), checked and reported apart.
- ``paper``: the paper's Tables 1-4 from ``leaderboard/paper/*.csv``.
- ``aggregate``: task facts (group, budgets, max score) as each run recorded them, the score at a budget, budget
  fallback, mean ± std over seeds.
- ``stats``: rliable aggregates (IQM, mean, optimality gap, probability of improvement) with bootstrap CIs.
- ``plots``: learning curves, rliable interval estimates and performance profiles, as PNG.
- ``layout``: the shared pieces of the document: options, agent labels and column order, the rendering context, table
  helpers, notes.
- ``tables``: the Table 1, Table 2/3 and Table 4 layouts.
- ``sections``: the rliable aggregates and learning-curve sections.
- ``escape``: strings from records into markdown, inert (``md_text``, ``md_prose``, ``md_code``).
- ``markdown``: ``render``, the whole document from those pieces (header, protocol and group sections, runs).
- ``cli``: ``main(argv)`` of ``resact-bench leaderboard``.
"""

from resact_bench.leaderboard.cli import main
from resact_bench.leaderboard.paper import PaperTables, load_paper
from resact_bench.leaderboard.runs import Problem, Run, load_runs, read_evals

__all__ = ["main", "load_runs", "read_evals", "load_paper", "PaperTables", "Problem", "Run"]
