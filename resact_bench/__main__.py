"""``python -m resact_bench``: the same as the ``resact-bench`` command."""

import sys

from resact_bench.cli import main

sys.exit(main())
