"""One agent for several tasks: ``eval.protocol --tasks``."""

import json

import pytest

from eval.leaderboard import load_results, render_markdown
from eval.protocol import load_episodes


def test_tasks_and_groups_resolve_and_one_task_is_refused():
    from eval.protocol.multitask import resolve_tasks
    from maniskill_tasks import HOUSEHOLD_TASKS

    assert resolve_tasks(["household"]) == list(HOUSEHOLD_TASKS)
    assert resolve_tasks(["OpenDoor", "ReachShape-v1", "OpenDoor"]) == ["OpenDoor-v1", "ReachShape-v1"]
    with pytest.raises(ValueError, match="needs two tasks or more"):
        resolve_tasks(["OpenDoor"])
    with pytest.raises(ValueError, match="unknown task 'Nope'"):
        resolve_tasks(["OpenDoor", "Nope"])


def test_bad_task_lists_are_refused_in_one_line(tmp_path, capsys):
    from eval.protocol import main

    for argv, msg in (
        (["--tasks", "OpenDoor"], "needs two tasks or more"),
        (["--tasks", "household", "--methods", "oracle"], "scores one task at a time"),
    ):
        assert main([*argv, "--preset", "smoke", "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0]
    with pytest.raises(SystemExit):  # argparse: --task and --tasks exclude each other
        main(["--task", "OpenDoor", "--tasks", "household"])
    assert not (tmp_path / "x").exists()


def _task_results(env_id, rates):
    return {
        "env_id": env_id,
        "preset": {"train_preset": "smoke"},
        "splits": ["seen"],
        "methods": {m: {"splits": {"seen": {"mean": r, "std": 0.0}}, "errors": 0} for m, r in rates.items()},
    }


def test_the_leaderboard_averages_over_tasks_and_reads_a_multi_task_run(tmp_path):
    tasks = [
        _task_results("OpenDoor-v1", {"sgrv2": 50.0, "sgr": 20.0}),
        _task_results("OpenFridge-v1", {"sgrv2": 70.0}),
    ]
    (tmp_path / "results.json").write_text(json.dumps({"env_ids": ["OpenDoor-v1", "OpenFridge-v1"], "tasks": tasks}))
    assert load_results([str(tmp_path)]) == tasks
    md = render_markdown(tasks).splitlines()
    assert md[0].split(" | ")[-2] == "average (seen)"
    sgrv2 = next(line for line in md if line.startswith("| sgrv2"))
    sgr = next(line for line in md if line.startswith("| sgr |"))
    assert "| 60.0 |" in sgrv2 and "| - |" in sgr  # sgr was not scored on OpenFridge: no average
    assert "average" not in render_markdown(tasks[:1])


@pytest.mark.e2e
@pytest.mark.render
def test_a_multi_task_agent_end_to_end_on_the_smoke_preset(tmp_path, capsys):
    """Two household tasks: one sgrv2 trained on both datasets (language on), scored on each."""
    from eval.protocol import main

    run = tmp_path / "multi"
    argv = ["--tasks", "OpenDoor", "ToiletSeatUp", "--preset", "smoke", "--methods", "sgrv2", "--out", str(run)]
    assert main(argv) == 0
    cfg = json.loads((run / "train" / "sgrv2" / "seed0" / "config.json").read_text())
    assert [p.rsplit("/", 1)[-1] for p in cfg["data"]["datasets"]] == ["OpenDoor-v1", "ToiletSeatUp-v1"]
    assert cfg["model"]["language"] is True
    results = json.loads((run / "results.json").read_text())
    assert [r["env_id"] for r in results["tasks"]] == ["OpenDoor-v1", "ToiletSeatUp-v1"]
    assert set(results["average"]) == {"sgrv2", "oracle"}
    chosen = {json.dumps(r["methods"]["sgrv2"]["chosen_checkpoints"]) for r in results["tasks"]}
    assert len(chosen) == 1  # one agent, one checkpoint choice for every task
    counts = {}
    for task in ("OpenDoor", "ToiletSeatUp"):
        recs = load_episodes(run / "tasks" / task / "episodes.jsonl")
        counts[task] = len(recs)
        assert {r["task"] for r in recs} == {f"{task}-v1"}
        # the agent's run as seen from the task's directory: still true once the run is copied elsewhere
        assert json.loads((run / "tasks" / task / "protocol.json").read_text())["multi_task_run"] == "../.."
        assert {(r["method"], r["phase"]) for r in recs} == {
            ("sgrv2", "select"),
            ("sgrv2", "final"),
            ("oracle", "final"),
        }
    assert "average (seen)" in (run / "leaderboard.md").read_text()
    assert main(argv) == 0  # a rerun resumes: nothing left to run, no episode again
    for task, n in counts.items():
        assert len(load_episodes(run / "tasks" / task / "episodes.jsonl")) == n
