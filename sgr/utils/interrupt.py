"""Ctrl-C (and SIGTERM) in every command: one line, exit status 130 (143), no temporary file left behind.

Every ``python -m`` entry point of ``sgr``, ``demos`` and ``eval`` runs its ``main`` through
:func:`run_main` (``maniskill_tasks.contact_sheet``, which may not import ``sgr``, does the
same by hand). A
``KeyboardInterrupt`` (Ctrl-C, or SIGINT sent to the process) then

- removes the temporary files this process registered with :func:`scratch` and had
  not yet renamed into place (:func:`commit`): a half-written cache, part or dataset
  never stays in the user's directory;
- prints ``<prog>: interrupted; rerun the same command to resume`` on stderr, and
- returns :data:`EXIT_INTERRUPTED` (130, the shell's status for SIGINT).

SIGTERM (``kill``, ``timeout``, a scheduler's time limit or preemption: SLURM sends it before
SIGKILL) goes the same way in the command's main process: it is raised there as
:class:`Terminated`, a ``KeyboardInterrupt``, so every path that cleans up after Ctrl-C (workers
stopped, temporary files removed, checkpoints kept) runs, and the command prints
``<prog>: terminated; rerun the same command to resume`` and returns :data:`EXIT_TERMINATED` (143,
the shell's status for SIGTERM). A pool's workers keep SIGTERM's default (the pool's
``terminate`` is a SIGTERM); the workers that stop themselves cleanly (:func:`answer_stop_signals`:
``demos.generate``'s, the protocol's trainings) answer it as they answer SIGINT, since a scheduler
signals every process of the job.

A closed output pipe (``python -m eval.leaderboard ... | head``) ends the command quietly with
:data:`EXIT_BROKEN_PIPE` (141), as a shell tool killed by SIGPIPE would.

Worker processes do not answer Ctrl-C themselves (a terminal sends SIGINT to the
whole process group, and a worker's traceback would be a second message): they are
started inside :func:`sigint_ignored` (a spawned interpreter keeps an ignored SIGINT
ignored) or call :func:`ignore_sigint` first; the parent stops them (``demos.generate``'s
workers turn SIGINT back on once started, to close their files themselves). A section that
must finish once started (writing one record and its index) runs inside
:func:`deferred_sigint`: a SIGINT that arrives in it takes effect when it ends.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import sys
import threading
from pathlib import Path
from typing import Callable, Iterator, Sequence

EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143
"""the shell's status for a command ended by SIGTERM (128 + 15)"""
EXIT_BROKEN_PIPE = 141
"""the shell's status for a command killed by SIGPIPE (128 + 13): its output's reader closed the pipe"""
RESUME = "rerun the same command to resume"
MESSAGE = f"interrupted; {RESUME}"

_SCRATCH: set[Path] = set()


class Terminated(KeyboardInterrupt):
    """SIGTERM in a command's main process, raised as Ctrl-C's ``KeyboardInterrupt`` is: what cleans
    up after one cleans up after the other (:func:`run_main` tells them apart by the type)."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated


def scratch(path: str | os.PathLike) -> Path:
    """Register ``path`` (a file or directory about to be written under a temporary name);
    :func:`run_main` deletes it if the command stops before :func:`commit` renames it."""
    p = Path(path)
    _SCRATCH.add(p)
    return p


def commit(tmp: str | os.PathLike, final: str | os.PathLike) -> None:
    """``os.replace(tmp, final)`` and forget ``tmp`` (it is no longer temporary)."""
    os.replace(tmp, final)
    _SCRATCH.discard(Path(tmp))


def discard(tmp: str | os.PathLike) -> None:
    """Delete ``tmp`` (file or directory) if it exists and forget it."""
    p = Path(tmp)
    _SCRATCH.discard(p)
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def remove_scratch() -> None:
    """Delete every registered temporary path that still exists."""
    for p in sorted(_SCRATCH, key=lambda q: len(str(q)), reverse=True):
        discard(p)


def answer_stop_signals() -> None:
    """In a worker process that stops itself cleanly: SIGINT raises ``KeyboardInterrupt`` and SIGTERM
    :class:`Terminated` (a scheduler signals every process of a job, not its parent alone)."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _raise_terminated)


