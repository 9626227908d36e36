"""The package's structure, as a newcomer reads it: no import cycle between modules, and
imports that only go down the layers of the README's "What is where" tree (``LAYERS``: data
flow from foundations and readers to the commands at the top). A new module of riskcvar must
take its place in ``LAYERS``; no script loads another through ``sys.path``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "riskcvar"

#: riskcvar's top-level modules and subpackages, bottom layer first: a module imports only from
#: lower layers (and within its own unit).
LAYERS = (
    ("grid", "frames", "lidar", "channels", "config", "risk", "plots", "errors"),
    ("io", "metrics", "alpha", "losses", "shipped"),
    ("checks", "cli", "sim", "mapping", "evaluate", "judge", "calibrate", "fallback", "toy"),
    ("cost", "models"),
    ("data", "unfamiliar"),
    ("training",),
    ("conf_schemas",),
    ("deploy", "job"),
    ("plan", "studies"),
    ("report",),
    ("commands",),
)
LAYER = {unit: i for i, units in enumerate(LAYERS) for unit in units}


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> set[str]:
    """The riskcvar modules ``path`` imports, at any depth of its code (lazy imports too),
    ``from riskcvar import x`` read as ``riskcvar.x``."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("riskcvar")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "riskcvar":
                out |= {f"riskcvar.{a.name}" for a in node.names}
            elif node.module.startswith("riskcvar."):
                out.add(node.module)
    return out


def graph() -> dict[str, set[str]]:
    modules = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    edges = {}
    for name, path in modules.items():
        # a package import names its __init__; a name imported from a module is that module
        edges[name] = {m for m in imports(path) if m in modules and m != name}
    return edges


def unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "riskcvar"


def test_no_import_cycle_between_modules():
    edges, state, cycles = graph(), {}, []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = "open"
        for nxt in sorted(edges[node]):
            if state.get(nxt) == "open":
                cycles.append(" -> ".join([*stack[stack.index(nxt) :], nxt]))
            elif nxt not in state:
                visit(nxt, [*stack, nxt])
        state[node] = "done"

    for node in sorted(edges):
        if node not in state:
            visit(node, [node])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_every_unit_has_a_layer():
    units = {unit(m) for m in graph()} - {"riskcvar"}
    assert not units - set(LAYER), f"place these in LAYERS: {sorted(units - set(LAYER))}"


def test_imports_only_go_down_the_layers():
    upward = []
    for module, targets in graph().items():
        here = unit(module)
        if here == "riskcvar":  # the package's own __init__
            continue
        for target in targets:
            there = unit(target)
            if there != here and there != "riskcvar" and LAYER[there] >= LAYER[here]:
                upward.append(f"{module} -> {target}")
    assert not upward, "imports at or above their own layer:\n" + "\n".join(sorted(upward))


@pytest.mark.parametrize("folder", ["riskcvar", "experiments", "benchmarks", "tests"])
def test_no_script_loads_another_through_sys_path(folder):
    here = Path(__file__).resolve()
    hits = [
        f"{p.relative_to(REPO)}:{i}"
        for p in (REPO / folder).rglob("*.py")
        if p.resolve() != here
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if "sys.path" in line
    ]
    assert not hits, hits
