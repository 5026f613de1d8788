"""One writer per run directory (an OS lock that dies with its process) and JSON-lines records
whose torn last line is set aside instead of having the next record appended onto it."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from sgr.utils.paths import LOCK_NAME, RunInUse, clear_dir, open_jsonl_for_append, read_jsonl, run_lock


def test_a_second_writer_is_refused_in_one_line(tmp_path):
    with run_lock(tmp_path / "run"):
        with pytest.raises(
            RunInUse, match=rf"--out {tmp_path / 'run'} is in use by another process \(pid {os.getpid()}\)"
        ):
            with run_lock(tmp_path / "run"):
                pass
    with run_lock(tmp_path / "run"):  # released at the end of the block
        pass


def test_clear_dir_keeps_only_the_lock(tmp_path):
    with run_lock(tmp_path) as lock:
        (tmp_path / "a" / "b").mkdir(parents=True)
        (tmp_path / "f.txt").write_text("x")
        clear_dir(tmp_path)
        assert sorted(p.name for p in tmp_path.iterdir()) == [LOCK_NAME] and lock.exists()


def test_a_torn_last_line_is_set_aside_and_the_next_record_starts_a_line(tmp_path, capsys):
    path = tmp_path / "episodes.jsonl"
    path.write_text(json.dumps({"a": 1}) + "\n" + '{"a": 2, "succ')
    assert read_jsonl(path) == [{"a": 1}]
    with open_jsonl_for_append(path, "eval.protocol") as f:
        f.write(json.dumps({"a": 3}) + "\n")
    assert read_jsonl(path) == [{"a": 1}, {"a": 3}]
    assert (tmp_path / "episodes.jsonl.torn").read_text() == '{"a": 2, "succ\n'
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the last line was cut short" in err[0] and "episodes.jsonl.torn" in err[0]
    with open_jsonl_for_append(path, "eval.protocol"):  # a whole file: nothing to say
        pass
    assert capsys.readouterr().err == ""


@pytest.mark.e2e
def test_a_killed_writer_leaves_no_lock_behind(tmp_path):
    code = (
        "import sys, time\nfrom sgr.utils.paths import run_lock\n"
        "with run_lock(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(600)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    with pytest.raises(RunInUse):
        with run_lock(tmp_path):
            pass
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    t0 = time.time()
    with run_lock(tmp_path):  # at once: the lock died with its process
        assert time.time() - t0 < 1
