"""``python -m resact_bench.leaderboard RUN_DIRS... --out FILE.md`` (same as ``resact-bench leaderboard``)."""

from resact_bench.leaderboard.cli import main

raise SystemExit(main())
