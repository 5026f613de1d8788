import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
import torch
from sgr_testutils import small_cfg

from sgr.config import RunConfig
from sgr.data import keys

REPO = Path(__file__).resolve().parents[2]


def _tiny(ds, iters, **train):
    cfg = small_cfg()
    cfg.data.datasets = (str(ds),)
    pn = cfg.model.point_net()
    pn.width, pn.nsample, pn.head_mlps = 8, 16, (64, 64)
    cfg.model.semantic_dim = 16
    cfg.train.iters = iters
    for k, v in train.items():
        setattr(cfg.train, k, v)
    return RunConfig.from_dict(cfg.to_dict())


def _cli(*args, env=None, timeout=600):
    e = dict(os.environ, HF_HUB_OFFLINE="1", **(env or {}))
    return subprocess.run(
        [sys.executable, "-m", "sgr.train", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=e,
        timeout=timeout,
    )


def _datasets(synth_ds):
    out = [pytest.param(synth_ds, id="synthetic")]
    real = os.environ.get("SGR_TEST_DATASET")  # e.g. a demos/ dataset; its first 10 samples are used
    if real:
        out.append(pytest.param(Path(real), id="real"))
    return out


def _first_ten(src: Path, dst: Path) -> Path:
    import h5py

    dst.mkdir(parents=True, exist_ok=True)
    with h5py.File(src / keys.SAMPLES_FILE, "r") as f, h5py.File(dst / keys.SAMPLES_FILE, "w") as g:

        def copy(name, obj):
            if isinstance(obj, h5py.Dataset):
                g.create_dataset(name, data=obj[:10])

        f.visititems(copy)
        for k, v in f.attrs.items():
            g.attrs[k] = v
    (dst / keys.META_FILE).write_text((src / keys.META_FILE).read_text())
    return dst


def test_loss_falls_on_ten_samples(synth_ds, tmp_path):
    from sgr.train import train

    sources = [synth_ds] + ([Path(os.environ["SGR_TEST_DATASET"])] if os.environ.get("SGR_TEST_DATASET") else [])
    for i, src in enumerate(sources):
        ds = src if src == synth_ds else _first_ten(src, tmp_path / f"real{i}")
        cfg = _tiny(ds, 200, batch_size=10, lr=1e-3, warmup=10, log_every=1, save_every=200)
        cfg.model.language = True
        run = tmp_path / f"run{i}"
        train(cfg, run, progress=False)
        losses = [json.loads(ln)["loss"] for ln in (run / "metrics.jsonl").read_text().splitlines()]
        assert len(losses) == 200
        start = sum(losses[:3]) / 3
        assert min(losses) < start / 3, (src, start, min(losses))


def test_run_outputs_and_exact_resume(synth_ds, tmp_path):
    from sgr.checkpoint import checkpoint_paths, load_policy, read_checkpoint
    from sgr.train import train

    straight = tmp_path / "straight"
    train(_tiny(synth_ds, 6, save_every=3, log_every=1), straight, progress=False)
    assert [s for s, _ in checkpoint_paths(straight)] == [3, 6]
    cfg_saved = RunConfig.from_json((straight / "config.json").read_text())
    assert cfg_saved.model.encoder_fingerprint
    recs = [json.loads(ln) for ln in (straight / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs] == list(range(1, 7)) and all("loss" in r for r in recs)
    assert any(p.name.startswith("events.out.tfevents") for p in (straight / "tb").iterdir())
    assert not list((straight / "checkpoints").glob(".*tmp*"))

    # stop at 3, resume to 6: identical weights and losses
    split = tmp_path / "split"
    train(_tiny(synth_ds, 6, save_every=3, log_every=1), split, progress=False)
    for p in list((split / "checkpoints").iterdir()):
        if p.name.endswith("6.pt"):
            p.unlink()
    state = read_checkpoint(checkpoint_paths(split)[-1][1])
    assert state["step"] == 3 and {"optimizer", "scheduler", "rng", "model", "config"} <= set(state)
    cfg = RunConfig.from_dict(state["config"])
    train(cfg, split, resume_state=state, progress=False)
    a = read_checkpoint(checkpoint_paths(straight)[-1][1])["model"]
    b = read_checkpoint(checkpoint_paths(split)[-1][1])["model"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    la = [json.loads(ln)["loss"] for ln in (straight / "metrics.jsonl").read_text().splitlines()]
    lb = [json.loads(ln)["loss"] for ln in (split / "metrics.jsonl").read_text().splitlines()]
    assert la == lb
    # the resumed run's clock goes on from the checkpoint's: time_s never falls
    tb = [json.loads(ln)["time_s"] for ln in (split / "metrics.jsonl").read_text().splitlines()]
    assert tb == sorted(tb) and tb[3] > tb[2] > 0
    pol = load_policy(checkpoint_paths(split)[-1][1])
    assert not pol.training


def test_cli_trains_resumes_and_reports_bad_input(synth_ds, tmp_path, capsys):
    from sgr.train import main

    run = tmp_path / "cli"
    base = [
        "--dataset",
        str(synth_ds),
        "--preset",
        "smoke",
        "--encoder",
        "random",
        "--encoder-size",
        "64",
        "--points",
        "128",
        "--out",
        str(run),
        "--no-progress",
        "--threads",
        "1",
    ]
    assert main([*base, "--iters", "2", "--save-every", "2"]) == 0
    assert (run / "checkpoints" / "step_00000002.pt").is_file() and (run / "config.json").is_file()
    capsys.readouterr()
    assert main([*base, "--iters", "3", "--save-every", "2"]) == 0
    assert "resuming from" in capsys.readouterr().err and (run / "checkpoints" / "step_00000003.pt").is_file()

    # bad input: one line on stderr, status 2 (the real exit path of a process: the Ctrl-C test's)
    assert main(["--dataset", str(tmp_path / "missing"), "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: dataset directory {tmp_path / 'missing'} does not exist"]
    for args, msg in [
        (["--dataset", str(tmp_path)], "no samples.h5"),
        ([*base, "--iters", "0"], "train.iters"),
        ([*base, "--points", "0"], "--points 0"),
        ([*base, "--iters", "4", "--warmup", "4"], "train.warmup"),
        ([*base, "--method", "sgrv2", "--vote-radius", "-1"], "sgrv2.vote_radius must be >= 0"),
        ([*base[:5], "effnet-lite0", "--encoder-size", "16"], "at least effnet-lite0's stride, 32 pixels"),
        (
            [
                "--dataset",
                str(synth_ds),
                "--encoder",
                "clip-rn50",
                "--clip-weights",
                str(tmp_path / "no.pt"),
                "--preset",
                "smoke",
            ],
            "--clip-weights",
        ),
    ]:
        if "--out" not in args:
            args = [*args, "--out", str(tmp_path / "y"), "--no-progress"]
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and msg in err[0], err


def test_train_args_are_the_command_line_typed(synth_ds, tmp_path):
    from sgr.train import TrainArgs, UserError, run

    out = tmp_path / "typed"
    argv = ["--dataset", str(synth_ds), "--preset", "smoke", "--encoder", "random", "--encoder-size", "64"]
    argv += ["--points", "128", "--iters", "2", "--save-every", "2", "--out", str(out), "--no-progress"]
    args = TrainArgs(
        dataset=str(synth_ds),
        preset="smoke",
        encoder="random",
        encoder_size=64,
        points=128,
        iters=2,
        save_every=2,
        out=out,
        no_progress=True,
    )
    assert TrainArgs.parse(argv) == args
    res = run(args)
    assert res["step"] == 2 and Path(res["checkpoint"]).is_file()
    again = run(args)  # finished: nothing trained, the same checkpoint named
    assert again["step"] == 2 and again["loss"] is None and again["checkpoint"] == res["checkpoint"]
    for bad, msg in [
        (dict(preset="huge"), "--preset 'huge'"),
        (dict(language="yes"), "--language 'yes'"),
        (dict(grounding="maybe"), "--grounding 'maybe'"),
        (dict(bounds=(0, 0, 0, 1, 1)), "--bounds takes 6 numbers"),
        (dict(dataset=()), "at least one --dataset"),
    ]:
        with pytest.raises(UserError, match=msg):
            TrainArgs(**{"dataset": str(synth_ds), "out": str(out), **bad})


def test_warmup_follows_short_runs(synth_ds, tmp_path):
    from sgr.train import build_parser, config_from_args

    def warmup(*extra):
        a = build_parser().parse_args(["--dataset", str(synth_ds), "--out", str(tmp_path), "--preset", "cpu", *extra])
        return config_from_args(a).train.warmup

    assert warmup() == 200  # the cpu preset's 2000 iterations keep its 200 warm-up steps
    assert warmup("--iters", "200") == 20  # a short run is not all warm-up
    assert warmup("--iters", "200", "--warmup", "50") == 50


def test_a_household_dataset_trains_with_yaw_and_colour_drop(synth_ds, tmp_path):
    """A dataset naming one object in several phrasings (a household task's: "phone") is single-task:
    yaw +-45 and colour drop 0.2. One naming several attributes (the synthetic reach's colours) is a
    generalization dataset: both off. Household runs before this rule trained with both off."""
    from sgr.train import build_parser, config_from_args

    house = tmp_path / "house"
    shutil.copytree(synth_ds, house)
    with h5py.File(house / keys.SAMPLES_FILE, "r+") as f:
        n = f[keys.INSTRUCTION].shape[0]
        phrasings = ["put the phone on the base", "place the phone onto its base"]
        for k, values in (
            (keys.TARGET_ATTRIBUTE, ["phone"] * n),
            (keys.INSTRUCTION, [phrasings[i % 2] for i in range(n)]),
        ):
            del f[k]
            f.create_dataset(k, data=values, dtype=h5py.string_dtype())

    def aug(*ds_and_flags):
        ds = [str(d) for d in ds_and_flags if isinstance(d, Path)]
        extra = [a for a in ds_and_flags if not isinstance(a, Path)]
        a = build_parser().parse_args(["--dataset", *ds, "--out", str(tmp_path / "run"), *extra])
        cfg = config_from_args(a)
        return cfg.augment.yaw_deg, cfg.augment.color_drop, cfg.model.language

    assert aug(house) == (45.0, 0.2, True)  # the phrasings vary: language on
    assert aug(synth_ds) == (0.0, 0.0, True)
    assert aug(house, "--yaw", "0", "--color-drop", "0") == (0.0, 0.0, True)
    assert aug(house, Path(synth_ds))[:2] == (45.0, 0.4)  # multi-task


def test_feat_drop_flag_reaches_the_semantic_branch_and_is_refused_without_one(synth_ds, tmp_path):
    from sgr.train import UserError, build_parser, config_from_args

    def drop(method, *extra):
        a = build_parser().parse_args(["--dataset", str(synth_ds), "--out", str(tmp_path), "--method", method, *extra])
        return config_from_args(a).augment.feat_drop

    assert drop("sgr") == 0.0 and drop("sgr-rgb-points", "--feat-drop", "0.5") == 0.5
    assert drop("pointnext-lfs", "--feat-drop", "0") == 0.0
    with pytest.raises(UserError, match="pointnext-lfs has no semantic branch to drop; the methods with one: "):
        drop("pointnext-lfs", "--feat-drop", "0.5")
    with pytest.raises(ValueError, match=r"augment.feat_drop must be a probability in \[0, 1\], got 1.5"):
        drop("sgr", "--feat-drop", "1.5")


def test_rotation_pool_flag_reaches_sgrv2(synth_ds, tmp_path):
    from sgr.train import build_parser, config_from_args

    def pool(*extra):
        a = build_parser().parse_args(["--dataset", str(synth_ds), "--out", str(tmp_path), "--method", "sgrv2", *extra])
        return config_from_args(a).model.policy.rotation_pool

    assert pool() == "learned" and pool("--rotation-pool", "target") == "target"
    with pytest.raises(SystemExit):  # argparse: one usage line, exit 2
        pool("--rotation-pool", "nearest")


def test_loss_rot_flag_weighs_the_rotation_loss(synth_ds, tmp_path):
    from sgr.train import build_parser, config_from_args
    from sgr.train_args import TrainArgs

    def weight(*extra):
        a = build_parser().parse_args(["--dataset", str(synth_ds), "--out", str(tmp_path), "--method", "sgrv2", *extra])
        return config_from_args(TrainArgs(**vars(a))).model.loss_rot

    assert weight() == 1.0 and weight("--loss-rot", "10") == 10.0 and weight("--loss-rot", "0") == 0.0
    for bad in ("-1", "nan"):
        with pytest.raises(SystemExit):  # argparse: one usage line, exit 2, before any work
            weight("--loss-rot", bad)


def test_several_tasks_boxes_train_in_their_union(synth_ds, tmp_path):
    from sgr.train import build_parser, config_from_args

    boxes = [(-0.4, -0.3, 0.005, 0.2, 0.3, 0.5), (-0.3, -0.6, 0.005, 0.1, 0.2, 0.6)]
    dirs = []
    for i, box in enumerate(boxes):
        d = tmp_path / f"task{i}"
        shutil.copytree(synth_ds, d)
        meta = json.loads((d / keys.META_FILE).read_text())
        (d / keys.META_FILE).write_text(json.dumps({**meta, "workspace_bounds": list(box)}))
        dirs.append(str(d))

    def bounds(*ds, extra=()):
        return config_from_args(
            build_parser().parse_args(["--dataset", *ds, "--out", str(tmp_path), *extra])
        ).model.bounds

    assert bounds(dirs[0]) == pytest.approx(boxes[0])
    assert bounds(*dirs) == pytest.approx((-0.4, -0.6, 0.005, 0.2, 0.3, 0.6))
    assert bounds(*dirs, extra=("--bounds", "-1", "-1", "0", "1", "1", "1")) == (-1, -1, 0, 1, 1, 1)


def test_grounding_flag_sets_the_sgrv2_attention(synth_ds, tmp_path):
    from sgr.train import build_parser, config_from_args

    def grounding(*extra, ds=synth_ds, method="sgrv2"):
        argv = ["--dataset", str(ds), "--out", str(tmp_path / "out"), "--method", method, *extra]
        return getattr(config_from_args(build_parser().parse_args(argv)).model.policy, "grounding", False)

    assert grounding("--grounding", "on") is True and grounding("--grounding", "off") is False
    # auto: off where the named sphere is the one reached (meta.json has no "relational") ...
    assert grounding() is False and grounding("--grounding", "auto") is False
    # ... on where the task says the instruction names what the action is relative to, the
    # instruction varies and every sample records where the named object is
    rel = tmp_path / "relational"
    shutil.copytree(synth_ds, rel)
    meta = json.loads((rel / keys.META_FILE).read_text())
    (rel / keys.META_FILE).write_text(json.dumps({**meta, "relational": True}))
    assert grounding(ds=rel) is True and grounding("--grounding", "off", ds=rel) is False
    assert grounding("--language", "off", ds=rel) is False
    assert grounding(ds=rel, method="pointnext-lfs") is False  # only sgrv2 has the attention (its policy entry)
    with h5py.File(rel / keys.SAMPLES_FILE, "a") as f:
        del f[keys.GROUND_POS]
    assert grounding(ds=rel) is False
    with pytest.raises(SystemExit):
        grounding("--grounding", "maybe")


def test_vote_radius_flag_and_resume(synth_ds, tmp_path):
    from sgr.config import RunConfig
    from sgr.train_args import TrainArgs, build_parser, config_from_args, resume_config

    def args(*extra):
        argv = ["--dataset", str(synth_ds), "--out", str(tmp_path / "out"), "--method", "sgrv2", *extra]
        return TrainArgs(**vars(build_parser().parse_args(argv)))

    assert config_from_args(args()).model.policy.vote_radius == 0.06
    assert config_from_args(args("--vote-radius", "0")).model.policy.vote_radius == 0.0
    # inference only: a run resumes with another radius, and keeps its own without the flag
    fresh = config_from_args(args())
    old = fresh.to_dict()  # as a run trained before the field (version 1: every section) stored it
    old["model"]["sgrv2"] = old["model"].pop("policy")
    del old["model"]["sgrv2"]["vote_radius"], old["schema_version"]  # it pooled every vote
    assert resume_config(old, args(), fresh, tmp_path).model.policy.vote_radius == 0.0
    assert resume_config(old, args("--vote-radius", "0.04"), fresh, tmp_path).model.policy.vote_radius == 0.04
    assert RunConfig.from_dict(fresh.to_dict()).model.policy.vote_radius == 0.06
    with pytest.raises(ValueError, match="sgrv2.vote_radius must be >= 0"):
        config_from_args(args("--vote-radius", "-1"))


@pytest.mark.e2e
def test_ddp_two_gloo_processes(synth_ds, tmp_path):
    run = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "sgr.train",
        "--dataset",
        str(synth_ds),
        "--preset",
        "smoke",
        "--encoder",
        "random",
        "--encoder-size",
        "64",
        "--points",
        "128",
        "--iters",
        "3",
        "--save-every",
        "3",
        "--out",
        str(run),
        "--no-progress",
        "--threads",
        "1",
        "--device",
        "cpu",
    ]
    env = dict(os.environ, HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env, timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-4000:]
    recs = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs] == [1, 2, 3]  # one writer (rank 0)
    state = torch.load(run / "checkpoints" / "step_00000003.pt", weights_only=True)
    assert not any(k.startswith("module.") for k in state["model"])


def test_another_run_in_the_same_out_is_refused(synth_ds, tmp_path, capsys):
    from sgr.train import main

    run = tmp_path / "run"
    base = [
        "--dataset",
        str(synth_ds),
        "--preset",
        "smoke",
        "--encoder",
        "random",
        "--encoder-size",
        "64",
        "--out",
        str(run),
        "--no-progress",
        "--threads",
        "1",
        "--iters",
        "2",
        "--save-every",
        "2",
    ]
    assert main([*base, "--points", "128"]) == 0
    before = sorted(p.name for p in (run / "checkpoints").iterdir())
    capsys.readouterr()
    for extra, needle in (
        (["--points", "256"], "data.num_points: 128 -> 256"),
        (["--points", "128", "--method", "pointnext-lfs"], "model.method: 'sgr' -> 'pointnext-lfs'"),
        (["--points", "128", "--seed", "1"], "train.seed: 0 -> 1"),
    ):
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0] and "--overwrite" in err[0], err
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == before  # nothing touched
    assert main([*base, "--points", "128", "--iters", "3"]) == 0  # a longer run of the same is a resume
    assert main([*base, "--points", "256", "--overwrite"]) == 0
    saved = RunConfig.from_json((run / "config.json").read_text())
    assert saved.data.num_points == 256 and [p.name for p in (run / "checkpoints").iterdir()] == ["step_00000002.pt"]
    (tmp_path / "file").write_text("x")
    assert main([*base[:8], "--out", str(tmp_path / "file"), "--iters", "2"]) == 2
    assert "is a file" in capsys.readouterr().err
    from sgr.utils.paths import run_lock

    metrics = (run / "metrics.jsonl").read_text()
    with run_lock(run):  # another process training into it: refused, nothing written
        assert main([*base, "--points", "256", "--iters", "4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--out {run} is in use by another process" in err[0], err
    assert (run / "metrics.jsonl").read_text() == metrics


def test_cameras_default_to_the_datasets_own(synth_ds, tmp_path):
    """Without --cameras a run takes the cameras the dataset records, in its order; datasets that record
    different ones need --cameras."""
    from sgr.data.synthetic import write_synthetic_dataset
    from sgr.train import UserError, build_parser, config_from_args

    def cfg(*args):
        return config_from_args(build_parser().parse_args(["--out", str(tmp_path / "run"), *args]))

    with h5py.File(synth_ds / keys.SAMPLES_FILE, "r") as f:
        recorded = tuple(str(c) for c in f.attrs[keys.ATTR_CAMERAS])
    assert cfg("--dataset", str(synth_ds)).data.cameras == recorded
    assert cfg("--dataset", str(synth_ds), "--cameras", recorded[1]).data.cameras == (recorded[1],)
    two = write_synthetic_dataset(tmp_path / "two", 2, cameras=("a", "b"), image_size=(16, 16))
    with pytest.raises(UserError, match="pass --cameras"):
        cfg("--dataset", str(synth_ds), str(two))


@pytest.mark.e2e
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_exits_130_in_one_line_and_the_rerun_ends_as_an_uninterrupted_run(synth_ds, tmp_path, interrupter, sig):
    import shutil

    from sgr.checkpoint import checkpoint_paths, read_checkpoint
    from sgr.train import main

    ds = tmp_path / "ds"
    shutil.copytree(synth_ds, ds)  # the caches are built beside it by the interrupted run
    args = ["--dataset", str(ds), "--preset", "smoke", "--encoder", "random", "--encoder-size", "64"]
    args += ["--points", "128", "--iters", "60", "--save-every", "5", "--threads", "1", "--no-progress"]
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "sgr.train", *args, "--out", str(run)]
    rc, _, err = interrupter.run(cmd, lambda: len(checkpoint_paths(run)) >= 1, cwd=REPO, sig=sig)
    interrupter.assert_interrupted(rc, err, "sgr.train", sig)
    stopped = checkpoint_paths(run)[-1][0]
    assert stopped < 60, "interrupted too late to test resuming"
    for d in (run, ds):  # no temporary file anywhere (checkpoints, metrics, caches)
        assert not [p for p in d.rglob("*") if "tmp" in p.name], sorted(d.rglob("*"))
    res = _cli(*args, "--out", str(run))
    assert res.returncode == 0 and f"step {stopped}" in res.stderr, res.stderr[-2000:]
    assert main([*args, "--out", str(tmp_path / "straight")]) == 0
    a = read_checkpoint(checkpoint_paths(run)[-1][1])["model"]
    b = read_checkpoint(checkpoint_paths(tmp_path / "straight")[-1][1])["model"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_non_finite_input_is_refused_and_a_non_finite_loss_stops_training(synth_ds, tmp_path, capsys):
    """``--lr inf`` is refused before any work; a loss that turns non-finite stops the run in one line at
    that step, before the update, so every checkpoint it kept holds finite weights."""
    from sgr.checkpoint import checkpoint_paths
    from sgr.train import main

    base = ["--dataset", str(synth_ds), "--preset", "smoke", "--encoder", "random", "--encoder-size", "64"]
    base += ["--points", "128", "--no-progress", "--threads", "1", "--out", str(tmp_path / "run")]
    for flag in (["--lr", "inf"], ["--lr", "nan"], ["--yaw", "nan"], ["--vote-radius", "inf"]):
        with pytest.raises(SystemExit) as e:
            main([*base, *flag])
        assert e.value.code == 2 and "invalid finite number value" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    assert main([*base, "--lr", "1e30", "--iters", "8", "--save-every", "1", "--warmup", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "training stopped" in err[0] and "the last good checkpoint is" in err[0], err
    kept = checkpoint_paths(tmp_path / "run")
    assert len(kept) < 8
    for _, path in kept:
        state = torch.load(path, map_location="cpu", weights_only=False)["model"]
        assert all(torch.isfinite(v).all() for v in state.values() if torch.is_tensor(v) and v.is_floating_point())


def test_a_checkpoint_acts_on_its_training_instructions_without_the_text_encoder(synth_ds, tmp_path, monkeypatch):
    """Training stores every instruction's cached sentence embedding in the checkpoint; the loaded
    policy answers those from it (no text encoder built), and any other through the encoder."""
    from sgr.checkpoint import load_policy, read_checkpoint
    from sgr.data.files import read_strings
    from sgr.nn.encoders.base import FrozenEncoder
    from sgr.train import train

    cfg = _tiny(synth_ds, 2, save_every=2, warmup=1)
    cfg.model.language = True
    out = train(cfg, tmp_path / "run", progress=False)
    stored = read_checkpoint(out["checkpoint"])["sentences"]
    with h5py.File(synth_ds / keys.SAMPLES_FILE, "r") as f:
        instructions = sorted(set(read_strings(f[keys.INSTRUCTION])))
    assert stored["texts"] == instructions and stored["embeddings"].shape[0] == len(instructions)

    pol = load_policy(out["checkpoint"])
    calls = []
    real = FrozenEncoder.encode_text
    monkeypatch.setattr(
        FrozenEncoder, "encode_text", lambda self, texts: calls.append(list(texts)) or real(self, texts)
    )
    got = pol._text_embedding({keys.B_INSTRUCTION: [instructions[0], instructions[-1]]})
    assert calls == []
    torch.testing.assert_close(got, stored["embeddings"][[0, -1]], rtol=0, atol=0)
    fresh = pol._text_embedding({keys.B_INSTRUCTION: [instructions[0], "a sentence it never trained on"]})
    assert calls == [[instructions[0], "a sentence it never trained on"]]
    torch.testing.assert_close(fresh[0], stored["embeddings"][0], rtol=1e-5, atol=1e-6)
