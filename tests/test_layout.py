"""The package's layout rules (issue 29), checked from the source with `ast`: no import circle (function-local
imports included: a hidden circle still couples the modules), no private name imported across modules, no
module over MAX_LINES lines, the packages that show the pipeline (envs -> models -> training -> control ->
evaluation), and at the top level only the shared library modules and the command lines, each thin (the CLI only)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "dobnet_trl"
MAX_LINES = 600
TRAIN_CLI_MAX_LINES = 100
CLI_MAX_LINES = 200  # convert's argparse parser is the longest

# package -> modules it must hold (it may hold more)
PACKAGES = {
    "envs": {"auv", "disturbances", "gym_env", "perturb", "physics", "transforms"},
    "records": {"common", "ndbc", "turbulence", "user_record"},
    "models": {"networks", "plain_actor", "export"},
    "training": {"loop", "learner", "population", "update", "warm_start"},
    "control": {"classical", "controllers", "predictive", "trajopt", "policies"},
    "evaluation": {"evaluate", "compare", "replay", "plotting", "render", "reproduction", "runs"},
    "reproduce": {"common", "plan", "estimate", "launch", "finals", "evaluation", "report"},
}
# the command lines (`python -m dobnet_trl.<name>`, pyproject's [project.scripts]) and the library modules every
# stage shares: nothing else at the top level (no module left behind at, or re-exported from, an old path)
COMMANDS = {"train", "evaluate", "compare", "replay", "export", "convert", "plotting"}
SHARED = {"api", "checkpoints", "config", "files", "gym_registration", "schema"}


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


def test_pipeline_packages():
    for package, required in PACKAGES.items():
        folder = PACKAGE / package
        assert (folder / "__init__.py").is_file(), f"dobnet_trl/{package}/ is not a package"
        missing = {m for m in required if not (folder / f"{m}.py").is_file()}
        assert not missing, f"dobnet_trl/{package}/ lacks {sorted(missing)}"


def test_top_level_holds_only_commands_and_shared_modules():
    top = {p.stem for p in PACKAGE.glob("*.py")} - {"__init__"}
    assert top == COMMANDS | SHARED, f"unexpected top-level modules {sorted(top - COMMANDS - SHARED)}, " \
                                     f"missing {sorted(COMMANDS | SHARED - top)}"
    packages = {p.parent.name for p in PACKAGE.glob("*/__init__.py")}
    assert packages == set(PACKAGES), f"packages {sorted(packages)}, expected {sorted(PACKAGES)}"


def test_command_lines_are_thin():
    """A command-line module parses its options and calls into the packages: no class of its own, a few lines."""
    for name in sorted(COMMANDS):
        path = PACKAGE / f"{name}.py"
        tree = ast.parse(path.read_text(encoding="utf-8"))
        classes = [node.name for node in tree.body if isinstance(node, ast.ClassDef)]
        assert not classes, f"dobnet_trl/{name}.py defines {classes}: that belongs in a package"
        assert len(path.read_text(encoding="utf-8").splitlines()) <= CLI_MAX_LINES, f"dobnet_trl/{name}.py"
