"""Shared pytest setup: offline hub, few threads, fixed seeds."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def real_reach_ds(tmp_path_factory):
    """Eight rendered ReachShape decisions (motion-planned demos, decision states only, 64 px cameras)."""
    from demos.build_dataset import BuildConfig, build
    from demos.generate import GenerateConfig, generate

    root = tmp_path_factory.mktemp("real")
    generate(GenerateConfig("ReachShape-v1", num=8, seed_start=500), root / "demos", progress=False)
    out = root / "ReachShape-v1"
    build(
        BuildConfig(str(root / "demos" / "ReachShape-v1"), str(out), every_n=0, camera_size=64),
        progress=False,
    )
    return out


class Interrupter:
    """Runs a command in a process group of its own (as a terminal runs a foreground job) and
    sends SIGINT to the whole group, as Ctrl-C does, once ``ready()`` holds."""

    PROGRESS = __import__("re").compile(r"\d+%\||\|\s*\d+/\d+ \[|^\s*$")

    def run(self, cmd, ready, timeout=300, **kw):
        import signal
        import subprocess
        import time

        def default_sigint():  # as a shell starts a foreground job, whatever this process ignores
            signal.signal(signal.SIGINT, signal.SIG_DFL)

        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
            preexec_fn=default_sigint,
            **kw,
        )
        deadline = time.time() + timeout
        while proc.poll() is None and time.time() < deadline and not ready():
            time.sleep(0.1)
        assert proc.poll() is None, "the command ended before it could be interrupted"
        assert time.time() < deadline, "the command never reached the point to interrupt"
        __import__("os").killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=120)
        return proc.returncode, out, err

    def message_lines(self, stderr: str) -> list[str]:
        """stderr without progress-bar output (tqdm redraws with carriage returns)."""
        return [ln for ln in stderr.splitlines() if not self.PROGRESS.search(ln)]

    def assert_interrupted(self, rc: int, stderr: str, prog: str) -> None:
        lines = self.message_lines(stderr)
        assert rc == 130, (rc, stderr[-2000:])
        assert "Traceback" not in stderr, stderr[-3000:]
        assert lines == [f"{prog}: interrupted; rerun the same command to resume"], lines


@pytest.fixture
def interrupter():
    return Interrupter()
