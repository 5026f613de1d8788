"""The documentation stays true: every command it shows is real, every link resolves.

Fast and static: no simulator, no subprocess. For every line of a ```bash block in README.md
and docs/**/*.md that runs ``python -m MODULE`` (or ``torchrun ... -m MODULE``), the module
must exist and every ``--flag`` on the line must be one its parser defines, read with ``ast``
from the source files that build that parser (``PARSER_SOURCES``, ``GENERATED_FLAGS``). Also:
the README stays a guide (at most ``README_MAX_LINES`` lines), LICENSE and CITATION.cff exist,
and every relative link (and its ``#anchor``) in the docs points at something that exists.
"""

from __future__ import annotations

import ast
import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PACKAGES = ("sgr", "demos", "eval", "maniskill_tasks")
DOCS = sorted([README, *(ROOT / "docs").rglob("*.md")])
#: Every page whose links are checked: the docs and the packages' own READMEs.
LINKED = sorted({*DOCS, *(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("README.md"))})
README_MAX_LINES = 300
#: Modules not of this project that the docs may run with ``python -m``.
EXTERNAL = ("pytest",)

#: Where a command's parser lives when it is not (only) the module's own file. Paths are relative
#: to the repository root; ``tyro:`` marks a tyro dataclass (a field ``traj_path`` is ``--traj-path``)
#: and ``mani_skill:`` a path inside the installed ManiSkill package.
PARSER_SOURCES: dict[str, tuple[str, ...]] = {
    "sgr.train": ("sgr/train.py", "sgr/train_args.py"),
    "eval.protocol": ("eval/protocol/cli.py",),
    "eval.curve": ("eval/curve/cli.py",),
    # ManiSkill's replay tool, with this project's tasks registered first
    "demos.replay": ("demos/replay.py", "tyro:mani_skill:trajectory/replay_trajectory.py"),
}

#: Flags a parser builds from a list of names rather than spelling them: module -> (file, constant).
GENERATED_FLAGS: dict[str, tuple[str, str]] = {
    "eval.protocol": ("eval/protocol/presets.py", "PRESET_OVERRIDES"),
}

COMMAND = re.compile(r"(?:^|[\s;&|(])(?:\S*/)?(?:python3?|torchrun)\b[^#]*?\s-m\s+([A-Za-z_][\w.]*)(.*)")
FLAG = re.compile(r"(?<![\w-])(--[A-Za-z][\w-]*)")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _bash_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of every line inside a ```bash block, continuation lines joined."""
    out, in_bash, pending, start = [], False, "", 0
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if line.startswith("```"):
            in_bash = not in_bash and line.strip() in ("```bash", "```sh", "```shell")
            continue
        if not in_bash:
            continue
        if not pending:
            start = i
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        out.append((start, pending + line))
        pending = ""
    return out


def _commands() -> list[tuple[str, str, str]]:
    """(where, module, the rest of the line without its comment) of every documented command."""
    found = []
    for path in DOCS:
        for n, line in _bash_lines(path):
            code = re.sub(r"\s#.*$", "", line)
            m = COMMAND.search(code)
            if m:
                found.append((f"{path.relative_to(ROOT)}:{n}", m.group(1), m.group(2)))
    return found


def _module_file(module: str) -> Path | None:
    """This project's module file, found without importing its package (which would load ManiSkill)."""
    base = ROOT / module.replace(".", "/")
    for p in (base.with_suffix(".py"), base / "__main__.py"):
        if p.is_file():
            return p
    return None


def _source(entry: str) -> str:
    if entry.startswith("mani_skill:"):
        spec = importlib.util.find_spec("mani_skill")  # top level: finds, does not import
        assert spec is not None and spec.origin, "mani_skill is not installed"
        return (Path(spec.origin).parent / entry.split(":", 1)[1]).read_text()
    return (ROOT / entry).read_text()


def _argparse_flags(tree: ast.AST) -> set[str]:
    """The ``--flags`` of every ``add_argument`` call (``--no-x`` too for a BooleanOptionalAction) and
    of every ``add_train_options`` call."""
    flags = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_argument":
            names = {a.value for a in node.args if isinstance(a, ast.Constant) and str(a.value).startswith("--")}
            boolean = any(
                k.arg == "action" and getattr(k.value, "attr", None) == "BooleanOptionalAction" for k in node.keywords
            )
            flags |= names | ({f"--no-{n[2:]}" for n in names} if boolean else set())
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "add_train_options":
            # sgr.train_args.add_train_options(ap, "encoder", ...): the trainer's flags, declared once
            flags |= {f"--{a.value}" for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)}
    return flags


def _tyro_flags(tree: ast.AST) -> set[str]:
    """A tyro command's flags: its dataclass fields, ``traj_path`` as ``--traj-path``."""
    fields = {
        item.target.id
        for node in ast.walk(tree)
        if isinstance(node, ast.ClassDef)
        for item in node.body
        if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)
    }
    return {f"--{f.replace('_', '-')}" for f in fields}


