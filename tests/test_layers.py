"""The package's folders are its layers, and imports only go down: a module imports from its own layer or a lower one.

``docs/design.md`` draws the same map. A new module takes the layer of its folder; a new top-level module must be
given one here (the test names it), so where it sits is a decision, not an accident. Imports inside functions count
too: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGE = REPO / "resact_bench"

# Lowest first. A key is a top-level module or a folder of resact_bench.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "atomic_files", "augment"),  # no resact_bench imports at all
    ("perf",),  # threads, hardware, the fast path
    ("envs",),  # the registry, wrappers, rendering, backends
    ("replay",),  # the buffer: knows nothing about agents or runs
    ("training",),  # the run around an agent's loop, its records
    ("agent_files",),  # what an agent file provides to the library
    ("leaderboard",),  # run records -> tables
    ("analyze", "experiments"),  # checkpoints -> figures; many runs at once
    ("cli", "__main__", "__init__"),  # the command line and the package's front door
)
LAYER = {key: rank for rank, keys in enumerate(LAYERS) for key in keys}

# What an agent file may import from the library (docs/design.md, "The package, layer by layer").
AGENT_SURFACE = {
    "resact_bench.perf.threads",
    "resact_bench.training.presets",
    "resact_bench.training.run",
    "resact_bench.augment",
}


def layer_key(module: str) -> str:
    """The LAYERS key of a dotted module under resact_bench: its first component below the package."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def resact_imports(path: Path, module: str) -> set[str]:
    """Every resact_bench module ``path`` imports, top level or inside functions (``from X import y``: X, or X.y
    where y is a submodule)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "resact_bench")
        elif (
            isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] == "resact_bench"
        ):
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                as_path = PACKAGE.parent / (sub.replace(".", "/") + ".py")
                as_pkg = PACKAGE.parent / sub.replace(".", "/") / "__init__.py"
                found.add(sub if as_path.is_file() or as_pkg.is_file() else node.module)
    found.discard(module)
    return found


def package_modules() -> dict[str, Path]:
    modules = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        modules[".".join(parts)] = path
    return modules


def test_every_module_has_a_layer():
    unplaced = sorted({layer_key(m) for m in package_modules()} - set(LAYER))
    assert not unplaced, f"give these a layer in tests/test_layers.py LAYERS (and docs/design.md): {unplaced}"


def test_no_module_imports_from_a_higher_layer():
    upward = []
    for module, path in package_modules().items():
        here = LAYER.get(layer_key(module))
        for imported in sorted(resact_imports(path, module)):
            there = LAYER.get(layer_key(imported))
            if here is not None and there is not None and there > here:
                upward.append(f"{module} (layer {here}) imports {imported} (layer {there})")
    assert not upward, "imports that climb a layer:\n" + "\n".join(upward)


def test_the_lowest_layer_imports_nothing_of_the_package():
    for module, path in package_modules().items():
        if LAYER.get(layer_key(module)) == 0:
            assert not resact_imports(path, module), (
                f"{module} is in the lowest layer; it imports {resact_imports(path, module)}"
            )


@pytest.mark.parametrize("agent", sorted(p.stem for p in (REPO / "agents").glob("*.py")))
def test_agents_import_only_the_documented_surface(agent):
    path = REPO / "agents" / f"{agent}.py"
    beyond = sorted(resact_imports(path, "") - AGENT_SURFACE)
    assert not beyond, f"agents/{agent}.py imports {beyond}, beyond the agent surface {sorted(AGENT_SURFACE)}"


def test_the_checker_sees_an_upward_import(tmp_path):
    """The walk finds imports inside functions and resolves ``from package import module``."""
    path = tmp_path / "m.py"
    path.write_text("def f():\n    from resact_bench.training import run\n    import resact_bench.cli\n")
    assert resact_imports(path, "resact_bench.envs.x") == {"resact_bench.training.run", "resact_bench.cli"}
