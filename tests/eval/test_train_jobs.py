"""``eval.protocol --train-jobs``: a run's trainings at once, each in a process of its own."""

import pytest

from eval.protocol import PRESETS, TrainingFailed, ensure_all_trained
from eval.protocol.pipeline import _logged_step

KEYS = [("sgr", 0), ("pointnext-lfs", 0)]
CAMERAS = ("view0", "view1", "view2", "wrist")
"""the synthetic dataset's"""


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from sgr.data.synthetic import write_synthetic_dataset

    return write_synthetic_dataset(tmp_path_factory.mktemp("synth") / "ds", 6, image_size=(64, 64), seed=3)


@pytest.mark.e2e
@pytest.mark.readme  # `make demo` trains its two methods so
def test_trainings_at_once_give_the_weights_of_trainings_one_after_another(synth, tmp_path):
    import torch

    from sgr.checkpoint import read_checkpoint
    from sgr.utils.phases import recording
    from sgr.utils.threads import threads_per_worker

    p = PRESETS["smoke"]
    threads = torch.get_num_threads()
    torch.set_num_threads(threads_per_worker(2))  # what each of two jobs gets
    try:
        one = ensure_all_trained(tmp_path / "one", [synth], KEYS, p, "cpu", CAMERAS, progress=False, jobs=1)
    finally:
        torch.set_num_threads(threads)
    with recording() as timed:
        both = ensure_all_trained(tmp_path / "both", [synth], KEYS, p, "cpu", CAMERAS, progress=False, jobs=2)
    assert "training, 2 at once" in timed.seconds and not [k for k in timed.seconds if k.startswith("training ")]
    for key in KEYS:
        assert [s for s, _ in one[key]] == [s for s, _ in both[key]] == [2, 4]
        a, b = (read_checkpoint(ck[key][-1][1])["model"] for ck in (one, both))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), key
    # finished: a second call trains nothing and returns the same checkpoints
    assert ensure_all_trained(tmp_path / "both", [synth], KEYS, p, "cpu", CAMERAS, progress=False, jobs=2) == both


def test_bad_input_fails_before_any_process_starts_and_names_the_training(synth, tmp_path):
    with pytest.raises(TrainingFailed, match=r"training sgr seed 0 failed: .*no-such-encoder"):
        ensure_all_trained(
            tmp_path, [synth], KEYS, PRESETS["smoke"], "cpu", CAMERAS, {"encoder": "no-such-encoder"}, jobs=2
        )
    assert not (tmp_path / "train").exists()


def test_the_progress_bar_reads_the_last_logged_step(tmp_path):
    assert _logged_step(tmp_path) == 0  # nothing logged yet
    (tmp_path / "metrics.jsonl").write_text('{"step": 10, "loss": 1.0}\n{"step": 20, "loss": 0.5}\n{"st')
    assert _logged_step(tmp_path) == 20  # a line being written is passed over


def test_train_jobs_is_validated(capsys):
    from eval.protocol import main

    assert main(["--task", "ReachShape", "--train-jobs", "0", "--out", "/nonexistent/x"]) == 2
    assert capsys.readouterr().err.strip() == "eval.protocol: --train-jobs 0: must be >= 1"


@pytest.mark.e2e
@pytest.mark.render
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_stops_every_training_and_the_rerun_finishes_them(tmp_path, interrupter, sig):
    """Ctrl-C (or a scheduler's SIGTERM to the job) while two trainings run: status 130 (143), one
    line, no traceback from any process, no temporary file; the same command then resumes both and
    finishes the run."""
    import subprocess
    import sys

    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "eval.protocol", "--task", "ReachShape", "--preset", "smoke", "--no-oracle"]
    cmd += ["--methods", "sgr", "pointnext-lfs", "--iters", "400", "--save-every", "200", "--train-jobs", "2"]
    cmd += ["--out", str(run)]
    dirs = [run / "train" / m / f"seed{s}" for m, s in KEYS]
    rc, _, err = interrupter.run(cmd, lambda: all(_logged_step(d) >= 1 for d in dirs), sig=sig)
    interrupter.assert_interrupted(rc, err, "eval.protocol", sig)
    assert not [p for p in run.rglob("*") if "tmp" in p.name or p.name.endswith(".partial")]
    assert all(_logged_step(d) < 400 for d in dirs)
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert all(_logged_step(d) == 400 for d in dirs)
