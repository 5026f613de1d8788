"""Every console script in pyproject.toml names a command's ``cli``, the same as its ``python -m``."""

import importlib
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_console_script_is_the_commands_cli(name):
    module, attr = SCRIPTS[name].split(":")
    mod = importlib.import_module(module)
    assert attr == "cli" and callable(mod.cli) and module.removesuffix(".cli") in mod.cli.__doc__
    path = ROOT / (module.replace(".", "/") + ".py")
    if path.name == "cli.py":  # a command package's: python -m runs the package's __main__
        path = path.with_name("__main__.py")
    assert path.read_text().rstrip().endswith("cli()")  # python -m runs the same


def test_every_command_module_has_a_console_script():
    commands = {
        str(p.relative_to(ROOT).with_suffix("")).replace("/", ".")
        for pkg in ("sgr", "demos", "eval")
        for p in (ROOT / pkg).rglob("*.py")
        if "\ncli = " in p.read_text()
    }
    assert commands == {v.split(":")[0] for v in SCRIPTS.values()}