def _known_flags(module: str) -> set[str]:
    """Every flag the module's parser defines, read from the sources it is built from."""
    flags = set()
    for entry in PARSER_SOURCES.get(module, (str(_module_file(module).relative_to(ROOT)),)):
        tyro = entry.startswith("tyro:")
        tree = ast.parse(_source(entry.removeprefix("tyro:")))
        flags |= _tyro_flags(tree) if tyro else _argparse_flags(tree)
    if module in GENERATED_FLAGS:
        file, const = GENERATED_FLAGS[module]
        tree = ast.parse((ROOT / file).read_text())
        names = next(
            ast.literal_eval(node.value)
            for node in ast.walk(tree)
            if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == const for t in node.targets)
        )
        flags |= {f"--{n.replace('_', '-')}" for n in names}
    return flags


COMMANDS = _commands()


def test_the_docs_show_commands():
    modules = {m for _, m, _ in COMMANDS}
    assert {"demos.generate", "demos.build_dataset", "sgr.train", "eval.protocol"} <= modules, modules


@pytest.mark.parametrize("where,module,rest", COMMANDS, ids=[f"{w} {m}" for w, m, _ in COMMANDS])
def test_documented_command_is_real(where, module, rest):
    top = module.split(".")[0]
    if top not in PACKAGES:  # a tool the docs run (pytest): it must be installed; its flags are its own
        assert top in EXTERNAL and importlib.util.find_spec(top) is not None, f"{where}: no module {module}"
        return
    assert _module_file(module) is not None, f"{where}: no module {module}"
    # find_spec imports the parent package; maniskill_tasks' registers every task with ManiSkill
    # (SAPIEN and all), so there only the package itself is looked up, beside the file check above
    spec = importlib.util.find_spec(top if top == "maniskill_tasks" else module)
    assert spec is not None and spec.origin, f"{where}: {module} does not import"
    known = _known_flags(module)
    for flag in FLAG.findall(rest):
        assert flag in known, f"{where}: {module} has no {flag} (its parser: {sorted(known)})"


def test_readme_is_a_guide():
    n = len(README.read_text().splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines; move detail to docs/ (at most {README_MAX_LINES})"


def test_license_and_citation_exist():
    license_text = (ROOT / "LICENSE").read_text()
    assert "MIT License" in license_text and "Copyright (c) 2026 The SGR-ManiSkill authors" in license_text
    cff = (ROOT / "CITATION.cff").read_text()
    version = re.search(r'^version = "([^"]+)"', (ROOT / "pyproject.toml").read_text(), re.M).group(1)
    assert "cff-version: 1.2.0" in cff and "references:" in cff
    assert re.search(rf"^version: {re.escape(version)}$", cff, re.M), f"CITATION.cff's version is not {version}"


def _anchors(path: Path) -> set[str]:
    """The anchors GitHub gives a page's headings: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.S | re.M)
    seen: dict[str, int] = {}
    out = set()
    for heading in re.findall(r"^#{1,6} +(.+?) *$", text, re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


@pytest.mark.parametrize("path", LINKED, ids=[str(p.relative_to(ROOT)) for p in LINKED])
def test_relative_links_resolve(path):
    text = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.S | re.M)  # links inside code are not links
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        dest = (path.parent / file) if file else path
        assert dest.exists(), f"{path.relative_to(ROOT)}: link to missing {target}"
        if anchor and dest.suffix == ".md":
            assert anchor in _anchors(dest), f"{path.relative_to(ROOT)}: {target}: no heading #{anchor} there"


#: The README's household table: each row's label (its start) -> (generated table, its row's method).
HOUSEHOLD_ROWS = {
    "SGRv2, one agent a task": ("household-cpu.md", "sgrv2"),
    "SGRv2, one agent for all eight": ("household-multitask-cpu.md", "sgrv2"),
    "PointNeXt-LfS, one agent a task": ("household-cpu.md", "pointnext-lfs"),
    "SGR, one agent a task": ("household-cpu.md", "sgr"),
    "PerAct": ("household-cpu.md", "peract"),
    "the paper's SGR": ("household-cpu.md", "sgr (paper)"),
}


def _table_rows(text: str) -> dict[str, list[str]]:
    return {
        cells[0]: cells[1:]
        for line in text.splitlines()
        if line.startswith("| ") and not line.startswith("|---")
        for cells in [[c.strip() for c in line.strip("|").split("|")]]
    }


def test_the_readmes_household_table_is_the_generated_tables_summary():
    """Every figure of the README's household table is the mean (first number) of the same cell of
    the table ``eval.leaderboard`` wrote (docs/tables/), the average column included: a new cell
    in results/ that reaches the generated table and not the README fails here."""
    text = README.read_text()
    start = text.index("| method | Door | Fridge | Microwave |")
    readme = _table_rows(text[start : text.index("\n\n", start)])
    checked = 0
    for label, figures in readme.items():
        if label == "method":
            continue
        source = [v for k, v in HOUSEHOLD_ROWS.items() if label.startswith(k)]
        assert len(source) == 1, f"README household row {label!r}: add it to HOUSEHOLD_ROWS"
        table, method = source[0]
        generated = _table_rows((ROOT / "docs" / "tables" / table).read_text())[method]
        ours = [f.replace("*", "") for f in figures]
        theirs = [g.split(" ")[0] for g in generated[: len(ours)]]
        assert ours == theirs, f"README row {label!r}: {ours} but docs/tables/{table} gives {theirs}"
        checked += 1
    assert checked == len(HOUSEHOLD_ROWS)
