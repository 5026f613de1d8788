"""Output paths of the commands, checked before any work: one line naming the problem and the fix.

``check_out_dir`` for options naming a directory to write into (``demos.video --out``),
``check_out_file`` for options naming a file to write (``eval.bench --out``, ``eval.leaderboard
--out/--plot``). Both raise ``ValueError`` with the message the command prints (exit status 2).
"""

from __future__ import annotations

import os
from pathlib import Path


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
