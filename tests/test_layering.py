"""The package layering, read from every module's imports (including imports inside functions).

``sgr`` (the policy library) and ``maniskill_tasks`` (the ManiSkill side: tasks, robot, cameras,
planner, wrappers) import nothing of each other, nor of ``demos`` or ``eval``; ``demos`` and
``eval`` join them (``eval`` may use ``demos``, not the reverse). No import cycle, counting imports
inside functions too (only ``TYPE_CHECKING`` blocks, which never run, are left out of that check),
and counting imports by name: ``importlib.import_module("a.b")`` imports ``a.b``, and a module that
imports by a computed name (a registry that discovers its package: ``sgr.policies``,
``sgr.nn.encoders``, ``maniskill_tasks``, ``demos.solutions``) counts as importing every module of
its package, and of every project package it names in a string.
"""

from __future__ import annotations

import ast
import re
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


def _imports(path: Path, top_level_only: bool, name: str | None = None, type_checking: bool = True) -> set[str]:
    """Project modules ``path`` (module ``name``) imports, absolute and relative: at module level
    (``if``/``try`` blocks included, ``TYPE_CHECKING`` blocks and function bodies not) or anywhere
    (``TYPE_CHECKING`` blocks included unless ``type_checking`` is False)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    me = name or _module_name(path)
    pkg = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    if top_level_only:
        defs = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)
        nodes = [n for stmt in tree.body if not isinstance(stmt, defs) for n in ast.walk(stmt)]
        nodes = [n for n in nodes if not _under_type_checking(tree, n)]
    else:
        nodes = [n for n in ast.walk(tree) if type_checking or not _under_type_checking(tree, n)]
    out = set()
    for n in nodes:
        if isinstance(n, ast.Call) and _is_import_module(n):
            arg = n.args[0] if n.args else None
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                out.add(arg.value)
            else:  # a computed name: everything the registry could find
                named = {c.value for c in ast.walk(tree) if isinstance(c, ast.Constant) and isinstance(c.value, str)}
                out |= {m for m in MODULES if _under(m, pkg) or any(_under(m, x) for x in named)}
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


def _is_import_module(call: ast.Call) -> bool:
    f = call.func
    return (isinstance(f, ast.Attribute) and f.attr == "import_module") or (
        isinstance(f, ast.Name) and f.id == "import_module"
    )


def _under(module: str, package: str) -> bool:
    """Whether ``module`` lies inside ``package`` (not the package itself)."""
    return bool(package) and module.startswith(package + ".")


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


def _import_graph(modules: dict[str, Path], top_level_only: bool) -> dict[str, set[str]]:
    """Module -> the project modules it imports (``from pkg import name`` counts as ``pkg`` when
    ``name`` is not a module); ``TYPE_CHECKING`` imports are left out."""
    graph = {}
    for name, path in modules.items():
        deps = set()
        for m in _imports(path, top_level_only=top_level_only, name=name, type_checking=False):
            while m and m not in modules:  # `from pkg import name` names a module or an attribute
                m = m.rpartition(".")[0]
            if m and m != name and not _under(name, m):  # a module's own packages are imported before it
                deps.add(m)
        graph[name] = deps
    return graph


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle ``[a, b, ..., a]`` of ``graph``, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph[n]):
            if state.get(d) == 1:
                return stack[stack.index(d) :] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


@pytest.mark.parametrize("top_level_only", [True, False], ids=["module-level", "with-function-level"])
def test_no_import_cycle(top_level_only):
    """Imports between project modules form no cycle, neither at module level nor counting the
    imports inside functions (an import moved into a function must not be what breaks a cycle)."""
    cycle = _find_cycle(_import_graph(MODULES, top_level_only))
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_the_cycle_check_sees_a_function_level_cycle(tmp_path):
    """A cycle closed only by an import inside a function is found by the full check, not by the
    module-level one (so the test above can fail)."""
    (tmp_path / "a.py").write_text("import sgr.b\n")
    (tmp_path / "b.py").write_text("def f():\n    from sgr import a\n")
    (tmp_path / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import sgr.a\n")
    mods = {"sgr.a": tmp_path / "a.py", "sgr.b": tmp_path / "b.py", "sgr.c": tmp_path / "c.py"}
    assert _find_cycle(_import_graph(mods, top_level_only=True)) is None
    assert _find_cycle(_import_graph(mods, top_level_only=False)) == ["sgr.a", "sgr.b", "sgr.a"]
    mods["sgr.b"].write_text("import sgr.c\n")  # a TYPE_CHECKING import closes no cycle
    assert _find_cycle(_import_graph(mods, top_level_only=False)) is None


def test_the_cycle_check_follows_imports_by_name(tmp_path):
    """``import_module("sgr.a")`` is an import of ``sgr.a``; a discovering ``import_module(name)`` in a
    package imports its whole package (so what a registry finds cannot import what imports the registry)."""
    (tmp_path / "a.py").write_text("import importlib\ndef f():\n    importlib.import_module('sgr.b')\n")
    (tmp_path / "b.py").write_text("import sgr.a\n")
    mods = {"sgr.a": tmp_path / "a.py", "sgr.b": tmp_path / "b.py"}
    assert _find_cycle(_import_graph(mods, top_level_only=False)) == ["sgr.a", "sgr.b", "sgr.a"]
    found = _imports(REPO / "sgr" / "policies" / "__init__.py", top_level_only=False)
    assert {"sgr.policies.sgrv2", "sgr.policies.peract.modeling_peract"} <= found


def test_the_checker_sees_a_violation(tmp_path):
    """The parser finds function-level and relative imports (so the tests above can fail)."""
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import eval.rollout\ndef f():\n    from maniskill_tasks import base\n    from .config import RunConfig\n"
    )
    found = _imports(probe, top_level_only=False, name="sgr.probe")
    assert {"maniskill_tasks", "sgr.config.RunConfig", "eval.rollout"} <= found
    assert _imports(probe, top_level_only=True, name="sgr.probe") == {"eval.rollout"}


def _task_camera_names() -> set[str]:
    """The task cameras' names as ``maniskill_tasks/base.py`` spells them (the keys of ``STATIC_CAMERAS``
    and ``WRIST_CAMERA``), read from its source."""
    tree = ast.parse((REPO / "maniskill_tasks" / "base.py").read_text())
    names = set()
    for stmt in tree.body:
        target = (
            stmt.target
            if isinstance(stmt, ast.AnnAssign)
            else (stmt.targets[0] if isinstance(stmt, ast.Assign) else None)
        )
        if isinstance(target, ast.Name) and target.id == "STATIC_CAMERAS":
            names |= {k.value for k in stmt.value.keys}
        if isinstance(target, ast.Name) and target.id == "WRIST_CAMERA":
            names.add(stmt.value.value)
    return names


def test_the_camera_names_are_defined_once():
    """No module but ``maniskill_tasks/base.py`` spells a task camera's name: ``demos`` and ``eval`` import
    them, ``sgr`` takes them from the data or its configuration."""
    names = _task_camera_names()
    assert names == {"front", "left_shoulder", "right_shoulder", "hand_camera"}
    found = []
    for mod, path in sorted(MODULES.items()):
        if mod == "maniskill_tasks.base":
            continue
        for n in ast.walk(ast.parse(path.read_text())):
            if isinstance(n, ast.Constant) and n.value in names:
                found.append(f"{path.relative_to(REPO)}:{n.lineno} {n.value!r}")
    assert not found, f"camera names spelled outside maniskill_tasks/base.py: {found}"


FLOORS = (
    ("sgr.utils", ()),
    ("sgr.nn", ("sgr.utils",)),
    ("sgr.config", ("sgr.utils", "sgr.nn")),
    ("sgr.data", ("sgr.utils", "sgr.nn", "sgr.config")),
    ("sgr.policies", ("sgr.utils", "sgr.nn", "sgr.config", "sgr.data")),
)
"""The floors inside ``sgr``, lowest first, each with the floors it may import (itself too): helpers,
networks, the run configuration, data, policies; the commands (``sgr.train``, ``sgr.checkpoint``,
``sgr.bench`` ...) and the package facade above them all. A floor that needs what a higher one
supplies asks through :mod:`sgr.utils.providers` (the configuration's policy classes)."""


def _floor(module: str) -> str | None:
    return next((f for f, _ in FLOORS if module == f or _under(module, f)), None)


@pytest.mark.parametrize("floor", [f for f, _ in FLOORS])
def test_every_arrow_inside_sgr_points_down(floor):
    """No module of a floor imports one of a higher floor, at module level, in a function or for type
    checking only: ``sgr/nn`` nothing above it, ``sgr/data`` no policy."""
    allowed = dict(FLOORS)[floor] + (floor,)
    bad = {}
    for name, path in MODULES.items():
        if _floor(name) != floor:
            continue
        up = sorted(m for m in _imports(path, top_level_only=False, name=name) if m.startswith("sgr"))
        up = [m for m in up if _floor(m) not in allowed and m != "sgr"]
        if up:
            bad[str(path.relative_to(REPO))] = up
    assert not bad, f"{floor} may import only {allowed}: {bad}"


def test_no_shared_module_branches_on_a_methods_name():
    """A method's differences live in its folder: the configuration, networks and data say nothing of
    a method by name (``method ==``)."""
    found = [
        f"{p.relative_to(REPO)}:{i}"
        for p in [
            REPO / "sgr" / "config.py",
            *(REPO / "sgr" / "nn").rglob("*.py"),
            *(REPO / "sgr" / "data").rglob("*.py"),
        ]
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if "method ==" in line
    ]
    assert not found, found


def test_a_model_is_built_from_its_own_config_and_the_shared_inputs():
    """No policy's model or builder reads the run configuration: each is ``build(conf, inputs)``, its
    own ``model.policy`` and :class:`sgr.config.PolicyInputs` (``RunConfig`` and ``.cfg`` appear only in
    the registry, which records the run on the built policy)."""
    found = [
        f"{p.relative_to(REPO)}:{i}: {line.strip()}"
        for p in sorted((REPO / "sgr" / "policies").glob("*/*.py")) + [REPO / "sgr" / "policies" / "base.py"]
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if re.search(
            r"\.cfg\.|\bcfg\.(model|data|train|augment)\b" if p.name == "base.py" else r"\bRunConfig\b|\bcfg\b", line
        )
    ]  # base.py declares the recorded run's type (``cfg: RunConfig | None``) and reads nothing of it
    assert not found, found


def _facades() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (REPO / pkg).rglob("__init__.py"))


@pytest.mark.parametrize("path", _facades(), ids=lambda p: str(p.relative_to(REPO).parent))
def test_a_package_facade_exports_no_private_name(path):
    """A package's ``__init__`` neither lists a ``_name`` in ``__all__`` nor re-exports one from its
    modules: tests and callers import a private name from the module that defines it."""
    tree = ast.parse(path.read_text())
    exported = [
        e.value
        for node in ast.walk(tree)
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets)
        for e in getattr(node.value, "elts", [])
        if isinstance(e, ast.Constant)
    ]
    imported = [
        a.asname or a.name
        for node in tree.body
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PACKAGES
        for a in node.names
        if a.name.startswith("_")
    ]
    private = sorted({n for n in exported if n.startswith("_")} | {n for n in imported if n.startswith("_")})
    assert not private, f"{path.relative_to(REPO)} exports private names {private}"
