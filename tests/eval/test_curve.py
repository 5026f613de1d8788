"""``eval.curve``: success against training budget, one run a method."""

import json
from pathlib import Path

import pytest

from eval.curve import budget_preset, main, render, render_curve, render_demo_curve

REPO = Path(__file__).resolve().parents[2]
CURVES = sorted((REPO / "results").glob("**/curve.json"))


def test_budgets_make_one_run_with_a_checkpoint_at_each():
    p = budget_preset("cpu", "ReachTarget-v1", [250, 500, 1000, 2000])
    assert (p.iters, p.save_every, p.last_k, p.top_k) == (2000, 250, 1, 1)
    assert budget_preset("cpu", "ReachTarget-v1", [300, 500]).save_every == 100
    assert budget_preset("cpu", "OpenDoor-v1", [250]).demos == 100  # the household budget
    for bad in ([], [0, 10], [10, 10]):
        with pytest.raises(ValueError, match="distinct positive"):
            budget_preset("cpu", "ReachTarget-v1", bad)


def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    for argv, msg in (
        (["--task", "ReachTarget", "--steps", "5", "5"], "distinct positive"),
        (["--task", "ReachTarget", "--methods", "nope"], "unknown method"),
        (["--task", "Nope"], "unknown task"),
        (["--task", "ReachTarget", "--preset", "nope"], "--preset 'nope'"),
        (["--task", "ReachTarget", "--demos", "0", "5"], "distinct positive demo counts"),
        (["--task", "ReachTarget", "--preset", "fit", "--demos", "8"], "must not exceed demos=8"),
        (["--task", "ReachTarget", "--methods", "peract", "--feat-drop", "0.5"], "peract has no semantic branch"),
    ):
        assert main([*argv, "--out", str(tmp_path / "c")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0]
    assert not (tmp_path / "c").exists()


def test_the_table_has_a_row_per_method_and_budget():
    curve = {
        "env_id": "ReachTarget-v1",
        "splits": ["seen"],
        "methods": {"sgrv2": {"250": {"success": {"seen": 12.5}, "batch": {"time_s": 40.0, "trans_err_m": 0.05}}}},
    }
    md = render_curve(curve)
    assert "| sgrv2 | 250 | 12.5 | 40 | 0.050 | - |" in md
    assert "Written by" not in md
    curve.update(command="python -m eval.curve --task ReachTarget --steps 250", seconds=1234.5)
    tail = (
        "episodes. Written by `python -m eval.curve --task ReachTarget --steps 250` in 1,234 s over its "
        "invocations, demos and episodes"
    )
    assert tail in render(curve) and render(curve).startswith(md.split("ReachTarget-v1:")[0])
    assert "failed episodes" not in md  # a curve recorded before the failure counts renders as it did
    curve["methods"]["sgrv2"]["250"]["failures"] = {"wrong object": 15, "ran out of decisions": 1}
    md = render_curve(curve)
    assert "| sgrv2 | 250 | 12.5 | 40 | 0.050 | - | wrong object 15, ran out of decisions 1 |" in md
    assert "`wrong object`, a keyframe at one of the task's other objects" in md


def test_a_budgets_failures_are_counted_by_why():
    from eval.curve.run import _failures

    recs = [
        {"success": False, "actions": [[0.0, 0.0, 0.2] + [0.0] * 6], "distractors": [[0.0, 0.0, 0.22]]},
        {"success": False, "actions": [], "failure_reason": "no success within 3 decisions"},
        {"success": False, "actions": [], "failure_reason": "plan failed at decision 1: no path"},
        {"success": True, "actions": []},
        {"success": False, "error": "RuntimeError at decision 1: x"},
    ]
    assert _failures(recs) == {"wrong object": 1, "no plan": 1, "ran out of decisions": 1}


@pytest.mark.parametrize("path", CURVES, ids=lambda p: str(p.parent.relative_to(REPO)))
def test_a_committed_curve_table_is_what_its_curve_json_renders(path):
    curve = json.loads(path.read_text())
    assert curve.get("command", "").startswith("python -m eval.curve "), f"{path}: the command that made it"
    assert (path.parent / "curve.md").read_text() == render(curve), f"{path.parent}/curve.md is stale"
    plot = path.parent / ("demos.png" if "demos" in curve else "budget.png")
    assert plot.stat().st_size > 0


@pytest.mark.e2e
def test_a_budget_curve_end_to_end_on_the_smoke_preset(tmp_path):
    run = tmp_path / "curve"
    argv = ["--task", "ReachTarget", "--preset", "smoke", "--methods", "sgr", "--steps", "2", "4", "--out", str(run)]
    argv += ["--encoder-size", "128", "--feat-drop", "0.25"]  # the trainer's options, passed on and recorded
    assert main([*argv, "--no-progress"]) == 0
    trained = json.loads((run / "train" / "sgr" / "seed0" / "config.json").read_text())
    assert trained["model"]["encoder"]["image_size"] == 128 and trained["augment"]["feat_drop"] == 0.25
    recorded = json.loads((run / "protocol.json").read_text())["train_options"]
    assert (recorded["encoder_size"], recorded["feat_drop"]) == (128, 0.25)
    curve = json.loads((run / "curve.json").read_text())
    # a merged table's row: sgr --encoder-size 128 --feat-drop 0.25
    assert curve["train_options"] == {"encoder_size": 128, "feat_drop": 0.25}
    assert curve["steps"] == [2, 4] and set(curve["methods"]["sgr"]) == {"2", "4"}
    assert set(curve["methods"]["sgr"]["4"]["success"]) == {"seen", "unseen"}
    assert curve["methods"]["sgr"]["4"]["batch"]["trans_err_m"] > 0
    # each budget's error on demos recorded in the seen split's final scenes, never trained on
    held = json.loads((run / "heldout" / "demos" / "ReachTarget-v1" / "summary.json").read_text())
    from eval.protocol import FINAL_SEED_START

    assert held["seeds"][0] == FINAL_SEED_START and len(held["seeds"]) == curve["preset"]["final_episodes"]
    assert all(curve["methods"]["sgr"][s]["heldout"]["trans_err_m"] > 0 for s in ("2", "4"))
    assert curve["heldout_constant_trans_err_m"]["sgr"] > 0 and "held-out trans err" in (run / "curve.md").read_text()
    recs = [json.loads(line) for line in (run / "episodes.jsonl").read_text().splitlines()]
    assert sorted({r["checkpoint"] for r in recs}) == [2, 4] and {r["phase"] for r in recs} == {"final"}
    assert (run / "budget.png").stat().st_size > 0 and "| sgr | 4 |" in (run / "curve.md").read_text()
    assert curve["command"] == "python -m eval.curve " + " ".join([*argv, "--no-progress"])
    assert main([*argv, "--no-progress"]) == 0  # a rerun resumes: no episode twice
    assert len((run / "episodes.jsonl").read_text().splitlines()) == len(recs)
    assert json.loads((run / "curve.json").read_text())["seconds"] >= curve["seconds"]  # the run's whole cost


def test_the_demo_table_has_a_row_per_method_and_count():
    curve = {
        "env_id": "ReachShape-v1",
        "splits": ["seen", "unseen"],
        "methods": {"sgrv2": {"5": {"success": {"seen": 25.0, "unseen": 0.0}}}},
    }
    assert "| sgrv2 | 5 | 25.0 | 0.0 |" in render_demo_curve(curve)


@pytest.mark.e2e
def test_a_demo_curve_runs_the_protocol_at_each_count(tmp_path):
    run = tmp_path / "demos"
    argv = ["--task", "ReachTarget", "--preset", "smoke", "--methods", "sgr", "--demos", "1", "2", "--out", str(run)]
    assert main(argv) == 0
    curve = json.loads((run / "curve.json").read_text())
    assert curve["demos"] == [1, 2] and set(curve["methods"]["sgr"]) == {"1", "2"}
    for n in (1, 2):
        summary = json.loads((run / f"demos-{n}" / "demos" / "ReachTarget-v1" / "summary.json").read_text())
        assert summary["succeeded"] == n
    assert (run / "demos.png").stat().st_size > 0
    # its seconds are its counts' protocol runs' own, summed: a rerun that only reads them adds nothing
    by = {n: json.loads((run / f"demos-{n}" / "results.json").read_text())["seconds"] for n in ("1", "2")}
    assert curve["seconds_by_demos"] == by and curve["seconds"] == round(sum(by.values()), 1)
    assert main(argv) == 0
    again = json.loads((run / "curve.json").read_text())
    assert again["methods"] == curve["methods"] and again["seconds"] - curve["seconds"] < 0.5 * curve["seconds"]


def _samples(path, pos):
    import h5py
    import numpy as np

    with h5py.File(path, "w") as f:
        f["action/pos"] = np.asarray(pos, np.float32)
    return path


def test_the_constant_predictors_error_is_the_targets_spread_with_the_augmentations_shifts(tmp_path):
    from eval.curve import constant_error

    plain = {"augment": {"se3": False, "translation": 0.125}, "model": {"bounds": [-1, -1, -1, 1, 1, 1]}}
    assert constant_error(_samples(tmp_path / "one.h5", [[0.1, 0.2, 0.3]] * 4), plain) == pytest.approx(0, abs=1e-6)
    two = _samples(tmp_path / "two.h5", [[-0.1, 0, 0.2], [0.1, 0, 0.2]])
    assert constant_error(two, plain) == pytest.approx(0.1, abs=2e-3)  # the median sits between them
    shifted = {**plain, "augment": {"se3": True, "translation": 0.125}}
    assert constant_error(two, shifted) > constant_error(two, plain) + 0.05
    # a workspace too tight for any shift keeps the targets where they are, as the dataset does
    tight = {**shifted, "model": {"bounds": [-0.1, 0, 0.2, 0.1, 0, 0.2]}}
    assert constant_error(two, tight) == pytest.approx(constant_error(two, plain))


def test_a_budgets_batch_error_averages_the_last_100_steps(tmp_path):
    from eval.curve.errors import _batch_error

    logs = [
        {"step": s, "trans_err_m": s / 1000, "rot_acc": 1.0, "loss": 1.0, "time_s": s / 10} for s in range(10, 301, 10)
    ]
    (tmp_path / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in logs) + "\n{broken")
    b = _batch_error(tmp_path, 200)
    assert b["time_s"] == 20.0 and b["trans_err_m"] == pytest.approx(0.155)  # steps 110..200
    assert _batch_error(tmp_path, 5) == {} and _batch_error(tmp_path / "none", 100) == {}


