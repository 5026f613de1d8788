"""Shared pytest setup: the test tiers, offline hub, few threads, fixed seeds."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs one pytest-xdist worker a core: one thread each (and in the processes the
    # tests start), since torch's default of a thread a core in every worker oversubscribes the
    # cores, which on two cores makes a torch step about 10 times slower. Set before torch loads.
    os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402

# ----------------------------------------------------------------------------- tiers
TIERS = ("unit", "sim", "e2e", "slow")
"""Cheapest first. ``unit``: no simulator, no subprocess (an unmarked test); ``sim``: renders or
plans (a ManiSkill env; ``render`` implies it); ``e2e``: a whole command in a fresh process
(Ctrl-C, kill and rerun, the real exit path); ``slow``: long. A test's tier is the costliest
marker it carries (its own, its class's or its module's ``pytestmark``)."""
DEFAULT_TIERS = ("unit", "sim")
"""What a bare ``pytest`` (``make test``) runs, with the ``e2e`` tests also marked ``readme``: they
guard the README's two commands. ``--tier all`` (``make test-all``) runs every tier."""
_TIER = pytest.StashKey[str]()
_TIER_OF: dict[str, str] = {}
"""nodeid -> tier of the tests this run selected"""
_SPENT: dict[str, float] = {}


def pytest_addoption(parser):
    parser.addoption(
        "--tier",
        action="append",
        choices=(*TIERS, "all"),
        help="run this tier (repeatable); default: unit, sim and the e2e tests marked readme; all: every tier",
    )


def tier_of(item) -> str:
    marks = {m.name for m in item.iter_markers()}
    if "render" in marks:
        marks.add("sim")
    return max((t for t in TIERS if t in marks), key=TIERS.index, default="unit")


def pytest_collection_modifyitems(config, items):
    asked = set(config.getoption("--tier") or ())
    keep, drop = [], []
    for item in items:
        tier = item.stash[_TIER] = tier_of(item)
        item.add_marker(tier)  # so that `-m unit` and the like select by tier too
        if "all" in asked or tier in asked:
            wanted = True
        else:
            wanted = not asked and (
                bool(config.option.markexpr)  # `-m slow` and the like choose by marker themselves
                or tier in DEFAULT_TIERS
                or (tier == "e2e" and item.get_closest_marker("readme"))
            )
        (keep if wanted else drop).append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep
    _TIER_OF.update((item.nodeid, item.stash[_TIER]) for item in keep)


def pytest_runtest_logreport(report):
    _SPENT[report.nodeid] = _SPENT.get(report.nodeid, 0.0) + report.duration
    if report.nodeid not in _TIER_OF:  # under pytest-xdist the workers collect: the tier is a keyword
        _TIER_OF[report.nodeid] = max((t for t in TIERS if t in report.keywords), key=TIERS.index, default="unit")


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """One line: the tests run in each tier and the seconds they took (setup and teardown included;
    under pytest-xdist the workers' seconds added up, more than the wall clock)."""
    stats: dict[str, list] = {}
    for nodeid, seconds in _SPENT.items():
        if nodeid in _TIER_OF:
            n_s = stats.setdefault(_TIER_OF[nodeid], [0, 0.0])
            n_s[0] += 1
            n_s[1] += seconds
    if stats:
        parts = [f"{t} {stats[t][0]} in {stats[t][1]:.0f} s" for t in TIERS if t in stats]
        terminalreporter.write_line("tiers: " + ", ".join(parts))


_RENDERER: list = []


@pytest.fixture(autouse=True)
def _one_renderer_for_the_session(request):
    """Every ``sim`` test shares one SAPIEN render system, kept alive here: when the last env of a
    process is freed SAPIEN frees its device, and the next env starts it again (about 9 s on
    lavapipe, against 0.5 s for an env made while one lives)."""
    if request.node.stash.get(_TIER, "unit") == "unit" or _RENDERER:
        return
    try:
        import sapien
        from mani_skill.envs.utils.system.backend import parse_sim_and_render_backend

        # the device ManiSkill's env defaults give a single CPU-simulated env (sim "auto", render "gpu")
        _RENDERER.append(sapien.render.RenderSystem(parse_sim_and_render_backend("physx_cpu", "gpu").render_device))
    except Exception:  # no renderer here: the render tests say so themselves
        _RENDERER.append(None)


@pytest.fixture(autouse=True)
def _unit_tests_start_no_process(request, monkeypatch):
    """A ``unit`` test that starts a Python process belongs in ``e2e``: say so instead of running slowly."""
    if request.node.stash.get(_TIER, "unit") != "unit":
        return
    import subprocess
    import sys

    popen = subprocess.Popen

    class Refuse(popen):
        def __init__(self, args, *a, **kw):
            first = str(args if isinstance(args, str) else (list(args) or [""])[0]).split(" ")[0]
            if first == sys.executable or os.path.basename(first).startswith("python"):
                raise AssertionError(f"{request.node.nodeid} starts a Python process: mark it e2e (tests/conftest.py)")
            super().__init__(args, *a, **kw)

    monkeypatch.setattr(subprocess, "Popen", Refuse)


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
    sends SIGINT to the whole group, as Ctrl-C does, once ``ready()`` holds (or ``sig``: SIGTERM
    to the group is what a scheduler such as SLURM sends at a time limit)."""

    PROGRESS = __import__("re").compile(r"\d+%\||\|\s*\d+/\d+ \[|^\s*$")

    def run(self, cmd, ready, timeout=300, sig="SIGINT", **kw):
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
        __import__("os").killpg(proc.pid, getattr(signal, sig))
        out, err = proc.communicate(timeout=120)
        return proc.returncode, out, err

    def message_lines(self, stderr: str) -> list[str]:
        """stderr without progress-bar output (tqdm redraws with carriage returns)."""
        return [ln for ln in stderr.splitlines() if not self.PROGRESS.search(ln)]

    def assert_interrupted(self, rc: int, stderr: str, prog: str, sig: str = "SIGINT") -> None:
        lines = self.message_lines(stderr)
        status, word = (143, "terminated") if sig == "SIGTERM" else (130, "interrupted")
        assert rc == status, (rc, stderr[-2000:])
        assert "Traceback" not in stderr, stderr[-3000:]
        assert lines == [f"{prog}: {word}; rerun the same command to resume"], lines


@pytest.fixture
def interrupter():
    return Interrupter()
