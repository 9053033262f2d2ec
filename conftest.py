"""Doctest collection: skip backend modules whose optional simulator is not installed (pip extras)."""

import importlib.util

_OPTIONAL = {
    "resact_bench/envs/backends/highway.py": "highway_env",
    "resact_bench/envs/backends/metaworld.py": "metaworld",
    "resact_bench/envs/backends/pybullet.py": "pybullet",
}

collect_ignore = [path for path, module in _OPTIONAL.items() if importlib.util.find_spec(module) is None]
