"""Output paths of the commands, checked before any work: one line naming the problem and the fix.

``check_out_dir`` for options naming a directory to write into (``demos.video --out``),
``check_out_file`` for options naming a file to write (``eval.bench --out``, ``eval.leaderboard
--out/--plot``). Both raise ``ValueError`` with the message the command prints (exit status 2).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from pathlib import Path

LOCK_NAME = ".lock"
"""the file in a run directory whose OS lock (``flock``) the process writing the run holds"""


def check_out_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """``path`` is, or can be made, a directory (created here, parents too)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option} {p} is a file; pass a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{option} {p}: cannot create the directory ({e.strerror or e}); pass another path") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {p}: the directory is not writable; pass another path")
    return p


def check_out_file(path: str | os.PathLike, option: str = "--out", suffix: str | None = None) -> Path:
    """``path`` names a file that can be written: not a directory, its directory exists and is
    writable, and (with ``suffix``) it ends in ``suffix``. An existing file is replaced."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {p} is a directory; pass a file path")
    if suffix is not None and p.suffix.lower() != suffix:
        raise ValueError(f"{option} {p}: expected a {suffix} file; pass a path ending in {suffix}")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        what = "is not a directory" if parent.exists() else "does not exist"
        raise ValueError(f"{option} {p}: {parent} {what}; create it or pass another path")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ValueError(f"{option} {p}: not writable; pass another path")
    return p


class RunInUse(ValueError):
    """Another live process holds the run directory's lock; the message is one line."""


@contextlib.contextmanager
def run_lock(directory: str | os.PathLike, option: str = "--out", name: str = LOCK_NAME, what: str | None = None):
    """Hold ``directory/<name>`` (created, with the directory; ``.lock`` by default) for the block: the
    one writer of a run. A second process meets :class:`RunInUse` (its message names ``what`` the
    lock guards, when given: one task's demos under a shared ``--out``). The lock is the OS's
    (``flock``), so it dies with its process: a killed run leaves nothing that blocks its rerun.
    Yields the lock file's path."""
    import fcntl

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    path = d / name
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        of = f" ({what})" if what else ""
        raise RunInUse(
            f"{option} {d}{of} is in use by another process (pid {holder}); "
            f"wait for it to end, or pass another {option}"
        ) from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        os.close(fd)  # releases the lock


def clear_dir(directory: str | os.PathLike) -> None:
    """Delete everything in ``directory`` but its lock file (``--overwrite`` under the lock)."""
    import shutil

    for child in Path(directory).iterdir():
        if child.name == LOCK_NAME:
            continue
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()


def open_jsonl_for_append(path: str | os.PathLike, prog: str):
    """``path`` opened to append JSON lines, a torn last line (a kill mid-write) first set aside
    to ``<path>.torn`` with a warning on stderr, so that the next record starts on a line of its own."""
    p = Path(path)
    if p.exists() and p.stat().st_size:
        data = p.read_bytes()
        if not data.endswith(b"\n"):
            keep = data.rfind(b"\n") + 1
            torn = data[keep:]
            with open(p.with_name(p.name + ".torn"), "ab") as f:
                f.write(torn + b"\n")
            with open(p, "r+b") as f:
                f.truncate(keep)
            print(
                f"{prog}: {p}: the last line was cut short ({len(torn)} bytes, a kill mid-write); set aside "
                f"to {p.name}.torn",
                file=sys.stderr,
            )
    return open(p, "a")


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """The records of a JSON-lines file; a line that does not parse (a torn last line) is skipped."""
    out = []
    p = Path(path)
    if p.exists():
        for line in p.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return out