def test_the_budget_table_names_the_constant_predictors_level():
    curve = {
        "env_id": "ReachTarget-v1",
        "splits": ["seen"],
        "methods": {"pointnext-lfs": {"250": {"success": {"seen": 0.0}, "batch": {"trans_err_m": 0.21}}}},
        "constant_trans_err_m": {"pointnext-lfs": 0.2266},
    }
    assert "gives a batch translation error of 0.227 m: a batch error at that level" in render(curve)


def test_the_budget_table_puts_the_held_out_error_beside_the_batch_error():
    curve = {
        "env_id": "ReachTarget-v1",
        "splits": ["seen"],
        "methods": {
            "sgr": {
                "1000": {"success": {"seen": 0.0}, "batch": {"trans_err_m": 0.056}, "heldout": {"trans_err_m": 0.19}},
                "250": {"success": {"seen": 0.0}, "batch": {"trans_err_m": 0.2}},  # a run before the column
            }
        },
        "heldout_constant_trans_err_m": {"sgr": 0.2012},
    }
    md = render_curve(curve)
    assert "| batch rot acc | held-out trans err (m) |" in md
    assert "| sgr | 1000 | 0.0 | - | 0.056 | - | 0.190 |" in md and "| sgr | 250 | 0.0 | - | 0.200 | - | - |" in md
    assert "on demos it never saw" in md and "errs 0.201 m there" in md
    del curve["methods"]["sgr"]["1000"]["heldout"]
    assert "held-out" not in render_curve(curve)  # the committed curves without it render as they did


