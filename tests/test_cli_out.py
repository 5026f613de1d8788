"""Every command's output option, given a path it cannot write: exit status 2, one line, nothing written.

Directory outputs (generate, build_dataset, export_lerobot, train, protocol, video) refuse an existing file and a
path under a file; file outputs (inspect, bench, leaderboard, contact sheet) refuse a directory and a
missing parent directory."""

import importlib
import json

import pytest


@pytest.fixture
def paths(tmp_path):
    (tmp_path / "file").write_text("x")
    (tmp_path / "dir.png").mkdir()
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "protocol.json").write_text("{}")
    (tmp_path / "run" / "results.json").write_text(json.dumps({"task": "ReachShape-v1", "methods": {}}))
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "samples.h5").write_text("")
    from sgr.data.synthetic import write_synthetic_dataset

    write_synthetic_dataset(tmp_path / "synth", 2, image_size=(32, 32), seed=0)
    return tmp_path


CASES = [
    ("demos.generate", ["--task", "ReachShape", "--out", "{file}"], "is a file"),
    ("demos.build_dataset", ["--demos", "{tmp}", "--out", "{file}"], "is a file"),
    ("demos.export_lerobot", ["--demos", "{tmp}", "--out", "{file}"], "is a file"),
    ("demos.export_lerobot", ["--demos", "{tmp}", "--out", "{file}/lerobot"], "is not a directory"),
    ("sgr.train", ["--dataset", "{tmp}/synth", "--out", "{file}"], "is a file"),
    ("eval.protocol", ["--task", "ReachShape", "--out", "{file}"], "is a file"),
    ("demos.video", ["--task", "ReachShape", "--out", "{file}"], "is a file"),
    ("demos.video", ["--task", "ReachShape", "--out", "{file}/videos"], "cannot create"),
    ("demos.inspect", ["{tmp}/ds", "--out", "{tmp}/dir.png"], "is a directory"),
    ("eval.bench", ["--run", "{tmp}/run", "--method", "sgr", "--out", "{tmp}/dir.png"], "is a directory"),
    ("eval.bench", ["--run", "{tmp}/run", "--method", "sgr", "--out", "{tmp}/no/b.json"], "does not exist"),
    ("eval.leaderboard", ["{tmp}/run", "--out", "{tmp}/dir.png"], "is a directory"),
    ("eval.leaderboard", ["{tmp}/run", "--plot", "{file}/s.png"], "is not a directory"),
    ("maniskill_tasks.contact_sheet", ["--out", "{tmp}/dir.png"], "PNG file"),
]


@pytest.mark.parametrize("module,args,needle", CASES, ids=[f"{m}:{a[-1]}" for m, a, _ in CASES])
def test_unwritable_out_is_one_line_and_status_2(paths, capsys, module, args, needle):
    argv = [a.format(tmp=paths, file=paths / "file") for a in args]
    before = sorted(p.relative_to(paths) for p in paths.rglob("*"))
    rc = importlib.import_module(module).main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "--out" in err[0] or "--plot" in err[0], err
    if needle:
        assert needle in err[0], err
    assert sorted(p.relative_to(paths) for p in paths.rglob("*")) == before  # nothing written


UNWRITABLE = [
    ("demos.generate", ["--task", "ReachShape", "--out", "{ro}/demos"]),
    ("demos.build_dataset", ["--demos", "{tmp}", "--out", "{ro}/ds"]),
    ("sgr.train", ["--dataset", "{tmp}/synth", "--out", "{ro}/run"]),
    ("eval.protocol", ["--task", "ReachShape", "--out", "{ro}/run"]),
]


@pytest.mark.parametrize("module,args", UNWRITABLE, ids=[m for m, _ in UNWRITABLE])
def test_an_out_under_a_directory_it_cannot_write_is_one_line(paths, capsys, monkeypatch, module, args):
    """As a user without write permission meets it (the tests run as root, who has it: the file
    system's refusal is simulated): one line, exit 2, nothing written."""
    import os
    from pathlib import Path

    ro = paths / "ro"
    ro.mkdir()
    mkdir = Path.mkdir

    def refuse(self, *a, **k):
        if ro in (self, *self.parents):
            raise PermissionError(13, "Permission denied", str(self))
        return mkdir(self, *a, **k)

    monkeypatch.setattr(Path, "mkdir", refuse)
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **k: False if Path(p) == ro else real_access(p, mode, **k))
    argv = [a.format(tmp=paths, ro=ro) for a in args]
    rc = importlib.import_module(module).main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(ro) in err[0], err
    assert not list(ro.iterdir())


def test_out_of_range_sizes_and_a_torn_trajectory_are_one_line(paths, capsys):
    from demos import build_dataset, replay
    from sgr import train

    cases = [
        (
            build_dataset,
            ["--demos", str(paths), "--out", str(paths / "big"), "--camera-size", "100000"],
            "--camera-size 100000: must be in [16, 1024]",
        ),
        (
            train,
            ["--dataset", str(paths / "synth"), "--out", str(paths / "pts"), "--points", "100000000"],
            "--points 100000000: more than the",
        ),
    ]
    (paths / "torn.h5").write_bytes(b"\x89HDF\r\n")
    cases.append((replay, ["--traj-path", str(paths / "torn.h5")], "not a readable HDF5 file"))
    for module, argv, needle in cases:
        assert module.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err
    assert not (paths / "big").exists() and not (paths / "pts").exists()
