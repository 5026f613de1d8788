"""Worker processes: one module starts them all, with the cores shared and Ctrl-C left to the parent."""

import ast
import os
import signal
import time
from pathlib import Path

import pytest

from sgr.utils import workers

ROOT = Path(__file__).resolve().parents[2]


def _thread_env(_):
    import signal as sig

    return os.environ["OMP_NUM_THREADS"], sig.getsignal(sig.SIGINT) is sig.SIG_IGN


def _answer_sigint(flag_path: str) -> None:
    signal.signal(signal.SIGINT, signal.default_int_handler)
    Path(flag_path).write_text("started")
    try:
        while True:
            time.sleep(0.05)
    except KeyboardInterrupt:
        Path(flag_path).write_text("stopped by SIGINT")


def _ignore_everything(flag_path: str) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # SIGINT stays ignored (as started): only SIGKILL stops it
    Path(flag_path).write_text("started")
    while True:
        time.sleep(0.05)


@pytest.mark.e2e
def test_pool_workers_get_their_thread_share_and_ignore_sigint():
    with workers.pool(2, threads=1) as p:
        got = p.map(_thread_env, range(2))
    assert got == [("1", True), ("1", True)]
    with pytest.raises(ValueError, match="workers must be >= 1"):
        workers.start_pool(0)
    with pytest.raises(ValueError, match="threads must be >= 1"):
        workers.start_pool(1, threads=0)


@pytest.mark.e2e
def test_pool_is_terminated_when_the_block_raises():
    with pytest.raises(RuntimeError, match="stop"):
        with workers.pool(1, threads=1) as p:
            procs = list(p._pool)
            raise RuntimeError("stop")
    assert procs and not any(w.is_alive() for w in procs)


@pytest.mark.e2e
def test_stop_processes_forwards_sigint_then_kills(tmp_path):
    polite, stubborn = tmp_path / "polite", tmp_path / "stubborn"
    procs = workers.start_processes(_answer_sigint, [(str(polite),)], threads=1)
    procs += workers.start_processes(_ignore_everything, [(str(stubborn),)], threads=1)
    deadline = time.time() + 60
    while not (polite.exists() and stubborn.exists()) and time.time() < deadline:
        time.sleep(0.1)
    workers.stop_processes(procs, grace_s=2)
    assert polite.read_text() == "stopped by SIGINT"
    assert procs[0].exitcode == 0
    assert procs[1].exitcode == -signal.SIGKILL  # it ignored SIGINT and SIGTERM and was killed


def test_no_other_module_spawns_workers():
    """Processes and pools are started by sgr/utils/workers.py only."""
    offenders = []
    for path in [*ROOT.glob("sgr/**/*.py"), *ROOT.glob("demos/**/*.py"), *ROOT.glob("eval/**/*.py")]:
        if path == ROOT / "sgr" / "utils" / "workers.py":
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr in ("Pool", "Process", "get_context"):
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} .{node.attr}")
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                if any(n in ("multiprocessing", "concurrent.futures") for n in names):
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} import")
    assert not offenders, offenders