def test_the_held_out_constant_level_is_the_held_out_targets_distance_to_the_training_median(tmp_path):
    from eval.curve import heldout_constant_error

    train = _samples(tmp_path / "train.h5", [[0.0, 0.0, 0.2], [0.2, 0.0, 0.2], [0.1, 0.0, 0.2]])
    held = _samples(tmp_path / "held.h5", [[0.1, 0.3, 0.2], [0.1, 0.0, 0.6]])
    assert heldout_constant_error(train, held) == pytest.approx(0.35)  # median (0.1, 0, 0.2): 0.3 and 0.4 away


def _write_curve(run: Path, method: str, steps: dict, **extra) -> None:
    run.mkdir(parents=True, exist_ok=True)
    rows = {
        str(k): {"success": {"seen": v}, "batch": {"time_s": k * 1.0, "trans_err_m": 0.1}} for k, v in steps.items()
    }
    curve = {"env_id": "ReachTarget-v1", "steps": sorted(steps), "splits": ["seen"], "methods": {method: rows}}
    (run / "curve.json").write_text(json.dumps({**curve, **extra}))


def test_merged_curves_are_one_table_with_each_runs_command_and_a_plot(tmp_path, capsys, monkeypatch):
    from eval.curve import merge_curves, regenerate_merged

    monkeypatch.chdir(tmp_path)
    _write_curve(
        Path("a"), "sgr", {500: 0.0, 2000: 12.5}, command="python -m eval.curve --task ReachTarget", seconds=99.0
    )
    _write_curve(Path("b"), "peract", {500: 4.2, 4000: 50.0}, constant_trans_err_m={"peract": 0.219})
    merged = merge_curves(["a", "b"])
    assert merged["steps"] == [500, 2000, 4000] and list(merged["methods"]) == ["sgr", "peract"]
    assert main(["--merge", "a", "b", "--out", "t.md"]) == 0
    text = Path("t.md").read_text()
    assert text.splitlines()[0] == "<!-- written by: python -m eval.curve --merge a b --out t.md -->"
    assert "| sgr | 2000 | 12.5 |" in text and "| peract | 4000 | 50.0 |" in text
    assert "`a` (sgr: `python -m eval.curve --task ReachTarget`, 99 s); `b` (peract)." in text
    assert "peract 0.219 m" not in text and "0.219 m" in text  # the one constant level, said once
    assert Path("t.png").stat().st_size > 0
    held, written = regenerate_merged(Path("t.md"), tmp_path)
    assert held == written
    # a demo curve's counts may come from several runs (two processes, two sessions): one row set
    for run, counts in (("d1", {"100": 95.8, "5": 29.2}), ("d2", {"20": 33.3})):
        Path(run).mkdir()
        rows = {n: {"success": {"seen": v}} for n, v in counts.items()}
        demo = {"env_id": "ReachTarget-v1", "demos": sorted(int(n) for n in counts), "splits": ["seen"]}
        (Path(run) / "curve.json").write_text(json.dumps({**demo, "methods": {"sgrv2": rows}, "seconds": 10.0}))
    demos = merge_curves(["d1", "d2"])
    assert demos["demos"] == [5, 20, 100] and list(demos["methods"]["sgrv2"]) == ["5", "20", "100"]
    assert [s["run"] for s in demos["sources"]] == ["d1", "d2"]
    _write_curve(Path("b"), "peract", {500: 8.3, 4000: 50.0})
    assert regenerate_merged(Path("t.md"), tmp_path)[1] != held  # a changed run is a stale table
    Path("bare.md").write_text("\n".join(held.splitlines()[1:]))
    with pytest.raises(ValueError, match="does not name the command"):
        regenerate_merged(Path("bare.md"), tmp_path)


