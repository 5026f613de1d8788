import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from eval.leaderboard import plot_checkpoints, plot_success, render_markdown
from eval.paper import paper_figure
from eval.protocol import PRESETS, ProtocolPreset, load_episodes


def _results(env_id, splits, methods):
    return {
        "env_id": env_id,
        "splits": splits,
        "preset": {"train_preset": "cpu"},
        "methods": {
            m: {"splits": {s: {"mean": 50.0 + i, "std": 2.5, "per_seed": [50.0 + i]} for s in splits}}
            for i, m in enumerate(methods)
        },
    }


def test_markdown_has_a_row_per_method_and_paper_reference():
    md = render_markdown(
        [
            _results("ReachShape-v1", ["seen", "unseen"], ["sgr", "pointnext-lfs"]),
            _results("OpenDrawer-v1", ["seen"], ["sgr"]),
        ]
    )
    lines = md.splitlines()
    assert lines[0].startswith("| method | ReachShape (seen) | ReachShape (unseen) | OpenDrawer")
    sgr = next(line for line in lines if line.startswith("| sgr "))
    assert "50.0 +- 2.5 [paper 99.9]" in sgr and "[paper 27.7]" in sgr
    lfs = next(line for line in lines if line.startswith("| pointnext-lfs "))
    assert lfs.rstrip().endswith("| - |")  # not run on the second task


def test_a_fit_run_is_labelled_as_scored_on_training_scenes_without_the_papers_figure():
    fit = _results("ReachTarget-v1", ["seen"], ["sgr"])
    fit["preset"]["scenes"] = "demos"
    md = render_markdown([fit])
    assert "| sgr | 50.0 +- 2.5 | - |" in md  # the paper's 94.0 is generalization, not a fit
    assert "ReachTarget: scored on the training demos' own scenes" in md
    new = render_markdown([_results("ReachTarget-v1", ["seen"], ["sgr"])])
    assert "[paper 94.0]" in new and "training demos' own scenes" not in new


def test_the_note_says_how_many_training_seeds_a_cell_averages():
    one = _results("ReachTarget-v1", ["seen"], ["sgrv2", "oracle"])
    assert "mean +- std over 1 training seed a cell" in render_markdown([one])
    three = _results("ReachShape-v1", ["seen"], ["sgrv2"])
    three["methods"]["sgrv2"]["splits"]["seen"]["per_seed"] = [50.0, 52.0, 48.0]
    assert "over 1 to 3 training seeds a cell" in render_markdown([one, three])
    one["methods"]["sgrv2"]["splits"]["seen"]["per_seed"] = [1.0, 2.0, 3.0]  # the oracle trains no seed
    assert "over 3 training seeds a cell" in render_markdown([one, three])


def test_a_method_scored_by_two_runs_shows_the_later_run_and_says_so(tmp_path):
    from eval.leaderboard import table_file

    def final(method, seed, success, ckpt):
        rec = dict(task="ReachTarget-v1", method=method, seed=0, checkpoint=ckpt, split="seen")
        return dict(rec, episode_seed=seed, phase="final", success=success, decisions=1, failure_reason="timeout")

    for run, mean, ckpt in (("old", 10.0, 750), ("new", 90.0, 1000)):
        r = _results("ReachTarget-v1", ["seen"], ["peract"])
        r["methods"]["peract"]["splits"]["seen"].update(mean=mean, std=0.0)
        (tmp_path / run).mkdir()
        (tmp_path / run / "results.json").write_text(json.dumps(r))
        recs = [final("peract", s, run == "new" and s > 0, ckpt) for s in range(4)]
        (tmp_path / run / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in recs))
    text = table_file(["old", "new"], "t.md", tmp_path, failures=True)
    assert "| peract | 90.0 +- 0.0 | - |" in text and "10.0" not in text.split("Scored twice")[0]
    assert "peract on ReachTarget from `new` (not `old`)" in text
    # its failures come from the run shown, not from both (the old run's other checkpoint too)
    assert "| ReachTarget | peract | 1 |" in text
    assert "Scored twice" not in table_file(["new"], "t.md", tmp_path)


