"""The smoke protocol end to end: train, select, score, resume after a kill, workers, Ray."""

import json
import math
import shutil
import signal
import statistics
import subprocess
import sys
import time
from dataclasses import replace

import pytest

from eval.protocol import PRESETS, Protocol, Runner, load_episodes
from eval.protocol.records import _recorded_options

pytestmark = pytest.mark.render
TASK = "ReachShape-v1"


def _keys(recs):
    return [(r["method"], r["seed"], r["checkpoint"], r["split"], r["episode_seed"], r["phase"]) for r in recs]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("proto") / "run"
    results = Protocol(TASK, ["sgr"], PRESETS["smoke"], run, Runner("local", 1, None), progress=False).execute()
    return run, results


def _fresh_copy(run, dst, keep=lambda r: False):
    """A copy of ``run`` (demos, data, training) keeping only the episode records ``keep`` accepts."""
    shutil.copytree(run, dst)
    recs = [r for r in load_episodes(run / "episodes.jsonl") if keep(r)]
    (dst / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    for name in ("results.json", "leaderboard.md"):
        (dst / name).unlink()
    return dst


def test_smoke_protocol_outputs(smoke_run):
    run, results = smoke_run
    p = PRESETS["smoke"]
    recs = load_episodes(run / "episodes.jsonl")
    n_select = p.last_k * p.select_episodes
    n_final = p.top_k * 2 * p.final_episodes  # seen and unseen
    n_oracle = 2 * p.final_episodes  # the planner's keyframes on the same final episodes
    assert len(recs) == n_select + n_final + n_oracle and len(set(_keys(recs))) == len(recs)
    oracle = [r for r in recs if r["method"] == "oracle"]
    assert len(oracle) == n_oracle and all(r["phase"] == "final" for r in oracle)
    assert sorted(r["episode_seed"] for r in oracle) == sorted(
        r["episode_seed"] for r in recs if r["method"] == "sgr" and r["phase"] == "final"
    )
    assert results["methods"]["oracle"]["splits"]["seen"]["mean"] == 100.0  # the planner solves its seeds
    # a wild untrained policy turns the wrist camera to views past int16 millimetres: no return, not an error
    assert not [r for r in recs if r["error"] or "ObservationError" in (r["failure_reason"] or "")]
    assert "| oracle |" in (run / "leaderboard.md").read_text()
    for r in recs:
        assert set(r) >= {
            "method",
            "seed",
            "checkpoint",
            "split",
            "episode_seed",
            "success",
            "decisions",
            "failure_reason",
            "seconds",
            "cpu_seconds",
        }
    proto = json.loads((run / "protocol.json").read_text())
    demo_lo, demo_hi = proto["demo_seeds"]
    assert all(not demo_lo <= r["episode_seed"] < demo_hi for r in recs)  # evaluation seeds are not demo seeds
    assert set(results["methods"]["sgr"]["splits"]) == {"seen", "unseen"}
    assert (run / "leaderboard.md").read_text().startswith("| method |")
    assert (run / "success.png").exists() and (run / "checkpoints.png").exists()
    on_disk = json.loads((run / "results.json").read_text())
    assert 0.0 <= on_disk["methods"]["sgr"]["splits"]["seen"]["mean"] <= 100.0
    # where the time went: every phase the run passed through, adding up to (under) its seconds
    phases = on_disk["phases"]
    expected = {"demos", "dataset rendering", "point cache", "feature cache", "training sgr seed 0"}
    assert expected | {"selection episodes", "final episodes"} == set(phases), phases
    assert all(v >= 0 for v in phases.values()) and sum(phases.values()) <= on_disk["seconds"] + 0.5
    assert phases["final episodes"] > 0 and phases["training sgr seed 0"] > 0


@pytest.mark.e2e
@pytest.mark.parametrize("sig", ["SIGKILL", pytest.param("SIGINT", marks=pytest.mark.readme)])
def test_killed_protocol_resumes_without_repeating_episodes(smoke_run, tmp_path, interrupter, sig):
    """Killed, or Ctrl-C (status 130, one line, no traceback): the rerun skips the recorded episodes."""
    run, _ = smoke_run
    dst = _fresh_copy(run, tmp_path / "run")
    cmd = [
        sys.executable,
        "-m",
        "eval.protocol",
        "--task",
        "ReachShape",
        "--methods",
        "sgr",
        "--preset",
        "smoke",
        "--out",
        str(dst),
    ]
    if sig == "SIGINT":
        rc, _, err = interrupter.run(cmd, lambda: len(load_episodes(dst / "episodes.jsonl")) >= 1)
        interrupter.assert_interrupted(rc, err, "eval.protocol")
        assert not [p for p in dst.rglob("*") if "tmp" in p.name or p.name.endswith(".partial")]
    else:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 300
        while time.time() < deadline and len(load_episodes(dst / "episodes.jsonl")) < 1:
            time.sleep(0.5)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    before = load_episodes(dst / "episodes.jsonl")
    assert 1 <= len(before) < len(load_episodes(run / "episodes.jsonl")), "kill came too late to test resume"
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    after = load_episodes(dst / "episodes.jsonl")
    assert after[: len(before)] == before
    assert len(set(_keys(after))) == len(after) == len(load_episodes(run / "episodes.jsonl"))


class Scripted(Runner):
    """Answers every episode at once with the record ``outcome(unit)`` gives (no simulator)."""

    def __init__(self, outcome):
        super().__init__("local", 1, None)
        self.outcome, self.asked = outcome, []

    def map(self, units, *args, **kwargs):
        from dataclasses import asdict

        for u in units:
            self.asked.append(u)
            yield {
                **asdict(u),
                "decisions": 1,
                "failure_reason": None,
                "seconds": 0.1,
                "cpu_seconds": 0.1,
                **self.outcome(u),
            }


def test_an_episode_lost_to_an_error_counts_apart_and_runs_again(smoke_run, tmp_path):
    """An ``error`` record (the observation path, not the policy) is in no rate, counted apart on the
    leaderboard, and run again on the next rerun, whose record then counts."""
    run, _ = smoke_run
    dst = _fresh_copy(run, tmp_path / "run", keep=lambda r: True)
    recs = load_episodes(dst / "episodes.jsonl")
    lost = next(
        i for i, r in enumerate(recs) if r["method"] == "sgr" and r["phase"] == "final" and r["split"] == "seen"
    )
    recs[lost] = {**recs[lost], "success": False, "failure_reason": None, "error": "ObservationError at decision 1: x"}
    (dst / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))

    again = Scripted(lambda u: {"success": False, "error": "RuntimeError at decision 1: the renderer lost its device"})
    results = Protocol(TASK, ["sgr"], PRESETS["smoke"], dst, again, progress=False).execute()
    assert [u.key for u in again.asked] == [_keys([recs[lost]])[0]]  # only the lost episode runs again
    sgr = results["methods"]["sgr"]
    assert sgr["errors"] == 1 and "RuntimeError" not in sgr["failure_reasons"]
    assert math.isnan(sgr["splits"]["seen"]["mean"])  # the smoke preset's one seen final episode: no rate
    board = (dst / "leaderboard.md").read_text()
    assert board.splitlines()[0].endswith("| errors |") and "| sgr |" in board
    assert [ln for ln in board.splitlines() if ln.startswith("| sgr |")][0].endswith("| 1 |")

    fixed = Scripted(lambda u: {"success": True, "error": None})
    results = Protocol(TASK, ["sgr"], PRESETS["smoke"], dst, fixed, progress=False).execute()
    assert len(fixed.asked) == 1 and results["methods"]["sgr"]["errors"] == 0
    assert results["methods"]["sgr"]["splits"]["seen"]["mean"] == 100.0  # the rerun's success counts
    assert len(load_episodes(dst / "episodes.jsonl")) == len(recs) + 2  # every record kept, the last one counts