def ignore_sigint() -> None:
    """Ignore SIGINT in this process (a worker: its parent decides what Ctrl-C does)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """SIGINT ignored inside the block, so that processes spawned in it start with SIGINT ignored.

    Python installs its ``KeyboardInterrupt`` handler only where SIGINT is at its default, so
    a spawned worker keeps ignoring it from its first instruction (no window before an
    initializer could run). Start the workers inside the block, do the work outside it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def deferred_sigint() -> Iterator[None]:
    """Hold back SIGINT (and a SIGTERM that :func:`run_main` turns into :class:`Terminated`) inside
    the block; one that arrived raises at its end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    held = {signal.SIGINT: signal.getsignal(signal.SIGINT)}
    if signal.getsignal(signal.SIGTERM) is _raise_terminated:
        held[signal.SIGTERM] = _raise_terminated
    for signum, previous in held.items():
        if previous is not signal.SIG_IGN:
            signal.signal(signum, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        for signum, previous in held.items():
            signal.signal(signum, previous)
    if signal.SIGTERM in pending:
        raise Terminated
    if pending:
        raise KeyboardInterrupt


def _close_progress_bars() -> None:
    """End the progress bars still drawn (tqdm's own list), so the message starts a line of its own."""
    tqdm = sys.modules.get("tqdm")
    for bar in list(getattr(getattr(tqdm, "tqdm", None), "_instances", ())):
        with contextlib.suppress(Exception):
            bar.close()


def _stdout_reader_gone() -> bool:
    """Whether stdout is a pipe whose reading end is closed (``poll`` reports an error on it)."""
    import select

    try:
        fd = sys.stdout.fileno()
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        return any(ev & select.POLLERR for _, ev in poller.poll(0))
    except (AttributeError, OSError, ValueError):  # no descriptor (a captured stream), or no poll
        return False


def run_main(main: Callable[[Sequence[str] | None], int], prog: str, argv: Sequence[str] | None = None) -> int:
    """``main(argv)``; Ctrl-C becomes one line and :data:`EXIT_INTERRUPTED`, SIGTERM one line and
    :data:`EXIT_TERMINATED`. Temporary files registered with :func:`scratch` are deleted however the
    command ends."""
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGINT)
    previous_term = signal.getsignal(signal.SIGTERM) if main_thread else None
    if previous_term is signal.SIG_DFL:  # an ignored or caller-handled SIGTERM stays as it is
        signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return main(argv)
    except KeyboardInterrupt as e:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C while cleaning up stays quiet
        if main_thread:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        remove_scratch()
        _close_progress_bars()
        terminated = isinstance(e, Terminated)
        print(f"{prog}: {'terminated' if terminated else 'interrupted'}; {RESUME}", file=sys.stderr, flush=True)
        return EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
    except BrokenPipeError:
        if not _stdout_reader_gone():
            raise  # another pipe broke (a worker's): a real error
        # the reader of stdout went away (``... | head``): what it wanted was printed; no traceback,
        # and stdout pointed at /dev/null so that the interpreter's final flush stays quiet too
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE
    finally:
        remove_scratch()
        if previous is not None and main_thread:
            signal.signal(signal.SIGINT, previous)  # an in-process caller gets its Ctrl-C back
        if previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)


def command(main: Callable[[Sequence[str] | None], int], prog: str) -> Callable[[], None]:
    """The console-script entry point of a command (``pyproject.toml`` ``[project.scripts]``, and
    ``python -m``): :func:`run_main` on the process's arguments, its status as the exit status."""

    def cli() -> None:
        sys.exit(run_main(main, prog))

    cli.__doc__ = f"``{prog}``'s command line."
    return cli
