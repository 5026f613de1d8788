"""The package layering, read from every module's imports (including imports inside functions).

``sgr`` (the policy library) and ``maniskill_tasks`` (the ManiSkill side: tasks, robot, cameras,
planner, wrappers) import nothing of each other, nor of ``demos`` or ``eval``; ``demos`` and
``eval`` join them (``eval`` may use ``demos``, not the reverse). No module-level import cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("sgr", "maniskill_tasks", "demos", "eval")
ALLOWED = {
    "sgr": set(),
    "maniskill_tasks": set(),
    "demos": {"sgr", "maniskill_tasks"},
    "eval": {"sgr", "maniskill_tasks", "demos"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, top_level_only: bool, name: str | None = None) -> set[str]:
    """Project modules ``path`` (module ``name``) imports, absolute and relative: at module level
    (``if``/``try`` blocks included, ``TYPE_CHECKING`` blocks and function bodies not) or anywhere."""
    tree = ast.parse(path.read_text(), filename=str(path))
    me = name or _module_name(path)
    pkg = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    if top_level_only:
        defs = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)
        nodes = [n for stmt in tree.body if not isinstance(stmt, defs) for n in ast.walk(stmt)]
        nodes = [n for n in nodes if not _under_type_checking(tree, n)]
    else:
        nodes = list(ast.walk(tree))
    out = set()
    for n in nodes:
        if isinstance(n, ast.Import):
            out |= {a.name for a in n.names}
        elif isinstance(n, ast.ImportFrom):
            base = n.module or ""
            if n.level:
                anchor = pkg.split(".")[: len(pkg.split(".")) - (n.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            out.add(base)
            out |= {f"{base}.{a.name}" for a in n.names}
    return {m for m in out if m.split(".")[0] in PACKAGES}


def _under_type_checking(tree: ast.Module, node: ast.AST) -> bool:
    for stmt in tree.body:
        if isinstance(stmt, ast.If) and "TYPE_CHECKING" in ast.unparse(stmt.test):
            if any(n is node for n in ast.walk(stmt)):
                return True
    return False


def _project_modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for p in (REPO / pkg).rglob("*.py"):
            mods[_module_name(p)] = p
    return mods


MODULES = _project_modules()


@pytest.mark.parametrize("name", sorted(MODULES))
def test_imports_follow_the_layering(name):
    path = MODULES[name]
    top = name.split(".")[0]
    bad = sorted(m for m in _imports(path, top_level_only=False) if m.split(".")[0] not in ALLOWED[top] | {top})
    assert not bad, f"{path.relative_to(REPO)} imports {bad}; {top} may import only {sorted(ALLOWED[top])}"


def test_no_module_level_import_cycle():
    """Module-level imports between project modules form no cycle (imports inside functions may break one
    on purpose; none should be needed)."""
    graph = {}
    for name, path in MODULES.items():
        deps = set()
        for m in _imports(path, top_level_only=True):
            while m and m not in MODULES:  # `from pkg import name` names a module or an attribute
                m = m.rpartition(".")[0]
            if m and m != name:
                deps.add(m)
        graph[name] = deps
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph[n]):
            if state.get(d) == 1:
                cycle = stack[stack.index(d) :] + [d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)


def test_the_checker_sees_a_violation(tmp_path):
    """The parser finds function-level and relative imports (so the tests above can fail)."""
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import eval.rollout\ndef f():\n    from maniskill_tasks import base\n    from .config import RunConfig\n"
    )
    found = _imports(probe, top_level_only=False, name="sgr.probe")
    assert {"maniskill_tasks", "sgr.config.RunConfig", "eval.rollout"} <= found
    assert _imports(probe, top_level_only=True, name="sgr.probe") == {"eval.rollout"}