def test_merge_refuses_mixed_runs_in_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _write_curve(Path("a"), "sgr", {500: 0.0})
    _write_curve(Path("b"), "sgr", {1000: 0.0})
    _write_curve(Path("c"), "peract", {500: 0.0})
    curve = json.loads(Path("c/curve.json").read_text())
    (Path("c") / "curve.json").write_text(json.dumps({**curve, "env_id": "ReachShape-v1"}))
    Path("d").mkdir()
    Path("e").mkdir()
    (Path("e") / "curve.json").write_text(json.dumps({**curve, "demos": [5], "methods": {"x": {}}}))
    for argv, msg in (
        (["a", "b", "--out", "t.md"], "sgr is in both a and b"),
        (["a", "c", "--out", "t.md"], "different tasks (ReachShape-v1, ReachTarget-v1)"),
        (["a", "d", "--out", "t.md"], "--merge d: no readable curve.json"),
        (["a", "--out", "t.txt"], "expected a .md file"),
        (["a"], "--merge needs --out TABLE.md"),
    ):
        assert main(["--merge", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], (argv, err)
    (Path("e") / "curve.json").write_text(json.dumps({**curve, "env_id": "ReachTarget-v1", "demos": [5]}))
    assert main(["--merge", "a", "e", "--out", "t.md"]) == 2
    assert "budget and demo curves" in capsys.readouterr().err
    for run, counts in (("f", {"5": 10.0, "20": 30.0}), ("g", {"20": 40.0})):
        Path(run).mkdir()
        rows = {n: {"success": {"seen": v}} for n, v in counts.items()}
        demo = {"env_id": "ReachTarget-v1", "demos": [int(n) for n in counts], "splits": ["seen"]}
        (Path(run) / "curve.json").write_text(json.dumps({**demo, "methods": {"peract": rows}}))
    assert main(["--merge", "f", "g", "--out", "t.md"]) == 2
    assert "peract at 20 demos is in both f and g; merge each count from one run" in capsys.readouterr().err
    assert main([]) == 2 and "give --task T" in capsys.readouterr().err
    assert not Path("t.md").exists() and not Path("t.png").exists()


def test_one_method_trained_with_other_encoder_options_is_its_own_labelled_row(tmp_path):
    from eval.curve import merge_curves, method_label
    from eval.curve.run import _chosen_options

    assert _chosen_options({"grounding": "auto", "encoder": None}) == {}
    chosen = _chosen_options({"grounding": "auto", "encoder_size": 512, "encoder": "effnet-lite0-s16"})
    assert chosen == {"train_options": {"encoder_size": 512, "encoder": "effnet-lite0-s16"}}
    assert method_label("sgr", chosen) == "sgr --encoder effnet-lite0-s16 --encoder-size 512"
    _write_curve(tmp_path / "a", "sgr", {500: 0.0}, constant_trans_err_m={"sgr": 0.2})
    _write_curve(tmp_path / "b", "sgr", {500: 25.0}, train_options={"encoder_size": 512})
    _write_curve(tmp_path / "c", "sgr", {1000: 50.0}, train_options={"encoder_size": 512})
    merged = merge_curves(["a", "b"], root=tmp_path)
    assert list(merged["methods"]) == ["sgr", "sgr --encoder-size 512"]
    assert merged["methods"]["sgr --encoder-size 512"]["500"]["success"]["seen"] == 25.0
    assert merged["constant_trans_err_m"] == {"sgr": 0.2}
    assert [s["methods"] for s in merged["sources"]] == [["sgr"], ["sgr --encoder-size 512"]]
    with pytest.raises(ValueError, match="sgr --encoder-size 512 is in both b and c"):
        merge_curves(["b", "c"], root=tmp_path)  # one training run a labelled method, as before


def test_a_second_training_seed_of_one_method_is_its_own_row_named_by_its_seed(tmp_path):
    from eval.curve import curve_seed, merge_curves, method_label

    assert curve_seed({}) == 0 and curve_seed({"preset": {"seeds": [2]}}) == 2 and curve_seed({"seed": 1}) == 1
    assert method_label("sgrv2", {"seed": 0}) == "sgrv2"  # seed 0, the default, as the commands leave it out
    fd = {"train_options": {"feat_drop": 0.5}}
    _write_curve(tmp_path / "s0", "sgr-rgb-points", {4000: 83.3}, **fd)
    _write_curve(tmp_path / "s1", "sgr-rgb-points", {4000: 75.0}, preset={"seeds": [1]}, **fd)  # before "seed"
    _write_curve(tmp_path / "s1b", "sgr-rgb-points", {4000: 70.8}, seed=1, **fd)
    merged = merge_curves(["s0", "s1"], root=tmp_path)
    assert list(merged["methods"]) == ["sgr-rgb-points --feat-drop 0.5", "sgr-rgb-points --feat-drop 0.5 --seed 1"]
    assert merged["methods"]["sgr-rgb-points --feat-drop 0.5 --seed 1"]["4000"]["success"]["seen"] == 75.0
    with pytest.raises(ValueError, match="--seed 1 is in both s1 and s1b"):
        merge_curves(["s1", "s1b"], root=tmp_path)


MERGED = sorted((REPO / "docs" / "curves").glob("*.md"))


def test_there_are_committed_merged_curves():
    assert MERGED, "docs/curves/ holds the tables eval.curve --merge writes from results/"


@pytest.mark.parametrize("table", MERGED, ids=lambda p: p.name)
def test_a_committed_merged_curve_is_what_its_command_writes(table):
    from eval.curve import regenerate_merged

    held, written = regenerate_merged(table, REPO)
    assert held == written, f"{table.relative_to(REPO)} is stale: run the command on its first line"
    assert table.with_suffix(".png").exists(), f"{table.with_suffix('.png')}: its plot"


def test_one_key_below_the_panels_names_each_method_once_and_each_line_style():
    """A curve of seven methods keeps its panels clear: one key under them, a colour a method and a
    style a split (and the error panel's held-out and constant lines), not a legend of 14 lines
    over the data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eval.curve.plots import _key

    methods = [f"m{i}" for i in range(7)]
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.5))
    _key(fig, methods, ["seen", "unseen"], ["held out", "one constant position"], ncol=6)
    (key,) = fig.legends
    assert [t.get_text() for t in key.get_texts()] == [*methods, "seen", "unseen", "held out", "one constant position"]
    assert [h.get_color() for h in key.legend_handles[:7]] == [f"C{i}" for i in range(7)]
    assert not any(ax.get_legend() for ax in axes)
    assert all(ax.get_position().y0 > key.get_window_extent().y1 / fig.bbox.height for ax in axes)  # above it
    plt.close(fig)