def test_a_copied_run_resumes_where_it_lies(smoke_run, tmp_path):
    """``cp -r RUN RUN2``, one checkpoint deleted: the protocol on RUN2 trains it again from the
    copy's own dataset (the training identity compares datasets by content, not by path)."""
    from eval.protocol import train_dir
    from sgr.checkpoint import checkpoint_paths

    run, _ = smoke_run
    dst = _fresh_copy(run, tmp_path / "run2", keep=lambda r: True)
    ckpts = checkpoint_paths(train_dir(dst, "sgr", 0))
    ckpts[-1][1].unlink()
    Protocol(
        TASK, ["sgr"], PRESETS["smoke"], dst, Scripted(lambda u: {"success": True, "error": None}), progress=False
    ).execute()
    assert [s for s, _ in checkpoint_paths(train_dir(dst, "sgr", 0))] == [s for s, _ in ckpts]
    saved = json.loads((train_dir(dst, "sgr", 0) / "config.json").read_text())
    assert saved["data"]["datasets"] == [str(dst / "data" / TASK)]


def test_a_second_protocol_on_the_same_out_is_refused(tmp_path, capsys):
    from eval.protocol import main
    from sgr.utils.paths import run_lock

    run = tmp_path / "run"
    with run_lock(run):
        rc = main(["--task", "ReachShape", "--preset", "smoke", "--methods", "sgr", "--out", str(run)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"--out {run} is in use by another process" in err[0], err
    assert [p.name for p in run.iterdir()] == [".lock"]  # nothing written


@pytest.mark.parametrize("seeds, needle", [(["0", "0"], "a seed given twice"), (["-1"], "a training seed is >= 0")])
def test_duplicate_and_negative_seeds_are_refused_before_any_demo(tmp_path, capsys, seeds, needle):
    from eval.protocol import main

    run = tmp_path / "run"
    rc = main(["--task", "ReachShape", "--preset", "smoke", "--methods", "sgr", "--seeds", *seeds, "--out", str(run)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0], err
    assert not run.exists()


def test_a_negative_loss_weight_is_refused_before_any_demo(tmp_path, capsys):
    from eval.protocol import main

    run = tmp_path / "run"
    with pytest.raises(SystemExit) as e:  # argparse: usage and one error line, exit 2
        main(["--task", "ReachShape", "--preset", "smoke", "--methods", "sgrv2", "--loss-rot", "-1", "--out", str(run)])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--loss-rot: invalid non-negative number value: '-1'" in err, err
    assert not run.exists()  # no demos recorded, nothing written


def test_a_torn_episode_record_is_set_aside_and_its_episode_runs_once_more(smoke_run, tmp_path, capsys):
    run, _ = smoke_run
    dst = _fresh_copy(run, tmp_path / "run", keep=lambda r: True)
    text = (dst / "episodes.jsonl").read_text()
    last = json.loads(text.splitlines()[-1])
    (dst / "episodes.jsonl").write_text(text[: len(text) - 20])  # killed mid-write
    again = Scripted(lambda u: {"success": True, "error": None})
    Protocol(TASK, ["sgr"], PRESETS["smoke"], dst, again, progress=False).execute()
    assert [u.key for u in again.asked] == _keys([last])
    recs = load_episodes(dst / "episodes.jsonl")
    assert len(recs) == len(text.splitlines()) and _keys(recs)[-1] == _keys([last])[0]
    assert (dst / "episodes.jsonl.torn").exists() and "cut short" in capsys.readouterr().err


@pytest.mark.e2e
@pytest.mark.parametrize("executor", ["local", "ray"])
def test_two_workers(smoke_run, tmp_path, executor):
    run, _ = smoke_run
    dst = _fresh_copy(run, tmp_path / "run", keep=lambda r: r["phase"] == "select")
    Protocol(TASK, ["sgr"], PRESETS["smoke"], dst, Runner(executor, 2, None), progress=False).execute()
    recs = load_episodes(dst / "episodes.jsonl")
    assert len(set(_keys(recs))) == len(recs) == len(load_episodes(run / "episodes.jsonl"))
    assert {r["phase"] for r in recs} == {"select", "final"}


def test_bench_measures_the_policy_in_each_precision_taking_turns(smoke_run, tmp_path, capsys):
    import os

    from eval import bench
    from eval.protocol.executor import PRECISION_ENV

    run, _ = smoke_run
    out = tmp_path / "bench.json"
    args = ["--run", str(run), "--episodes", "1", "--workers", "1", "--precision", "fp32", "bf16", "--out", str(out)]
    assert bench.main(args) == 0
    figures = json.loads(out.read_text())
    assert [(r["precision"], r["workers"]) for r in figures["measurements"]] == [("fp32", 1), ("bf16", 1)]
    assert [m["precision"] for m in figures["medians"]] == ["fp32", "bf16"]
    assert PRECISION_ENV not in os.environ  # set only while its measurement runs
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("fp32, workers 1:") and lines[1].startswith("bf16, workers 1:")


@pytest.mark.e2e
def test_bench_measures_each_worker_count_without_touching_the_run(smoke_run, tmp_path, capsys):
    from eval import bench
    from eval.protocol import executor

    run, _ = smoke_run
    before = (run / "episodes.jsonl").read_text()
    out = tmp_path / "bench.json"
    assert (
        bench.main(["--run", str(run), "--episodes", "2", "--workers", "1", "2", "--repeats", "2", "--out", str(out)])
        == 0
    )
    figures = json.loads(out.read_text())
    rows, med = figures["measurements"], figures["medians"]
    assert [(r["workers"], r["repeat"]) for r in rows] == [
        (1, 0),
        (2, 0),
        (1, 1),
        (2, 1),
    ]  # counts take turns
    assert all(r["episodes"] == 2 and r["episodes_per_minute"] > 0 and r["cores_per_episode"] > 0 for r in rows)
    assert [m["workers"] for m in med] == [1, 2] and med[0]["speedup"] == 1.0
    assert med[1]["episodes_per_minute"] == round(statistics.median(r["episodes_per_minute"] for r in rows[1::2]), 2)
    assert med[1]["speedup"] == round(med[1]["episodes_per_minute"] / med[0]["episodes_per_minute"], 2)
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 6 and lines[1].startswith("workers 2: 2 episodes in")
    assert lines[5].startswith("median of 2, workers 2:")
    assert (run / "episodes.jsonl").read_text() == before
    executor._CACHE.clear()
    assert (
        bench.main(["--run", str(run), "--episodes", "1", "--workers", "1", "--threads", "1", "--out", str(out)]) == 0
    )
    assert json.loads(out.read_text())["measurements"][0]["threads"] == 1
    assert not executor._CACHE  # with --threads even one worker ran in a pool process, not here


def test_bench_refuses_what_it_cannot_measure_in_one_line(smoke_run, tmp_path, capsys):
    from eval import bench, protocol

    run, _ = smoke_run
    assert bench.main(["--run", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no protocol.json" in err[0]
    # an sgr checkpoint in the pointnext-lfs directory is not benchmarked as pointnext-lfs
    mixed = tmp_path / "mixed"
    shutil.copytree(run, mixed)
    shutil.copytree(protocol.train_dir(mixed, "sgr", 0), protocol.train_dir(mixed, "pointnext-lfs", 0))
    assert bench.main(["--run", str(mixed), "--method", "pointnext-lfs", "--episodes", "1", "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a 'sgr' checkpoint, not 'pointnext-lfs'" in err[0]


def test_preset_overrides_are_validated(capsys):
    from eval.protocol import main

    assert main(["--task", "ReachShape", "--iters", "3", "--save-every", "2", "--out", "/nonexistent/x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fewer than last_k=2 checkpoints" in err[0]


def test_yaw_and_colour_drop_reach_the_trainer_and_are_validated(tmp_path, monkeypatch, capsys):
    from dataclasses import replace

    from eval.protocol import ensure_trained, main
    from sgr import train as trainer

    seen = []
    monkeypatch.setattr(trainer, "run", lambda args: seen.append(args) or {})
    for yaw, drop in ((None, None), (30.0, 0.0)):
        p = replace(PRESETS["smoke"], yaw_deg=yaw, color_drop=drop)
        ensure_trained(tmp_path, [tmp_path / "ds"], "sgr", 0, p, "cpu", ["front"])
        args = seen.pop()
        assert isinstance(args, trainer.TrainArgs) and (args.yaw, args.color_drop) == (yaw, drop)
        assert (args.method, args.preset, args.iters, args.cameras) == (
            "sgr",
            "smoke",
            PRESETS["smoke"].iters,
            ("front",),
        )
    # options beyond the preset reach the trainer as fields; a trainer error names the run
    ensure_trained(tmp_path, [tmp_path / "ds"], "sgrv2", 0, PRESETS["smoke"], "cpu", ["front"], {"grounding": "on"})
    assert seen.pop().grounding == "on"
    ensure_trained(tmp_path, [tmp_path / "ds"], "sgr", 0, PRESETS["smoke"], "cpu", ["front"], {"feat_drop": 0.5})
    assert seen.pop().feat_drop == 0.5
    # --no-progress silences the trainer's bars too
    for progress in (True, False):
        ensure_trained(tmp_path, [tmp_path / "ds"], "sgr", 0, PRESETS["smoke"], "cpu", ["front"], progress=progress)
        assert seen.pop().no_progress is (not progress)

    def refuse(args):
        raise trainer.UserError("the dataset has no samples")

    monkeypatch.setattr(trainer, "run", refuse)
    with pytest.raises(RuntimeError, match="training sgr seed 0 failed: the dataset has no samples"):
        ensure_trained(tmp_path, [tmp_path / "ds"], "sgr", 0, PRESETS["smoke"], "cpu", ["front"])
    assert main(["--task", "ReachShape", "--yaw", "200", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "yaw_deg=200.0" in err[0] and not (tmp_path / "x").exists()
    assert main(["--task", "ReachShape", "--color-drop", "1.5", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "color_drop=1.5" in err[0] and not (tmp_path / "x").exists()
    bad_drops = {
        ("sgr", "1.5"): "--feat-drop 1.5: must be a probability in [0, 1]",
        ("pointnext-lfs", "0.5"): "--feat-drop: pointnext-lfs has no semantic branch to drop; run it without the flag",
    }
    for (method, p), message in bad_drops.items():
        argv = ["--task", "ReachShape", "--methods", method, "--feat-drop", p, "--out", str(tmp_path / "x")]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"eval.protocol: {message}"] and not (tmp_path / "x").exists()


def test_an_out_of_another_task_or_preset_is_refused(smoke_run, tmp_path, capsys):
    """The same --out with another task (or preset value) gives one line and touches nothing."""
    from eval.protocol import main

    run = _fresh_copy(smoke_run[0], tmp_path / "run", keep=lambda r: True)

    def stamps():  # every file but the lock, which each command takes
        return {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.name != ".lock"}

    before = stamps()
    for extra, needle in (
        (["--task", "ReachTarget"], "env_id: 'ReachShape-v1' -> 'ReachTarget-v1'"),
        (["--task", "ReachShape", "--final-episodes", "3"], "final_episodes: 1 -> 3"),
        (["--task", "ReachShape", "--obstacles", "scene"], "obstacles: 'robot' -> 'scene'"),
        (["--task", "ReachShape", "--grounding", "on"], "'grounding': 'auto'} -> {'grounding': 'on'}"),
    ):
        assert main([*extra, "--preset", "smoke", "--methods", "sgr", "--out", str(run)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0] and "--overwrite" in err[0], err
    assert stamps() == before
    # a run recorded before --obstacles existed planned around the robot only: it resumes as that
    meta = json.loads((run / "protocol.json").read_text())
    assert meta.pop("obstacles") == "robot"
    (run / "protocol.json").write_text(json.dumps(meta))
    proto = Protocol(TASK, ["sgr"], PRESETS["smoke"], run, Runner("local", 1, None), progress=False)
    assert proto.check_identity() == []
    assert Protocol(TASK, ["sgr"], PRESETS["smoke"], run, Runner("local", 1, None), obstacles="scene").check_identity()
    # one recorded before --grounding auto became the default recorded no grounding unless it was
    # on: it trained without the attention, which is what auto is on ReachShape, so it resumes;
    # on a relational task auto is on, so there it reads as off
    assert meta["train_options"].pop("grounding") == "auto"
    (run / "protocol.json").write_text(json.dumps(meta))
    assert (
        Protocol(TASK, ["sgr"], PRESETS["smoke"], run, Runner("local", 1, None), progress=False).check_identity() == []
    )
    on = dict(progress=False, train_options={"grounding": "on"})
    assert Protocol(TASK, ["sgr"], PRESETS["smoke"], run, Runner("local", 1, None), **on).check_identity()
    # one recorded when the rotation weight was a training option resumes as the preset's field
    meta["train_options"]["loss_rot"] = 10.0
    meta["preset"].pop("loss_rot")
    (run / "protocol.json").write_text(json.dumps(meta))
    heavy = replace(PRESETS["smoke"], loss_rot=10.0)
    assert Protocol(TASK, ["sgr"], heavy, run, Runner("local", 1, None), progress=False).check_identity() == []
    assert Protocol(TASK, ["sgr"], PRESETS["smoke"], run, Runner("local", 1, None)).check_identity()
    assert _recorded_options({}, "SlideBlockToColorTarget-v1") == {"grounding": "off"}
    assert _recorded_options({"grounding": "on"}, "SlideBlockToColorTarget-v1") == {"grounding": "on"}
    assert all(r["task"] == TASK for r in load_episodes(smoke_run[0] / "episodes.jsonl"))
    (tmp_path / "f").write_text("")
    assert main(["--task", "ReachShape", "--preset", "smoke", "--out", str(tmp_path / "f")]) == 2
    assert "is a file" in capsys.readouterr().err


def test_missing_weights_and_encoders_fail_before_any_demo(tmp_path, capsys):
    from eval.protocol import main

    out = tmp_path / "run"
    for extra, needle in (
        (["--methods", "r3m"], "--weights PATH"),
        (["--methods", "r3m", "--weights", str(tmp_path / "no.pt")], "does not exist"),
        (
            ["--methods", "sgr", "--encoder", "clip-rn50", "--clip-weights", str(tmp_path / "no.pt")],
            "does not exist",
        ),
        (["--methods", "sgr", "--encoder", "nope"], "--encoder 'nope'"),
        (["--methods", "sgr", "--clip-weights", str(tmp_path / "w.pt")], "--encoder clip-rn50"),
    ):
        assert main(["--task", "ReachShape", "--preset", "smoke", "--out", str(out), *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err
        assert not out.exists()


def test_a_method_added_to_a_run_keeps_the_others_in_its_results(smoke_run, tmp_path):
    """The oracle added to a run without one (``--methods oracle``, the same ``--out``): results.json
    holds both, and the trained method's episodes are read, not played again."""
    from eval.protocol import main

    run, _ = smoke_run
    dst = _fresh_copy(run, tmp_path / "run", keep=lambda r: r["method"] != "oracle")
    before = load_episodes(dst / "episodes.jsonl")
    argv = ["--task", TASK, "--methods", "oracle", "--preset", "smoke", "--out", str(dst)]
    assert main(argv) == 0
    results = json.loads((dst / "results.json").read_text())
    assert sorted(results["methods"]) == ["oracle", "sgr"]
    after = load_episodes(dst / "episodes.jsonl")
    assert [r for r in after if r["method"] == "sgr"] == before
    assert json.loads((dst / "protocol.json").read_text())["methods"] == ["sgr"]
    assert main([*argv[:-2], "--methods", "sgr", "--no-oracle", "--out", str(dst)]) == 0  # the oracle stays
    assert sorted(json.loads((dst / "results.json").read_text())["methods"]) == ["oracle", "sgr"]
    assert load_episodes(dst / "episodes.jsonl") == after


def test_the_oracle_alone_records_no_demos_and_no_training(tmp_path, capsys):
    from eval.protocol import main

    run = tmp_path / "oracle"
    assert main(["--task", "ReachTarget", "--methods", "oracle", "--preset", "smoke", "--out", str(run)]) == 0
    assert not (run / "data").exists() and not (run / "demos").exists() and not (run / "train").exists()
    recs = load_episodes(run / "episodes.jsonl")
    assert {r["method"] for r in recs} == {"oracle"} and len(recs) == 2  # one final episode a split
    results = json.loads((run / "results.json").read_text())
    assert list(results["methods"]) == ["oracle"]
    capsys.readouterr()
    for argv in (["--methods", "oracle", "sgr"], ["--methods", "oracle", "--no-oracle"]):
        assert main(["--task", "ReachTarget", "--preset", "smoke", "--out", str(tmp_path / "x"), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--methods oracle alone" in err[0]


def test_the_fit_preset_scores_the_training_scenes_and_is_validated():
    fit = PRESETS["fit"]
    assert fit.scenes == "demos" and fit.final_episodes == fit.demos == 16
    with pytest.raises(ValueError, match="must not exceed demos"):
        replace(fit, final_episodes=17)
    with pytest.raises(ValueError, match="scenes='nope'"):
        replace(fit, scenes="nope")


@pytest.mark.e2e
def test_a_fit_run_scores_exactly_the_demonstrated_scenes(tmp_path):
    from eval.protocol import main

    run = tmp_path / "fit"
    argv = ["--task", "ReachTarget", "--preset", "fit", "--methods", "sgr", "--demos", "3", "--final-episodes", "3"]
    assert main([*argv, "--iters", "2", "--save-every", "2", "--out", str(run)]) == 0
    demo_seeds = json.loads((run / "demos" / "ReachTarget-v1" / "summary.json").read_text())["seeds"]
    recs = load_episodes(run / "episodes.jsonl")
    assert sorted(r["episode_seed"] for r in recs if r["phase"] == "final" and r["method"] == "sgr") == demo_seeds
    assert {r["split"] for r in recs} == {"seen"}  # the training scenes are seen-split scenes
    assert json.loads((run / "results.json").read_text())["splits"] == ["seen"]


@pytest.mark.slow  # 4 demos, 400 steps of sgr at its cpu size, 4 closed-loop episodes: minutes on two cores
def test_a_baseline_fits_its_training_scenes_closed_loop_at_a_tiny_size(tmp_path):
    """#30's check that a baseline's observation path, action encoding and head work end to end,
    apart from generalization: ``--preset fit`` at a tiny size, every training scene solved
    through the protocol's rollout (docs/results.md: each method fitted at 16 demos)."""
    from eval.protocol import main

    run = tmp_path / "fit"
    argv = ["--task", "ReachTarget", "--preset", "fit", "--methods", "sgr", "--demos", "4", "--final-episodes", "4"]
    assert main([*argv, "--iters", "400", "--save-every", "400", "--no-oracle", "--out", str(run)]) == 0
    seen = json.loads((run / "results.json").read_text())["methods"]["sgr"]["splits"]["seen"]
    assert seen["mean"] >= 90.0, seen  # 4 of 4 training scenes


def test_the_cpu_preset_gives_a_household_task_its_budget(tmp_path, monkeypatch):
    from eval.protocol import main
    from eval.protocol.presets import task_preset

    house = task_preset("cpu", ["OpenDoor-v1"])
    assert (house.demos, house.yaw_deg, house.color_drop) == (100, 0.0, 0.0)
    reach = task_preset("cpu", ["ReachShape-v1"])
    assert (reach.yaw_deg, reach.color_drop) == (None, None)  # the trainer's defaults
    assert task_preset("cpu", ["OpenDoor-v1", "OpenFridge-v1"]).demos == 100
    assert (
        task_preset("cpu", ["ReachShape-v1"]).demos == task_preset("cpu", ["OpenDoor-v1", "ReachShape-v1"]).demos == 480
    )
    assert task_preset("paper", ["OpenDoor-v1"]).demos == 100 and task_preset("smoke", ["OpenDoor-v1"]).demos == 2
    phone = task_preset("cpu", ["PhoneOnBase-v1"])  # its own budget: the yaw needs the rotation weight, steps
    assert (phone.demos, phone.iters, phone.loss_rot, phone.yaw_deg) == (100, 3000, 10.0, 45.0)  # and the augmentation
    assert house.loss_rot is None
    books = task_preset("cpu", ["PutBooksOnBookshelf-v1"])  # and the yaw augmentation: the new scenes' yaws
    assert (books.iters, books.loss_rot, books.yaw_deg, books.color_drop) == (3000, 10.0, 45.0, 0.0)
    together = task_preset("cpu", ["OpenDoor-v1", "PhoneOnBase-v1"])  # one agent: the household budget alone
    assert (together.iters, together.loss_rot) == (PRESETS["cpu"].iters, None)
    from maniskill_tasks import HOUSEHOLD_TASKS

    eight = task_preset("cpu", list(HOUSEHOLD_TASKS))  # 500 steps a task: the eight's measured budget
    assert (eight.demos, eight.iters, eight.loss_rot) == (100, 4000, None)
    assert task_preset("smoke", ["PhoneOnBase-v1"]) == PRESETS["smoke"]

    class Stop(Exception):
        pass

    def stop_with_the_preset(self, overwrite=False):
        raise Stop(self.preset)

    monkeypatch.setattr(Protocol, "execute", stop_with_the_preset)  # what the command line hands the run
    for argv, demos, yaw, loss_rot in (
        (["--task", "OpenDoor"], 100, 0.0, None),
        (["--task", "OpenDoor", "--demos", "7", "--yaw", "45"], 7, 45.0, None),
        (["--task", "PhoneOnBase"], 100, 45.0, 10.0),
        (["--task", "PhoneOnBase", "--loss-rot", "1", "--yaw", "0"], 100, 0.0, 1.0),
        (["--task", "PutBooksOnBookshelf"], 100, 45.0, 10.0),
        (["--task", "PutBooksOnBookshelf", "--yaw", "0"], 100, 0.0, 10.0),
    ):
        with pytest.raises(Stop) as stopped:
            main([*argv, "--methods", "sgrv2", "--out", str(tmp_path / "x")])
        got = stopped.value.args[0]
        assert (got.demos, got.yaw_deg, got.loss_rot) == (demos, yaw, loss_rot)


def _ep(method, seed, success, actions, reason=None, error=None, task="OpenDoor-v1"):
    return dict(
        task=task, method=method, seed=0, checkpoint=0, split="seen", episode_seed=seed, phase="final",
        success=success, actions=actions, failure_reason=reason, error=error,
    )  # fmt: skip


def test_a_failure_is_named_by_where_the_policy_left_the_oracles_keyframes():
    from eval.protocol.records import failure_category, failure_counts

    up = [0.1, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0]
    oracle = _ep("oracle", 1, True, [[*up, 1.0, 0.0], [0.1, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    far = [0.2, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    turned = [0.1, 0.0, 0.3, 0.7071068, 0.0, 0.0, 0.7071068, 1.0, 0.0]  # 90 degrees about z
    flipped = [0.1, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0]  # 180 about z, the hand's approach axis
    tipped = [0.1, 0.0, 0.3, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0]  # 180 about x: not the same grasp
    cases = [
        ("grasp missed", [[*up, 1.0, 0.0], far]),  # off where the oracle closes the gripper
        ("position off", [[0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]]),
        ("rotation off", [turned]),
        ("rotation off", [tipped]),
        ("half turn", [flipped]),
        ("gripper off", [[*up, 0.0, 0.0]]),
    ]
    for want, actions in cases:
        assert failure_category(_ep("sgrv2", 1, False, actions, "no success within 2 decisions"), oracle) == want
    same = oracle["actions"][:1]
    assert failure_category(_ep("sgrv2", 1, False, same, "no success within 2 decisions"), oracle) == (
        "ran out of decisions"
    )
    assert failure_category(_ep("sgrv2", 1, False, [], "plan failed at decision 1: no screw path")) == "no plan"
    assert failure_category(_ep("sgrv2", 1, False, [], "time limit at decision 3: 600 s")) == "time limit"
    assert failure_category(_ep("sgrv2", 1, True, [])) is None
    assert failure_category(_ep("sgrv2", 1, False, [], error="RuntimeError at decision 1: x")) is None
    recs = [oracle, _ep("sgrv2", 1, False, [turned], "no success within 2 decisions"), _ep("sgrv2", 2, True, [])]
    assert failure_counts(recs) == {("OpenDoor-v1", "sgrv2"): {"rotation off": 1}}


def test_a_keyframe_at_another_object_is_a_wrong_object():
    from eval.protocol.records import failure_category

    oracle = _ep("oracle", 1, True, [[0.1, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]], task="ReachTarget-v1")
    at_other = [[-0.1, 0.2, 0.2, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]]
    ep = _ep("peract", 1, False, at_other, "no success within 3 decisions", task="ReachTarget-v1")
    assert failure_category(ep, oracle) == "position off"  # no distractors recorded: as before
    ep["distractors"] = [[-0.1, 0.23, 0.22], [0.0, -0.2, 0.1]]  # 0.036 m from the first
    assert failure_category(ep, oracle) == "wrong object"
    assert failure_category(ep) == "wrong object"  # the oracle is not needed (a budget curve has none)
    ep["distractors"] = [[-0.1, 0.26, 0.2]]  # 0.06 m: not at it
    assert failure_category(ep, oracle) == "position off"
    assert failure_category(ep) == "ran out of decisions"
    # the first decision that parts from the oracle names the failure
    ep.update(actions=[[0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0], *at_other], distractors=[[-0.1, 0.2, 0.2]])
    assert failure_category(ep, oracle) == "position off"
    ep["success"] = True
    assert failure_category(ep, oracle) is None


def test_the_failures_of_several_tasks_runs_stay_apart():
    from eval.protocol.records import failure_counts

    recs = [
        _ep("sgrv2", 1, False, [], "no success within 2 decisions", task=t) for t in ("OpenDoor-v1", "OpenFridge-v1")
    ]
    assert failure_counts(recs) == {
        ("OpenDoor-v1", "sgrv2"): {"ran out of decisions": 1},
        ("OpenFridge-v1", "sgrv2"): {"ran out of decisions": 1},
    }


def test_a_runs_seconds_add_up_over_its_invocations(tmp_path):
    from eval.protocol.records import seconds_before

    assert seconds_before(tmp_path / "results.json") == 0.0  # a new run
    (tmp_path / "results.json").write_text(json.dumps({"seconds": 4434.6}))
    assert seconds_before(tmp_path / "results.json") == 4434.6
    (tmp_path / "results.json").write_text("{cut short")
    assert seconds_before(tmp_path / "results.json") == 0.0
    (tmp_path / "results.json").write_text("[1, 2]")
    assert seconds_before(tmp_path / "results.json") == 0.0


def test_a_killed_invocations_seconds_are_kept_by_the_run_clock(tmp_path):
    from eval.protocol.records import RunClock, seconds_before

    summary = tmp_path / "results.json"
    summary.write_text(json.dumps({"seconds": 100.0}))  # a finished invocation's
    with pytest.raises(KeyboardInterrupt):
        with RunClock(summary, every_s=0.02) as clock:
            time.sleep(0.1)
            ticked = json.loads(clock.path.read_text())["seconds"]  # what a SIGKILL here would leave
            assert 100.0 < ticked <= clock.seconds()
            raise KeyboardInterrupt
    left = json.loads(clock.path.read_text())["seconds"]
    assert left >= 100.1 and seconds_before(summary) == 100.0  # the summary was never rewritten
    with RunClock(summary, every_s=60) as clock:
        assert clock.before == left  # the next invocation goes on from the killed one's total
        summary.write_text(json.dumps({"seconds": clock.seconds()}))
    assert not clock.path.exists() and seconds_before(summary) >= left
    with RunClock(summary, every_s=60) as clock:  # no clock file: the summary alone
        assert clock.before == seconds_before(summary)


def test_a_rescore_scores_the_chosen_checkpoints_on_new_scenes_and_leaves_the_run_alone(smoke_run, tmp_path, capsys):
    """``eval.rescore RUN``: the checkpoints the selection chose, on the final scenes after the run's own,
    in a directory of its own that the leaderboard reads; a rerun repeats nothing."""
    from eval.leaderboard import load_results
    from eval.protocol.presets import FINAL_SEED_START
    from eval.rescore import main

    run, results = smoke_run
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    out = tmp_path / "rescored"
    assert main([str(run), "--out", str(out), "--no-oracle"]) == 0
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before  # the run is only read
    n = PRESETS["smoke"].final_episodes
    recs = load_episodes(out / "episodes.jsonl")
    assert {r["episode_seed"] for r in recs} == set(range(FINAL_SEED_START + n, FINAL_SEED_START + 2 * n))
    assert {(r["method"], r["seed"], r["checkpoint"], r["phase"]) for r in recs} == {
        ("sgr", 0, results["methods"]["sgr"]["chosen_checkpoints"]["0"][0], "final")
    }
    assert {r["split"] for r in recs} == {"seen", "unseen"} and len(recs) == 2 * n
    proto = json.loads((out / "protocol.json").read_text())
    assert proto["rescore_of"] == str(run) and proto["final_episode_seeds"] == [
        FINAL_SEED_START + n,
        FINAL_SEED_START + 2 * n,
    ]
    rescored = json.loads((out / "results.json").read_text())
    assert rescored["methods"]["sgr"]["chosen_checkpoints"] == results["methods"]["sgr"]["chosen_checkpoints"]
    assert rescored["rescore_of"] == str(run) and "final episodes" in rescored["phases"]
    assert load_results([str(out)])[0]["methods"].keys() == {"sgr"}
    assert f"final seeds {FINAL_SEED_START + n}-" in capsys.readouterr().out
    assert main([str(run), "--out", str(out), "--no-oracle"]) == 0  # resumed: nothing to run again
    assert len(load_episodes(out / "episodes.jsonl")) == 2 * n


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--final-start", "2000000"], "meet the run's final seeds"),
        (["--final-start", "1000000"], "meet the run's selection seeds"),
        (["--final-start", "0"], "meet the run's demo seeds"),
        (["--final-episodes", "0"], "must be >= 1"),
        (["--workers", "0"], "must be >= 1"),
    ],
)
def test_a_rescore_onto_the_runs_own_seeds_is_refused_in_one_line(smoke_run, tmp_path, capsys, args, needle):
    from eval.rescore import main

    run, _ = smoke_run
    out = tmp_path / "rescored"
    assert main([str(run), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err and not out.exists()


def test_a_run_that_cannot_be_rescored_is_refused_in_one_line(smoke_run, tmp_path, capsys):
    from eval.protocol import train_dir
    from eval.rescore import main
    from sgr.checkpoint import checkpoint_paths

    run, results = smoke_run
    assert main([str(tmp_path / "nothing")]) == 2
    assert "protocol.json is missing" in capsys.readouterr().err
    unfinished = _fresh_copy(run, tmp_path / "unfinished", keep=lambda r: True)
    assert main([str(unfinished)]) == 2
    assert "has not finished" in capsys.readouterr().err
    gone = tmp_path / "gone"
    shutil.copytree(run, gone)
    step = results["methods"]["sgr"]["chosen_checkpoints"]["0"][0]
    dict(checkpoint_paths(train_dir(gone, "sgr", 0)))[step].unlink()
    assert main([str(gone)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"lacks the chosen checkpoint(s) [{step}]" in err and "\n" not in err
    assert not (tmp_path / f"gone-final{2_000_000 + PRESETS['smoke'].final_episodes}").exists()
