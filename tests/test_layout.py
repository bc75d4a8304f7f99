"""The package's layout rules (issue 29), checked from the source with `ast`: no import circle (function-local
imports included: a hidden circle still couples the modules), no private name imported across modules, no
module over MAX_LINES lines, and dobnet_trl/train.py the CLI only."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "dobnet_trl"
MAX_LINES = 600
TRAIN_CLI_MAX_LINES = 100


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, list[str], int]]:
    """(imported package module, the names taken from it, line) for every import in the file, at any depth."""
    is_package = path.name == "__init__.py"
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names if a.name in modules]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            if source not in modules:
                continue
            names = [a.name for a in node.names]
            # `from pkg import module`: an import of that module, not of a name in pkg
            submodules = [n for n in names if f"{source}.{n}" in modules]
            out += [(f"{source}.{n}", [], node.lineno) for n in submodules]
            rest = [n for n in names if n not in submodules]
            if rest:
                out.append((source, rest, node.lineno))
    return out


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: {target for target, _, _ in _imports(name, path, modules) if target != name}
            for name, path in modules.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of the graph, or None (depth-first search; a package __init__ importing its own
    submodules is an edge like any other)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_checker_finds_a_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_import_circle():
    cycle = _cycle(_graph())
    assert cycle is None, f"import circle: {' -> '.join(cycle)}"


def test_no_private_name_imported_across_modules():
    modules = _modules()
    found = [f"{path.relative_to(PACKAGE.parent)}:{line}: from {source} import {n}"
             for name, path in modules.items() for source, names, line in _imports(name, path, modules)
             for n in names if n.startswith("_") and not n.startswith("__") and source != name]
    assert not found, "private names imported across modules:\n" + "\n".join(found)


def test_module_sizes():
    sizes = {name: len(path.read_text(encoding="utf-8").splitlines()) for name, path in _modules().items()}
    assert not {n: s for n, s in sizes.items() if s > MAX_LINES}, f"modules over {MAX_LINES} lines"
    assert sizes["dobnet_trl.train"] <= TRAIN_CLI_MAX_LINES
