"""The import graph of ``cpa_gym`` and ``cpa_gym_agents`` (the repository's ``agents/``):
no circles, and each room of the agents package imports only from rooms below it.

The graph is read from the source (every ``import``, at module top or inside a function:
an import inside a function is still a dependency), so the test needs nothing installed."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"cpa_gym": ROOT / "cpa_gym", "cpa_gym_agents": ROOT / "agents"}

#: The rooms of the agents package, bottom first: a module may import from its own room and
#: from the rooms before it. The root's own modules (task ids, provenance, task helpers, run
#: directories, command-line helpers) are the foundation; the package's front
#: (``__init__``: the public names; ``__main__``: the command dispatcher) sits on top.
ROOMS = ("", "policies", "rollouts", "ceilings", "evaluation", "training", "selection", "scaleout")
FRONT = ("cpa_gym_agents", "cpa_gym_agents.__main__")
MAX_MODULE_LINES = 500
GENERATED = {"cpa_gym.model._kernel", "cpa_gym.model._kernel_lanes", "cpa_gym.model._kernel_casadi"}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg, folder in PACKAGES.items():
        for f in folder.rglob("*.py"):
            parts = f.relative_to(folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join((pkg, *parts))] = f
    return mods


def _is_package(name: str, mods: dict[str, Path]) -> bool:
    return name in mods and mods[name].name == "__init__.py"


def _edges(name: str, path: Path, mods: dict[str, Path]) -> set[str]:
    """The modules of both packages that module ``name`` imports."""
    here = name if _is_package(name, mods) else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = here.split(".")
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names
            ]
        else:
            continue
        for t in targets:
            t = t.replace("agents.", "cpa_gym_agents.", 1) if t.startswith("agents.") else t
            while t and t not in mods:  # `import a.b.c` depends on the nearest module
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    return {n: _edges(n, p, mods) for n, p in mods.items()}, mods


def _room(name: str) -> int:
    if name in FRONT:
        return len(ROOMS)
    parts = name.split(".")
    sub = parts[1] if len(parts) > 1 and parts[1] in ROOMS else ""
    return ROOMS.index(sub)


def test_the_rooms_are_the_agents_subpackages(graph):
    _, mods = graph
    subs = {
        n.split(".")[1]
        for n in mods
        if n.startswith("cpa_gym_agents.") and _is_package(".".join(n.split(".")[:2]), mods)
    }
    assert subs == set(ROOMS) - {""}


def test_no_import_circles(graph):
    g, _ = graph
    # Tarjan's strongly connected components: any component of more than one module is a circle.
    index, low, stack, on, circles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    assert not circles, f"import circles: {circles}"


def test_rooms_import_only_from_rooms_below(graph):
    g, _ = graph
    upward = [
        f"{a} -> {b}"
        for a, bs in sorted(g.items())
        if a.startswith("cpa_gym_agents")
        for b in sorted(bs)
        if b.startswith("cpa_gym_agents") and _room(b) > _room(a)
    ]
    assert not upward, "imports from a room above:\n" + "\n".join(upward)


def test_cpa_gym_never_imports_the_agents(graph):
    g, _ = graph
    bad = [
        f"{a} -> {b}"
        for a, bs in g.items()
        if a.startswith("cpa_gym.")
        for b in bs
        if b.startswith("cpa_gym_agents")
    ]
    assert not bad, bad


def test_the_walk_sees_a_planted_circle(tmp_path):
    pkg = tmp_path / "cpa_gym"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .b import g\n")
    (pkg / "b.py").write_text("from . import a\n")
    mods = {"cpa_gym": pkg / "__init__.py", "cpa_gym.a": pkg / "a.py", "cpa_gym.b": pkg / "b.py"}
    assert _edges("cpa_gym.a", pkg / "a.py", mods) == {"cpa_gym.b"}
    assert _edges("cpa_gym.b", pkg / "b.py", mods) == {"cpa_gym.a"}


def test_no_module_is_longer_than_500_lines(graph):
    _, mods = graph
    long = [
        f"{n} ({len(p.read_text().splitlines())} lines)"
        for n, p in sorted(mods.items())
        if n not in GENERATED and len(p.read_text().splitlines()) > MAX_MODULE_LINES
    ]
    assert not long, "modules over 500 lines:\n" + "\n".join(long)