def test_runs_of_one_protocol_on_other_seeds_pool_into_one_cell_and_a_rescore_replaces_it(tmp_path):
    """Seed 0 in one run, seeds 1 and 2 in another (``protocol.json`` alike but for the seeds): one
    three-seed cell, the failures of both runs; a run on another final range (``eval.rescore``) is
    another protocol: it replaces the cell, as before."""
    from eval.leaderboard import pool_seeds, table_file

    protocol = {"env_id": "ReachTarget-v1", "methods": ["sgrv2"], "preset": {"iters": 1000, "seeds": [0]}}
    protocol["final_episode_seeds"] = [2000000, 2000024]
    for run, per_seed, failed in (("s0", [50.0], 2), ("s12", [75.0, 100.0], 1), ("rescore", [25.0], 3)):
        seeds = {"s0": [0], "s12": [1, 2], "rescore": [0]}[run]
        r = _results("ReachTarget-v1", ["seen"], ["sgrv2"])
        v = r["methods"]["sgrv2"]
        v["splits"]["seen"] = {"mean": sum(per_seed) / len(per_seed), "std": 0.0, "per_seed": per_seed}
        v.update(chosen_checkpoints={str(s): [1000] for s in seeds}, episodes=10 * len(seeds), errors=1)
        p = dict(protocol, preset=dict(protocol["preset"], seeds=seeds))
        if run == "s12":  # a preset field added after the first run, at its default: the same protocol
            p["preset"]["loss_rot"] = None
        if run == "rescore":
            p["final_episode_seeds"] = [2000024, 2000048]
        (tmp_path / run).mkdir()
        (tmp_path / run / "results.json").write_text(json.dumps(r))
        (tmp_path / run / "protocol.json").write_text(json.dumps(p))
        recs = [
            dict(task="ReachTarget-v1", method="sgrv2", seed=seeds[0], checkpoint=1000, split="seen", episode_seed=i)
            | dict(phase="final", success=False, decisions=1, failure_reason="timeout")
            for i in range(failed)
        ]
        (tmp_path / run / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in recs))
    text = table_file(["s0", "s12"], "t.md", tmp_path, failures=True)
    assert "| sgrv2 | 75.0 +- 20.4 | 2 |" in text  # (50 + 75 + 100) / 3, population std; errors 1 + 1
    assert "over 3 training seeds a cell" in text and "Scored twice" not in text
    assert "sgrv2 on ReachTarget from `s0` and `s12`" in text
    assert "| ReachTarget | sgrv2 | 3 |" in text  # the failures of both runs
    loaded, pools = pool_seeds(
        [(str(tmp_path / r), json.loads((tmp_path / r / "results.json").read_text())) for r in ("s0", "s12")]
    )
    assert loaded[0][1]["methods"] == {} and loaded[1][1]["methods"]["sgrv2"]["episodes"] == 30
    assert list(pools.values()) == [[str(tmp_path / "s0"), str(tmp_path / "s12")]]
    text = table_file(["s0", "s12", "rescore"], "t.md", tmp_path, failures=True)
    assert "| sgrv2 | 25.0 +- 0.0 | 1 |" in text and "Pooled" not in text
    assert "sgrv2 on ReachTarget from `rescore` (not `s12`)" in text and "| ReachTarget | sgrv2 | 3 |" in text
    # the same seed twice is a rerun, not a pool: the later replaces
    text = table_file(["s0", "rescore"], "t.md", tmp_path)
    assert "Pooled" not in text and "Scored twice" in text
    # the re-scores of two runs on one final range pool, though each names the run it re-scored
    for run, src, seeds in (("rescore", "s0", [0]), ("rescore12", "s12", [1, 2])):
        p = dict(protocol, preset=dict(protocol["preset"], seeds=seeds), final_episode_seeds=[2000024, 2000048])
        (tmp_path / run).mkdir(exist_ok=True)
        (tmp_path / run / "protocol.json").write_text(json.dumps(dict(p, rescore_of=str(tmp_path / src))))
    shutil.copy(tmp_path / "s12" / "results.json", tmp_path / "rescore12" / "results.json")
    text = table_file(["rescore", "rescore12"], "t.md", tmp_path)
    assert "| sgrv2 | 66.7 +- 31.2 | 2 |" in text and "sgrv2 on ReachTarget from `rescore` and `rescore12`" in text
    # shown after the runs they re-score, the note names every run of the pooled cell, not the last alone
    text = table_file(["s0", "rescore", "rescore12"], "t.md", tmp_path)
    assert "sgrv2 on ReachTarget from `rescore` and `rescore12` (not `s0`)" in text


def test_a_pooled_row_stays_where_its_first_run_put_it(tmp_path):
    """sgrv2 and pointnext-lfs at seed 0, sgrv2 alone at seeds 1 and 2: the pooled sgrv2 cell lies in
    the later run, but its row stays above pointnext-lfs's, as in the first run."""
    from eval.leaderboard import main, table_file

    for run, methods, seeds in (("s0", ["sgrv2", "pointnext-lfs"], [0]), ("s12", ["sgrv2"], [1, 2])):
        r = _results("ReachTarget-v1", ["seen"], methods)
        for v in r["methods"].values():
            v["splits"]["seen"]["per_seed"] = [50.0] * len(seeds)
            v["chosen_checkpoints"] = {str(s): [1000] for s in seeds}
        p = {"env_id": "ReachTarget-v1", "methods": methods, "preset": {"iters": 1000, "seeds": seeds}}
        (tmp_path / run).mkdir()
        (tmp_path / run / "results.json").write_text(json.dumps(r))
        (tmp_path / run / "protocol.json").write_text(json.dumps(p))
    text = table_file(["s0", "s12"], "t.md", tmp_path)
    assert "Pooled" in text and text.index("| sgrv2 |") < text.index("| pointnext-lfs |")
    assert main([str(tmp_path / "s0"), str(tmp_path / "s12")]) == 0


