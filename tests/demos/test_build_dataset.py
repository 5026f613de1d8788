import json
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from demos.build_dataset import (
    PARTS_DIR,
    PARTS_IDENTITY,
    BuildConfig,
    _render_worker,
    build,
    build_identity,
    load_demos,
)
from demos.keyframes import ROBOT_UID
from maniskill_tasks.base import CAMERAS
from sgr.data import keys

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def dataset(demo_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "slide"
    meta = build(BuildConfig(str(demo_root / "SlideBlockToColorTarget-v1"), str(out)), progress=False)
    return out, meta


def test_schema(dataset, demo_root):
    out, meta = dataset
    assert (out / keys.META_FILE).exists() and not (out / PARTS_DIR).exists()
    assert meta["samples"] > 2 * 5 and meta["episodes"] == 2 and meta["sampling"]["every_n"] == 10
    from maniskill_tasks.slide_block import SlideBlockToColorTargetEnv

    assert meta["workspace_bounds"] == list(SlideBlockToColorTargetEnv.WORKSPACE_BOUNDS)
    assert meta["relational"] is True  # the block goes to the named target: SGRv2's grounding is on
    with h5py.File(out / keys.SAMPLES_FILE) as f:
        s = len(f[keys.STEP])
        assert s == meta["samples"]
        assert list(f.attrs[keys.ATTR_CAMERAS]) == list(CAMERAS)
        for cam in CAMERAS:
            assert f[keys.obs_key(cam, keys.RGB)].shape == (s, 128, 128, 3)
            assert f[keys.obs_key(cam, keys.RGB)].dtype == np.uint8
            assert f[keys.obs_key(cam, keys.RGB)].compression is not None
            depth = f[keys.obs_key(cam, keys.DEPTH)][:]
            assert depth.dtype == np.float32 and 0.05 < np.median(depth[depth > 0]) < 3.0  # metres
            assert f[keys.obs_key(cam, keys.INTRINSIC)].shape == (s, 3, 3)
            assert f[keys.obs_key(cam, keys.EXTRINSIC)].shape == (s, 3, 4)
        assert f[keys.PROPRIO].shape == (s, 4)
        for k, shape in (
            (keys.ACTION_POS, (s, 3)),
            (keys.ACTION_QUAT, (s, 4)),
            (keys.ACTION_ROT_BINS, (s, 3)),
            (keys.ACTION_OPEN, (s,)),
            (keys.ACTION_IGNORE_COLLISIONS, (s,)),
        ):
            assert f[k].shape == shape
        assert f[keys.ACTION_ROT_BINS][:].max() < 72
        # the instructed target's position, for the grounding loss: one square, fixed in an episode,
        # 0.15 m from the block's start
        ground = f[keys.GROUND_POS][:]
        assert ground.shape == (s, 3) and np.allclose(ground[:, 2], 0.001, atol=1e-4)
        for e in np.unique(f[keys.EPISODE_ID][:]):
            g = ground[f[keys.EPISODE_ID][:] == e]
            assert np.allclose(g, g[0], atol=1e-6)
        instr = f[keys.INSTRUCTION][0].decode()
        attr = f[keys.TARGET_ATTRIBUTE][0].decode()
        assert attr and attr in instr
        steps, eps = f[keys.STEP][:], f[keys.EPISODE_ID][:]
        # step 0 of every episode is a sample, labelled with the first planner keyframe (close gripper)
        log = json.loads((demo_root / "SlideBlockToColorTarget-v1" / "keyframes.json").read_text())
        seeds = f[keys.SEED][:]
        first = np.where(steps == 0)[0]
        assert len(first) == 2
        for i in first:
            target = log[str(seeds[i])][0]
            assert np.allclose(f[keys.ACTION_POS][i], target["pos"], atol=1e-6)
            assert f[keys.ACTION_OPEN][i] == target["gripper_open"] == 0
            assert f[keys.PROPRIO][i, keys.PROPRIO_TIMESTEP] == 1.0
            assert f[keys.PROPRIO][i, keys.PROPRIO_GRIPPER_OPEN] == 1.0
        assert len(np.unique(eps)) == 2


def test_resume_renders_only_missing_episodes(demo_root, dataset, tmp_path):
    full_out, full_meta = dataset
    out = tmp_path / "resumed"
    cfg = BuildConfig(str(demo_root / "SlideBlockToColorTarget-v1"), str(out))
    demo = load_demos(cfg.demos)
    (out / PARTS_DIR).mkdir(parents=True)
    (out / PARTS_DIR / PARTS_IDENTITY).write_text(json.dumps(build_identity(cfg)))
    _render_worker((demo, cfg, demo.episodes[:1]))  # as if the build was killed after one episode
    (out / PARTS_DIR / "ep000001.tmp").write_bytes(b"half-written")  # the episode in flight
    meta = build(cfg, progress=False)
    assert meta["resumed_episodes"] == 1
    assert meta["samples"] == full_meta["samples"]
    with h5py.File(out / keys.SAMPLES_FILE) as a, h5py.File(full_out / keys.SAMPLES_FILE) as b:
        for k in (keys.STEP, keys.ACTION_POS, keys.obs_key("front", keys.DEPTH)):
            assert np.allclose(a[k][:], b[k][:])


def test_parts_of_other_input_are_refused_not_mixed(demo_root, dataset, tmp_path):
    """An interrupted ReachShape build, then another task or camera size into the same --out: refused in one
    line (the parts untouched); the original command then finishes as if never interrupted."""
    full_out, full_meta = dataset
    out = tmp_path / "ds"
    reach = BuildConfig(str(demo_root / "ReachShape-v1"), str(out))
    (out / PARTS_DIR).mkdir(parents=True)
    (out / PARTS_DIR / PARTS_IDENTITY).write_text(json.dumps(build_identity(reach)))
    _render_worker((load_demos(reach.demos), reach, load_demos(reach.demos).episodes[:1]))
    before = sorted(p.name for p in (out / PARTS_DIR).iterdir())
    for args, needle in (
        (["--demos", str(demo_root / "SlideBlockToColorTarget-v1")], "demos_fingerprint"),
        (["--demos", str(demo_root / "ReachShape-v1"), "--camera-size", "64"], "camera_size: 128 -> 64"),
    ):
        res = _cli(*args, "--out", str(out))
        err = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(err) == 1 and needle in err[0] and "--overwrite" in err[0], res.stderr
        assert sorted(p.name for p in (out / PARTS_DIR).iterdir()) == before
        assert not (out / keys.SAMPLES_FILE).exists()
    meta = build(reach, progress=False)
    assert meta["resumed_episodes"] == 1 and meta["env_id"] == "ReachShape-v1"
    assert meta["relational"] is False  # the named shape is the one reached
    straight = build(BuildConfig(reach.demos, str(tmp_path / "straight")), progress=False)
    assert meta["samples"] == straight["samples"]
    with h5py.File(out / keys.SAMPLES_FILE) as a, h5py.File(tmp_path / "straight" / keys.SAMPLES_FILE) as b:
        assert list(a[keys.INSTRUCTION].asstr()[:]) == list(b[keys.INSTRUCTION].asstr()[:])
        assert np.array_equal(a[keys.obs_key("front", keys.RGB)][:], b[keys.obs_key("front", keys.RGB)][:])
    # --overwrite discards another build's parts
    slide = tmp_path / "ds2"
    shutil.copytree(out, slide)
    (slide / keys.SAMPLES_FILE).unlink()
    (slide / PARTS_DIR).mkdir()
    (slide / PARTS_DIR / PARTS_IDENTITY).write_text(json.dumps(build_identity(reach)))
    res = _cli("--demos", str(demo_root / "SlideBlockToColorTarget-v1"), "--out", str(slide), "--overwrite")
    assert res.returncode == 0, res.stderr
    assert json.loads((slide / keys.META_FILE).read_text())["samples"] == full_meta["samples"]
    for bad, needle in (
        (["--max-episodes", "0"], "--max-episodes 0"),
        (["--max-episodes", "-1"], "--max-episodes -1"),
    ):
        res = _cli("--demos", str(demo_root / "ReachShape-v1"), "--out", str(tmp_path / "x"), *bad)
        assert res.returncode == 2 and needle in res.stderr and not (tmp_path / "x").exists()


def _cli(*args):
    """``python -m demos.build_dataset ARGS`` in this process: its status and what it wrote to stderr
    (the real exit path, a process of its own, is the Ctrl-C test's)."""
    import contextlib
    import io
    from types import SimpleNamespace

    from demos import build_dataset

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            rc = build_dataset.main(list(args))
        except SystemExit as e:  # argparse
            rc = e.code
    return SimpleNamespace(returncode=rc, stderr=err.getvalue())


@pytest.mark.parametrize("kind", ["missing", "truncated", "foreign", "other_robot"])
def test_bad_input_one_line_no_partial_dataset(demo_root, tmp_path, kind):
    src = tmp_path / "demos" / "SlideBlockToColorTarget-v1"
    shutil.copytree(demo_root / "SlideBlockToColorTarget-v1", src)
    h5 = src / "trajectories.h5"
    if kind == "missing":
        h5.unlink()
    elif kind == "truncated":
        data = h5.read_bytes()
        h5.write_bytes(data[: len(data) // 3])
    elif kind == "foreign":
        h5.unlink()
        with h5py.File(h5, "w") as f:
            f["images"] = np.zeros((2, 4))
    else:  # recorded with ManiSkill's panda_wristcam (this project before its box-camera agent)
        with h5py.File(h5, "a") as f:
            for traj in f.values():
                arts = traj["env_states/articulations"]
                arts.move(ROBOT_UID, "panda_wristcam")
    out = tmp_path / "ds"
    res = _cli("--demos", str(src), "--out", str(out))
    assert res.returncode != 0
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and "trajectories.h5" in err[0] and "Traceback" not in res.stderr, res.stderr
    assert not out.exists()


@pytest.mark.e2e
def test_inspect_prints_count_first_and_writes_sheet(dataset, tmp_path):
    out, meta = dataset
    sheet = tmp_path / "sheet.png"
    res = subprocess.run(
        [sys.executable, "-m", "demos.inspect", str(out), "--out", str(sheet)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[0] == f"samples: {meta['samples']}"
    assert sheet.stat().st_size > 10_000


def test_inspect_bad_arguments_one_line(dataset, tmp_path, capsys):
    from demos.inspect import main

    out, _ = dataset
    for args, needle in (
        (["--samples", "0"], "--samples 0"),
        (["--out", str(tmp_path / "dir")], "ending in .png"),
        (["--out", str(tmp_path / "missing" / "s.png")], "does not exist"),
    ):
        assert main([str(out), *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err
    assert not list(tmp_path.iterdir())


def _children(pid: int) -> list[str]:
    try:
        return open(f"/proc/{pid}/task/{pid}/children").read().split()
    except OSError:
        return []


@pytest.mark.e2e
@pytest.mark.parametrize("workers", [1, 2])
def test_ctrl_c_leaves_finished_parts_only_and_the_rerun_builds_the_same_dataset(
    demo_root, dataset, tmp_path, interrupter, workers
):
    """Ctrl-C: status 130, one line, no half-written part or samples file; the rerun resumes and gives
    the uninterrupted build's samples."""
    import time

    full_out, _ = dataset
    out = tmp_path / "ds"
    parts = out / PARTS_DIR
    cmd = [sys.executable, "-m", "demos.build_dataset", "--demos", str(demo_root / "SlideBlockToColorTarget-v1")]
    cmd += ["--out", str(out), "--workers", str(workers)]
    started = []

    def ready():
        if workers == 1:
            return bool(list(parts.glob("ep*.h5")))
        if len(_children(proc_pid[0])) >= 2 and not started:
            started.append(time.time())
        return bool(started) and time.time() - started[0] > 3  # the workers are rendering

    proc_pid = []
    real_popen = subprocess.Popen

    class Popen(real_popen):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            proc_pid.append(self.pid)

    subprocess.Popen = Popen
    try:
        rc, _, err = interrupter.run(cmd, ready)
    finally:
        subprocess.Popen = real_popen
    interrupter.assert_interrupted(rc, err, "demos.build_dataset")
    assert sorted(p.name for p in out.iterdir()) == [".lock", PARTS_DIR]  # the lock file stays for the next writer
    assert all(p.name == PARTS_IDENTITY or p.name.endswith(".h5") for p in parts.iterdir()), list(parts.iterdir())
    for p in parts.glob("*.h5"):
        with h5py.File(p) as f:  # every part left is complete
            assert len(f[keys.STEP]) > 0
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    with h5py.File(out / keys.SAMPLES_FILE) as a, h5py.File(full_out / keys.SAMPLES_FILE) as b:
        assert sorted(a) == sorted(b)
        for k in (keys.STEP, keys.SEED, keys.ACTION_POS, keys.obs_key("front", keys.RGB)):
            assert np.array_equal(a[k][:], b[k][:])


def test_one_writer_a_finished_rerun_does_nothing_and_other_input_is_refused(demo_root, dataset, tmp_path):
    from sgr.utils.paths import run_lock

    full_out, full_meta = dataset
    out = tmp_path / "ds"
    shutil.copytree(full_out, out)
    src = ["--demos", str(demo_root / "SlideBlockToColorTarget-v1"), "--out", str(out)]

    def stamp_of(d):  # the dataset's files (the lock file records each writer's pid)
        return {p.name: p.stat().st_mtime_ns for p in d.iterdir() if p.name != ".lock"}

    stamp = stamp_of(out)
    with run_lock(out):  # another build writing into it
        res = _cli(*src)
    err = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(err) == 1 and f"--out {out} is in use by another process" in err[0], err
    res = _cli(*src, "--workers", "2")  # the same input (workers change nothing): finished, nothing done
    assert res.returncode == 0 and res.stderr == ""
    assert stamp_of(out) == stamp
    for extra, needle in (
        (["--every-n", "5"], "every_n: 10 -> 5"),
        (["--max-episodes", "1"], "max_episodes: None -> 1"),
        (["--demos", str(demo_root / "ReachShape-v1")], "demos: "),
    ):
        res = _cli(*src, *extra)
        err = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(err) == 1 and needle in err[0] and "--overwrite" in err[0], err
    assert stamp_of(out) == stamp
    # a dataset of an earlier version (no identity in meta.json) is judged by what its config says
    meta = json.loads((out / keys.META_FILE).read_text())
    del meta["identity"]
    (out / keys.META_FILE).write_text(json.dumps(meta))
    assert _cli(*src).returncode == 0
    res = _cli(*src, "--camera-size", "64")
    assert res.returncode == 2 and "camera_size: 128 -> 64" in res.stderr
    (out / keys.META_FILE).unlink()  # a samples.h5 no finished build describes
    res = _cli(*src)
    assert res.returncode == 2 and f"without a readable {keys.META_FILE}" in res.stderr
    (out / "points-x.npy").write_bytes(b"a cache of the old samples")
    res = _cli(*src, "--max-episodes", "1", "--overwrite")  # replaces the dataset and its caches
    assert res.returncode == 0, res.stderr
    assert json.loads((out / keys.META_FILE).read_text())["episodes"] == 1
    assert sorted(p.name for p in out.iterdir()) == [".lock", keys.META_FILE, keys.SAMPLES_FILE]


@pytest.mark.parametrize("where", ["/proc/sgr-dataset", ""])
def test_an_out_that_cannot_be_written_is_one_line(demo_root, where):
    res = _cli("--demos", str(demo_root / "SlideBlockToColorTarget-v1"), "--out", where)
    err = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(err) == 1 and "Traceback" not in res.stderr and "--out" in err[0], err
