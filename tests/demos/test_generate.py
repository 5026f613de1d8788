import json
import subprocess
import sys

import h5py
import pytest

from demos import generate as gen
from demos.generate import GenerateConfig, generate, partial_dir

pytestmark = pytest.mark.render


@pytest.mark.e2e
def test_generate_records_replayable_successes(tmp_path):
    summary = generate(GenerateConfig("ReachTarget-v1", num=3, seed_start=10), tmp_path, progress=False)
    out = tmp_path / "ReachTarget-v1"
    assert summary["succeeded"] == 3 and summary["attempted"] >= 3
    on_disk = json.loads((out / "summary.json").read_text())
    for key in ("env_id", "attempted", "succeeded", "failed_seeds", "seconds"):
        assert key in on_disk
    meta = json.loads((out / "trajectories.json").read_text())
    assert len(meta["episodes"]) == 3
    assert sorted(ep["episode_seed"] for ep in meta["episodes"]) == summary["seeds"]
    keyframes = json.loads((out / "keyframes.json").read_text())
    assert sorted(map(int, keyframes)) == summary["seeds"]
    with h5py.File(out / "trajectories.h5") as f:
        assert len(f.keys()) == 3 and "env_states" in f["traj_0"]
    assert not list(tmp_path.glob(".*tmp*")), "temporary directory left behind"
    # ManiSkill's own replay tool reproduces every success
    res = subprocess.run(
        [sys.executable, "-m", "demos.replay", "--traj-path", str(out / "trajectories.h5")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert "3/3=100.00%" in res.stdout, res.stdout + res.stderr


@pytest.mark.e2e
def test_generate_two_workers(tmp_path):
    summary = generate(GenerateConfig("ReachShape-v1", num=4, workers=2), tmp_path, progress=False)
    assert summary["succeeded"] == 4
    meta = json.loads((tmp_path / "ReachShape-v1" / "trajectories.json").read_text())
    assert len({ep["episode_seed"] for ep in meta["episodes"]}) == 4


def test_generate_cli_bad_input(tmp_path, capsys):
    def run(*a):
        rc = gen.main([*a, "--out", str(tmp_path)])
        return rc, capsys.readouterr().err

    rc, err = run("--task", "NoSuchTask")
    assert rc == 2 and "unknown task" in err
    rc, err = run("--task", "ReachShape", "--num", "0")
    assert rc == 2 and "--num" in err
    rc, err = run("--task", "OpenDoor", "--split", "unseen")
    assert rc == 2 and err.strip().count("\n") == 0 and "no attribute splits" in err
    (tmp_path / "ReachShape-v1").mkdir()
    rc, err = run("--task", "ReachShape", "--num", "1")
    assert rc == 2 and "--overwrite" in err
    (tmp_path / "file").write_text("")
    assert gen.main(["--task", "ReachShape", "--out", str(tmp_path / "file")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a file" in err[0]


def _listing(out):
    """What a generation left under --out, but the lock file that stays for the next writer."""
    return sorted(p.name for p in out.iterdir() if p.name != gen.lock_name("ReachTarget-v1"))


def _attempts_logged(part):
    return sum(len(p.read_text().splitlines()) for p in part.glob("*.attempts.jsonl")) if part.is_dir() else 0


def _recorded(out):
    """What a generation recorded: episodes (seed, steps, success) in file order, keyframes, states."""
    meta = json.loads((out / "trajectories.json").read_text())
    eps = [(ep["episode_id"], ep["episode_seed"], ep["elapsed_steps"], ep["success"]) for ep in meta["episodes"]]
    with h5py.File(out / "trajectories.h5") as f:
        actions = {n: f[n]["actions"][:].tolist() for n in f}
    return eps, json.loads((out / "keyframes.json").read_text()), actions


@pytest.mark.e2e
@pytest.mark.parametrize("workers, sig", [(1, "SIGINT"), (2, "SIGINT"), (2, "SIGTERM")])
def test_ctrl_c_keeps_finished_demos_and_the_rerun_completes_them(tmp_path, interrupter, workers, sig):
    """Ctrl-C (or SIGTERM to the job): status 130 (143), one line; finished demos stay and the same
    command continues from them (one worker: exactly what an uninterrupted run records)."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "demos.generate", "--task", "ReachTarget", "--num", "5", "--seed-start", "10"]
    cmd += ["--workers", str(workers), "--out", str(out)]
    part = out / ".ReachTarget-v1.partial"
    rc, _, err = interrupter.run(cmd, lambda: _attempts_logged(part) >= 2, sig=sig)
    interrupter.assert_interrupted(rc, err, "demos.generate", sig)
    assert _listing(out) == [part.name]  # the resumable demos, nothing else (but the task's lock file)
    assert not [p for p in part.iterdir() if "tmp" in p.name]
    logged = _attempts_logged(part)
    assert 2 <= logged < 5
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads((out / "ReachTarget-v1" / "summary.json").read_text())
    assert summary["succeeded"] == 5 and summary["resumed_attempts"] == logged
    assert _listing(out) == ["ReachTarget-v1"]
    eps, keyframes, actions = _recorded(out / "ReachTarget-v1")
    assert [e[1] for e in eps] == summary["seeds"] == sorted(map(int, keyframes))
    if workers == 1:
        generate(GenerateConfig("ReachTarget-v1", num=5, seed_start=10), tmp_path / "once", progress=False)
        assert _recorded(out / "ReachTarget-v1") == _recorded(tmp_path / "once" / "ReachTarget-v1")


def test_resume_refuses_other_settings_and_drops_a_torn_part(tmp_path):
    cfg = GenerateConfig("ReachTarget-v1", num=3, seed_start=10)
    part = tmp_path / ".ReachTarget-v1.partial"
    part.mkdir()
    (part / "identity.json").write_text(json.dumps(dict(gen.generation_identity(cfg), num=4)))
    with pytest.raises(FileExistsError, match="num: 4 -> 3.*--overwrite"):
        generate(cfg, tmp_path, progress=False)
    (part / "identity.json").write_text(json.dumps(gen.generation_identity(cfg)))
    # a worker killed hard: its log says seed 10 was kept, its trajectory file is torn
    (part / "s000w0.attempts.jsonl").write_text(json.dumps({"seed": 10, "kept": True, "reason": None}) + "\n{")
    (part / "s000w0.h5").write_bytes(b"torn")
    summary = generate(cfg, tmp_path, progress=False)
    assert summary["seeds"] == [10, 11, 12] and summary["resumed_attempts"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("env_id", __import__("maniskill_tasks").TASKS)
def test_every_task_replays_with_maniskill_tool(env_id, tmp_path):
    generate(GenerateConfig(env_id, num=2, max_attempts=6), tmp_path, progress=False)
    res = subprocess.run(
        [sys.executable, "-m", "demos.replay", "--traj-path", str(tmp_path / env_id / "trajectories.h5")],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert "2/2=100.00%" in res.stdout, res.stdout[-2000:] + res.stderr[-2000:]


def test_one_writer_a_finished_rerun_does_nothing_and_other_settings_are_refused(demo_root, tmp_path, capsys):
    """A second writer of a task's demos under one --out is refused before it touches anything; the same
    command after a finished run exits 0 with no work; other settings name what differs."""
    import shutil

    from sgr.utils.paths import run_lock

    out = tmp_path / "out"
    shutil.copytree(demo_root / "ReachShape-v1", out / "ReachShape-v1")
    finished = {p.name: p.stat().st_mtime_ns for p in (out / "ReachShape-v1").iterdir()}
    base = ["--task", "ReachShape", "--num", "2", "--seed-start", "100", "--out", str(out)]

    def run(*a):
        rc = gen.main([*base, *a])
        return rc, capsys.readouterr()

    with run_lock(out, name=gen.lock_name("ReachShape-v1")):  # another process generating ReachShape here
        rc, io = run()
        err = io.err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and f"--out {out} (generating ReachShape-v1) is in use" in err[0], err
        assert gen.main(["--task", "ReachTarget", "--num", "1", "--seed-start", "10", "--out", str(out)]) == 0
        capsys.readouterr()  # another task under the same --out has a writer of its own
    rc, io = run()
    assert rc == 0 and "nothing to do" in io.out and io.err == ""
    assert {p.name: p.stat().st_mtime_ns for p in (out / "ReachShape-v1").iterdir()} == finished
    assert not partial_dir(out, "ReachShape-v1").exists()
    for extra, needle in ((["--num", "3"], "num: 2 -> 3"), (["--split", "unseen"], "split: 'seen' -> 'unseen'")):
        rc, io = run(*extra)
        err = io.err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and needle in err[0] and "--overwrite" in err[0], err
    assert {p.name: p.stat().st_mtime_ns for p in (out / "ReachShape-v1").iterdir()} == finished
    rc, io = run("--out", "")  # the last --out wins: an empty one is refused, not the current directory
    assert rc == 2 and "--out is empty" in io.err


def test_a_generation_with_no_success_is_never_finished(tmp_path, monkeypatch):
    from demos.solutions import SOLUTIONS
    from maniskill_tasks.planner import PlanningFailed

    def fail(env, solver):
        raise PlanningFailed("no plan (test)")

    monkeypatch.setitem(SOLUTIONS, "ReachTarget-v1", fail)
    with pytest.raises(gen.NoDemos, match="none of 2 seeds from 10 was solved"):
        generate(GenerateConfig("ReachTarget-v1", num=1, seed_start=10), tmp_path, progress=False)
    assert not (tmp_path / "ReachTarget-v1").exists() and partial_dir(tmp_path, "ReachTarget-v1").is_dir()


@pytest.mark.e2e
def test_two_generations_on_one_out_lose_nothing(tmp_path):
    """Two ``demos.generate`` started at once on one --out (the issue's case): one records every demo,
    the other is refused in one line, and the same command afterwards finds the run finished."""
    out = tmp_path / "D"
    cmd = [sys.executable, "-m", "demos.generate", "--task", "ReachTarget", "--num", "12", "--seed-start", "10"]
    cmd += ["--out", str(out)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = sorted((p.wait(timeout=600), p.stderr.read()) for p in procs)
    (ok, ok_err), (refused, refused_err) = results
    assert ok == 0, ok_err[-2000:]
    lines = [ln for ln in refused_err.splitlines() if ln.strip()]
    assert refused == 2 and len(lines) == 1 and "is in use by another process" in lines[0], refused_err
    summary = json.loads((out / "ReachTarget-v1" / "summary.json").read_text())
    assert summary["succeeded"] == 12 and len(_recorded(out / "ReachTarget-v1")[0]) == 12
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "nothing to do" in again.stdout, again.stderr


@pytest.mark.parametrize(
    "damage, needle",
    [
        ("truncated", "not valid JSON"),
        ("a list", "not ManiSkill trajectory metadata"),
        ("no episode_id", "have no episode_id"),
        ("unknown env", "is not registered"),
    ],
)
def test_replay_refuses_a_truncated_or_malformed_trajectories_json_in_one_line(
    demo_root, tmp_path, capsys, damage, needle
):
    import shutil

    from demos import replay

    src = tmp_path / "ReachShape-v1"
    shutil.copytree(demo_root / "ReachShape-v1", src)
    meta_path = src / "trajectories.json"
    text = meta_path.read_text()
    meta = json.loads(text)
    if damage == "truncated":
        meta_path.write_text(text[: len(text) // 2])
    elif damage == "a list":
        meta_path.write_text("[1, 2, 3]")
    elif damage == "no episode_id":
        meta["episodes"][0].pop("episode_id")
        meta_path.write_text(json.dumps(meta))
    else:
        meta["env_info"]["env_id"] = "NoSuchTask-v9"
        meta_path.write_text(json.dumps(meta))
    assert replay.main(["--traj-path", str(src / "trajectories.h5")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in err[0], err