def test_a_rescore_with_the_oracle_leaves_the_earlier_scenes_their_oracle(tmp_path):
    """An ``eval.rescore`` run scores the oracle on other final scenes; a method shown from an earlier
    run (scored on the first scenes) still has its failures compared with the oracle of its own."""
    from eval.leaderboard import table_file

    def rec(method, seed, action):
        return dict(task="ReachTarget-v1", method=method, seed=0, checkpoint=0, split="seen", episode_seed=seed) | dict(
            phase="final",
            success=method == "oracle",
            decisions=1,
            failure_reason="no success within 1 decisions",
            actions=[action],
        )

    here, there = [0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0], [0.2, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0]
    runs = {
        "oracle": (["oracle"], [rec("oracle", s, here) for s in (0, 1)]),
        "peract": (["peract"], [rec("peract", s, there) for s in (0, 1)]),
        "rescore": (["oracle", "sgrv2"], [rec("oracle", s, here) for s in (24, 25)] + [rec("sgrv2", 24, there)]),
    }
    for run, (methods, recs) in runs.items():
        (tmp_path / run).mkdir()
        (tmp_path / run / "results.json").write_text(json.dumps(_results("ReachTarget-v1", ["seen"], methods)))
        (tmp_path / run / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in recs))
    text = table_file(list(runs), "t.md", tmp_path, failures=True)
    assert "| task | method | failed | position off |" in text  # not "ran out of decisions"
    assert "| ReachTarget | peract | 2 | 2 |" in text and "| ReachTarget | sgrv2 | 1 | 1 |" in text


def test_paper_figures():
    assert paper_figure("OpenMicrowave-v1", "sgr") == 52.6
    assert paper_figure("SlideBlockToColorTarget-v1", "sgr", "unseen") == 43.0
    assert paper_figure("ReachTarget-v1", "pointnext-ulip", "seen") is None


@pytest.mark.e2e
def test_plots_and_cli(tmp_path):
    r = _results("ReachShape-v1", ["seen", "unseen"], ["sgr", "pointnext-lfs"])
    plot_success([r], tmp_path / "s.png")
    recs = [{"method": "sgr", "checkpoint": c, "phase": "select", "success": c > 2} for c in (2, 4)]
    plot_checkpoints(recs, tmp_path / "c.png")
    assert (tmp_path / "s.png").stat().st_size > 5000 and (tmp_path / "c.png").stat().st_size > 5000
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "results.json").write_text(json.dumps(r))
    res = subprocess.run(
        [sys.executable, "-m", "eval.leaderboard", str(tmp_path / "run")], capture_output=True, text=True
    )
    assert res.returncode == 0 and "| sgr |" in res.stdout
    res = subprocess.run(
        [sys.executable, "-m", "eval.leaderboard", str(tmp_path / "nope")], capture_output=True, text=True
    )
    assert res.returncode == 2 and "missing" in res.stderr and "Traceback" not in res.stderr


def test_presets_validate():
    assert PRESETS["paper"].iters == 40_000 and PRESETS["paper"].final_episodes == 100
    with pytest.raises(ValueError, match="top_k"):
        ProtocolPreset(
            demos=1,
            train_preset="smoke",
            iters=4,
            save_every=2,
            last_k=1,
            select_episodes=1,
            top_k=2,
            final_episodes=1,
            seeds=(0,),
        )
    with pytest.raises(ValueError, match="checkpoints"):
        ProtocolPreset(
            demos=1,
            train_preset="smoke",
            iters=4,
            save_every=4,
            last_k=2,
            select_episodes=1,
            top_k=1,
            final_episodes=1,
            seeds=(0,),
        )


def test_truncated_episode_line_is_ignored(tmp_path):
    p = tmp_path / "episodes.jsonl"
    p.write_text(json.dumps({"a": 1}) + "\n" + '{"a": 2, "succ')
    assert load_episodes(p) == [{"a": 1}]


REPO = Path(__file__).resolve().parents[2]
TABLES = sorted((REPO / "docs" / "tables").glob("*.md"))


def test_there_are_committed_tables():
    assert TABLES, "docs/tables/ holds the tables eval.leaderboard writes from results/"


