"""Print each cpu-mini pair's figures quoted in this folder's README that the leaderboard does not compute.

Per agent, each over seeds and then run by run (seed order): the return at the budget (mean ± sample std, ddof 1, as the
leaderboard's tables) and the mean of each run's evaluations at 15K-50K environment steps (after learning starts); per
pair, the exact Mann-Whitney test
and Welch's t-test of +ResAct against its baseline on the returns at the budget (``scipy.stats``). The leaderboard's
IQMs and probabilities of improvement are in ``leaderboard/README.md``.

    python leaderboard/results/cpu-mini/pairs.py
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from scipy import stats

from resact_bench.leaderboard.runs import load_runs

HERE = Path(__file__).resolve().parent
BUDGET = json.loads((HERE / "protocol.json").read_text())["budget"]
CURVE_FROM = 15_000  # the first evaluation after 5K environment steps of learning (learning starts at 10K)


def main() -> None:
    runs, problems = load_runs([HERE])
    if problems:
        raise SystemExit("pairs.py: " + "; ".join(f"{p.path}: {p.message}" for p in problems))
    final, curve = {}, {}
    for run in sorted(runs, key=lambda r: (r.agent, r.seed)):
        at_budget = run.at_budget(BUDGET)
        if not run.finished or at_budget is None or at_budget.env_steps != BUDGET:
            continue
        final.setdefault(run.agent, []).append(at_budget.return_mean)
        late = [e.return_mean for e in run.evals if CURVE_FROM <= e.env_steps <= BUDGET]
        curve.setdefault(run.agent, []).append(statistics.mean(late))
    for base in sorted(a for a in final if not a.endswith("_resact")):
        twin = f"{base}_resact"
        for agent in (base, twin):
            if agent in final:
                finals, curves = (", ".join(f"{v:.1f}" for v in d[agent]) for d in (final, curve))
                print(
                    f"{agent}: {len(final[agent])} runs; at {BUDGET:,}: {statistics.mean(final[agent]):.1f} ± "
                    f"{statistics.stdev(final[agent]):.1f} ({finals}); evaluations at {CURVE_FROM:,}-{BUDGET:,}: "
                    f"{statistics.mean(curve[agent]):.1f} ({curves})"
                )
        if twin not in final:
            continue
        x, y = final[twin], final[base]
        one = stats.mannwhitneyu(x, y, alternative="greater", method="exact")
        two = stats.mannwhitneyu(x, y, alternative="two-sided", method="exact")
        welch = stats.ttest_ind(x, y, equal_var=False)
        print(
            f"  {twin} vs {base}: Mann-Whitney U = {one.statistic:.0f}, p = {one.pvalue:.2f} one-sided, "
            f"{two.pvalue:.2f} two-sided; Welch t = {welch.statistic:.2f} ({welch.df:.1f} df), "
            f"p = {welch.pvalue:.3f} two-sided"
        )


if __name__ == "__main__":
    main()
