"""The package's shape: no import cycle, dependencies pointing one way, no test importing another.

Imports inside functions count: an import that runs late is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
TESTS = Path(__file__).resolve().parent
PACKAGE = "placecell"


def _modules() -> dict[str, tuple[Path, bool]]:
    mods = {}
    for path in (SRC / PACKAGE).rglob("*.py"):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        mods[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return mods


def _owner(name: str, mods: dict) -> str | None:
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    """Module → the placecell modules it imports (anywhere in the file)."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, (path, is_pkg) in mods.items():
        here = mod if is_pkg else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = here.split(".")[: len(here.split(".")) - node.level + 1]
                    base = ".".join([*up, *([base] if base else [])])
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names
                ]
            for t in targets:
                if t.split(".")[0] == PACKAGE:
                    owner = _owner(t, mods)
                    if owner and owner != mod:
                        graph[mod].add(owner)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle as a path ``[a, b, ..., a]``, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def stage_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The same graph between the top-level stages
    (``placecell.data``, ``placecell.training``, …)."""

    def stage(m: str) -> str:
        return ".".join(m.split(".")[:2])

    out: dict[str, set[str]] = {}
    for mod, deps in graph.items():
        for dep in deps:
            if stage(dep) not in (stage(mod), PACKAGE):
                out.setdefault(stage(mod), set()).add(stage(dep))
    return out


def test_the_finder_sees_a_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_graph_sees_imports_inside_functions() -> None:
    graph = import_graph()
    # pipeline imports the training loop at module level; the CLI imports commands' code in bodies
    assert "placecell.training.loop" in graph["placecell.pipeline"]
    assert "placecell.pipeline" in graph["placecell.cli.demo"]


def test_no_import_cycle_between_modules() -> None:
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " → ".join(cycle or [])


def test_stages_depend_one_way() -> None:
    cycle = find_cycle(stage_graph(import_graph()))
    assert cycle is None, "stages import each other: " + " → ".join(cycle or [])


def test_config_imports_only_the_errors() -> None:
    graph = import_graph()
    deps = {d for m, ds in graph.items() if m.startswith("placecell.config") for d in ds}
    outside = {d for d in deps if not d.startswith(("placecell.config", "placecell.errors"))}
    assert not outside, f"placecell.config imports {sorted(outside)}"


def test_every_name_imported_from_placecell_exists() -> None:
    """Imports inside functions run late (the CLI defers them for a quick --help): check them all
    now, so a moved name fails here rather than in a user's command."""
    import importlib

    missing = []
    for path in [
        *(SRC / PACKAGE).rglob("*.py"),
        *TESTS.glob("*.py"),
        *(TESTS.parent / "bench").rglob("*.py"),
    ]:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not (isinstance(node, ast.ImportFrom) and (node.module or "").startswith(PACKAGE)):
                continue
            module = importlib.import_module(node.module)
            for alias in node.names:
                name = alias.name
                if not hasattr(module, name):
                    try:
                        importlib.import_module(f"{node.module}.{name}")
                    except ImportError:
                        missing.append(f"{path.name}:{node.lineno} {node.module}.{name}")
    assert not missing, missing


def test_no_test_module_imports_another() -> None:
    tests = {p.stem for p in TESTS.glob("test_*.py")}
    offenders = []
    for path in TESTS.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module.split(".")[-1]]
            elif isinstance(node, ast.Import):
                names = [a.name.split(".")[-1] for a in node.names]
            offenders += [f"{path.name} imports {n}" for n in names if n in tests]
    assert not offenders, offenders
