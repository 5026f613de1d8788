"""sgr.utils.interrupt: Ctrl-C gives one line and status 130, and takes the temporary files with it."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from sgr_testutils import small_cfg

from sgr.utils import interrupt

REPO = Path(__file__).resolve().parents[2]


def test_run_main_turns_ctrl_c_into_one_line_and_130(tmp_path, capsys):
    before = signal.getsignal(signal.SIGINT)
    kept = tmp_path / "done.h5"

    def main(argv):
        tmp = interrupt.scratch(tmp_path / ".done.h5.tmp-1")
        tmp.write_text("x")
        interrupt.commit(tmp, kept)  # renamed into place: no longer temporary
        half = interrupt.scratch(tmp_path / ".half.h5.tmp-1")
        half.write_text("half")
        d = interrupt.scratch(tmp_path / ".dir.tmp-1")
        (d / "sub").mkdir(parents=True)
        raise KeyboardInterrupt

    assert interrupt.run_main(main, "prog", []) == interrupt.EXIT_INTERRUPTED == 130
    assert capsys.readouterr().err == "prog: interrupted; rerun the same command to resume\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["done.h5"]
    # the caller gets its own Ctrl-C handler back (run_main ignores SIGINT only while cleaning up)
    assert signal.getsignal(signal.SIGINT) is before


def test_run_main_removes_temporaries_on_errors_and_passes_the_status(tmp_path):
    def failing(argv):
        interrupt.scratch(tmp_path / ".x.tmp").write_text("x")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        interrupt.run_main(failing, "prog", [])
    assert not list(tmp_path.iterdir())
    assert interrupt.run_main(lambda argv: 3, "prog", []) == 3


def test_deferred_sigint_holds_the_signal_until_the_block_ends():
    # Python's own Ctrl-C handler, whatever this process inherited: a shell's background job starts
    # with SIGINT ignored, and an ignored SIGINT rightly stays ignored (the workers rely on it)
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _deferred_sigint_holds_the_signal()
    finally:
        signal.signal(signal.SIGINT, inherited)


def _deferred_sigint_holds_the_signal():
    steps = []
    with pytest.raises(KeyboardInterrupt):
        with interrupt.deferred_sigint():
            os.kill(os.getpid(), signal.SIGINT)
            steps.append("after the signal")
    assert steps == ["after the signal"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with interrupt.deferred_sigint():  # nothing pending: no exception
        steps.append("quiet")


@pytest.mark.e2e
def test_processes_started_in_sigint_ignored_ignore_ctrl_c(tmp_path):
    code = (
        "import multiprocessing as mp, signal\n"
        "from sgr.utils.interrupt import sigint_ignored\n"
        "def f(q): q.put(signal.getsignal(signal.SIGINT) == signal.SIG_IGN)\n"
        "if __name__ == '__main__':\n"
        "    ctx = mp.get_context('spawn'); q = ctx.Queue()\n"
        "    with sigint_ignored():\n"
        "        p = ctx.Process(target=f, args=(q,)); p.start()\n"
        "    print(q.get(timeout=60), signal.getsignal(signal.SIGINT) == signal.default_int_handler); p.join()\n"
    )
    (tmp_path / "spawn_check.py").write_text(code)
    out = subprocess.run(
        [sys.executable, str(tmp_path / "spawn_check.py")],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
    )
    assert out.stdout.split() == ["True", "True"]


@pytest.mark.parametrize("cache", ["features", "points"])
def test_ctrl_c_while_a_cache_is_built_leaves_no_temporary_file(synth_ds, tmp_path, monkeypatch, cache):
    """The caches beside a dataset are written under ``.<name>.tmp-<pid>``; Ctrl-C takes that file."""
    import shutil

    from sgr.data import pointcloud
    from sgr.data.caches import build_feature_cache, build_point_cache, feature_cache_path, point_cache_path
    from sgr.nn.encoders import build_encoder

    ds = tmp_path / "ds"
    shutil.copytree(synth_ds, ds)
    cfg = small_cfg(datasets=(str(ds),), num_points=64, resamples=1)
    calls = []

    def stop_on_second(real):
        def f(*a, **kw):
            calls.append(1)
            if len(calls) == 2:
                raise KeyboardInterrupt
            return real(*a, **kw)

        return f

    if cache == "features":
        enc = build_encoder("random", 64)
        monkeypatch.setattr(enc, "dense", stop_on_second(enc.dense))
        out = feature_cache_path(ds, cfg)
        run = lambda argv: build_feature_cache(ds, cfg, out, enc, chunk=2)  # noqa: E731
    else:
        monkeypatch.setattr(pointcloud, "observation_points", stop_on_second(pointcloud.observation_points))
        out = point_cache_path(ds, cfg)
        run = lambda argv: build_point_cache(ds, cfg, out, chunk=2)  # noqa: E731
    before = sorted(p.name for p in ds.iterdir())
    assert interrupt.run_main(run, "sgr.train", []) == 130
    signal.signal(signal.SIGINT, signal.default_int_handler)
    assert len(calls) == 2, "the cache was built before the interruption"
    assert sorted(p.name for p in ds.iterdir()) == before, "a temporary cache file was left behind"


def test_a_closed_output_pipe_ends_a_command_quietly_with_141(monkeypatch, capsys):
    # what `python -m eval.leaderboard ... | head` meets: stdout is a pipe whose reader left
    r, w = os.pipe()
    out = os.fdopen(w, "w")
    monkeypatch.setattr(sys, "stdout", out)
    os.close(r)

    def main(argv):
        print("the first line")
        raise BrokenPipeError(32, "Broken pipe")

    assert interrupt.run_main(main, "prog", []) == interrupt.EXIT_BROKEN_PIPE == 141
    assert capsys.readouterr().err == ""  # no traceback, no message
    out.write("the interpreter's last flush")
    out.close()  # goes to /dev/null now: no second BrokenPipeError


def test_a_broken_pipe_that_is_not_stdout_stays_an_error(tmp_path, monkeypatch):
    # stdout is fine (a file): the broken pipe was another one, a worker's, and must not pass as `| head`
    monkeypatch.setattr(sys, "stdout", open(tmp_path / "stdout", "w"))

    def main(argv):
        raise BrokenPipeError(32, "Broken pipe")

    with pytest.raises(BrokenPipeError):
        interrupt.run_main(main, "prog", [])
    sys.stdout.close()


@pytest.mark.e2e
def test_sigterm_ends_a_command_like_ctrl_c_with_one_line_and_143(tmp_path):
    """``kill``, ``timeout`` or a scheduler's SIGTERM: the temporary file goes, one line, status 143."""
    code = (
        "import os, signal, sys, time\n"
        "from pathlib import Path\n"
        "from sgr.utils import interrupt\n"
        "def main(argv):\n"
        "    interrupt.scratch(Path(argv[0]) / '.cache.h5.tmp-1').write_text('half')\n"
        "    with interrupt.deferred_sigint():  # a record being written finishes first\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "        (Path(argv[0]) / 'record').write_text('whole')\n"
        "    time.sleep(60)\n"
        "    return 0\n"
        "sys.exit(interrupt.run_main(main, 'prog', sys.argv[1:]))\n"
    )
    (tmp_path / "term.py").write_text(code)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    out = subprocess.run(
        [sys.executable, str(tmp_path / "term.py"), str(out_dir)],
        capture_output=True,
        text=True,
        timeout=120,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
    )
    assert out.returncode == interrupt.EXIT_TERMINATED == 143
    assert out.stderr == "prog: terminated; rerun the same command to resume\n"
    assert sorted(p.name for p in out_dir.iterdir()) == ["record"]


def test_run_main_takes_sigterm_only_while_it_runs_and_leaves_a_callers_handler_alone(capsys):
    before = signal.getsignal(signal.SIGTERM)
    seen = []

    def main(argv):
        seen.append(signal.getsignal(signal.SIGTERM))
        raise interrupt.Terminated

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        assert interrupt.run_main(main, "prog", []) == 143
        assert seen[-1] not in (signal.SIG_DFL, signal.SIG_IGN)  # the command's own handler while it ran
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # and the default back after
        mine = lambda signum, frame: None  # noqa: E731
        signal.signal(signal.SIGTERM, mine)
        assert interrupt.run_main(lambda argv: seen.append(signal.getsignal(signal.SIGTERM)) or 0, "prog", []) == 0
        assert seen[-1] is mine and signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, before)
    assert capsys.readouterr().err == "prog: terminated; rerun the same command to resume\n"