@pytest.mark.parametrize("table", TABLES, ids=lambda p: p.name)
def test_a_committed_table_is_what_the_leaderboard_writes_from_the_committed_results(table):
    from eval.leaderboard import regenerate

    held, written = regenerate(table, REPO)
    assert held == written, f"{table.relative_to(REPO)} is stale: run the command on its first line"


def test_the_table_check_sees_a_typed_figure_and_a_table_without_its_command(tmp_path):
    from eval.leaderboard import regenerate

    held, _ = regenerate(TABLES[0], REPO)
    typed = tmp_path / "typed.md"
    typed.write_text(held.replace("100.0 +- 0.0", "99.0 +- 0.0", 1) if "100.0" in held else held + "x")
    held2, written2 = regenerate(typed, REPO)
    assert held2 != written2
    bare = tmp_path / "bare.md"
    bare.write_text("\n".join(held.splitlines()[1:]))
    with pytest.raises(ValueError, match="does not name the command"):
        regenerate(bare, REPO)


def test_paper_rows_give_table_1_beside_ours():
    from eval.paper import paper_figure

    results = [_results(e, ["seen"], ["sgrv2"]) for e in ("OpenDoor-v1", "OpenMicrowave-v1")]
    md = render_markdown(results, paper=("sgr", "peract")).splitlines()
    sgr = next(line for line in md if line.startswith("| sgr (paper) |"))
    want = (paper_figure("OpenDoor-v1", "sgr") + paper_figure("OpenMicrowave-v1", "sgr")) / 2
    assert f"| {paper_figure('OpenDoor-v1', 'sgr'):.1f} |" in sgr and f"| {want:.1f} |" in sgr
    assert any(line.startswith("| peract (paper) |") for line in md)


@pytest.mark.parametrize(
    "mean, needle",
    [(float("nan"), "mean is nan"), ("50", "mean is '50'"), (150.0, "mean is 150.0"), (None, "mean is None")],
)
def test_a_non_finite_or_mistyped_figure_is_refused_in_one_line(tmp_path, capsys, mean, needle):
    from eval.leaderboard import main

    r = _results("ReachShape-v1", ["seen"], ["sgr"])
    r["methods"]["sgr"]["splits"]["seen"]["mean"] = mean
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "results.json").write_text(json.dumps(r))
    assert main([str(tmp_path / "run"), "--out", str(tmp_path / "t.md")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "not a success rate" in err[0], err
    assert not (tmp_path / "t.md").exists()


def test_an_unknown_paper_method_is_refused_in_one_line(tmp_path, capsys):
    from eval.leaderboard import main

    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "results.json").write_text(json.dumps(_results("ReachShape-v1", ["seen"], ["sgr"])))
    assert main([str(tmp_path / "run"), "--paper", "sgr", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--paper nope: the paper reports no such method" in err[0] and "peract" in err[0]
    assert main([str(tmp_path / "run"), "--paper", "sgr", "peract"]) == 0


def test_the_selection_table_shows_what_chose_each_checkpoint_and_regenerates(tmp_path):
    """``--selection``: per run, the selection successes of each scored checkpoint (the scenes a design
    is chosen on), the checkpoint the final episodes scored, and its final success; the table's header
    command writes it again."""
    from eval.leaderboard import main, regenerate

    def rec(phase, ckpt, seed, success):
        return dict(
            task="PhoneOnBase-v1",
            method="sgrv2",
            seed=0,
            checkpoint=ckpt,
            split="seen",
            phase=phase,
            episode_seed=seed,
            success=success,
            decisions=1,
            failure_reason=None,
            error=None,
        )

    for run, wins in (("budget", (5, 3)), ("short", (1, 0))):
        r = _results("PhoneOnBase-v1", ["seen"], ["sgrv2"])
        (tmp_path / run).mkdir()
        (tmp_path / run / "results.json").write_text(json.dumps(r))
        recs = [rec("select", 2750, s, s < wins[0]) for s in range(8)]
        recs += [rec("select", 3000, s, s < wins[1]) for s in range(8)]
        recs += [rec("final", 2750, 100 + s, s < 19) for s in range(24)]
        recs.append(dict(rec("select", 3000, 99, True), error="simulator"))  # an error counts in no rate
        (tmp_path / run / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in recs))
    out = tmp_path / "t.md"
    assert main([str(tmp_path / "budget"), str(tmp_path / "short"), "--selection", "--out", str(out)]) == 0
    text = out.read_text()
    assert f"| {tmp_path / 'budget'} | PhoneOnBase | sgrv2 | 0 | 2750: 5/8, 3000: 3/8 | 2750 | 79.2 (19/24) |" in text
    assert f"| {tmp_path / 'short'} | PhoneOnBase | sgrv2 | 0 | 2750: 1/8, 3000: 0/8 | 2750 |" in text
    held, fresh = regenerate(out, Path("/"))
    assert held == fresh
