"""Every registered method through the one trainer: train, save, reload exactly, predict a decodable action."""

import h5py
import numpy as np
import pytest
import torch
from sgr_testutils import small_cfg

from sgr.config import RunConfig
from sgr.data import keys
from sgr.data.action import KeyframeAction
from sgr.data.synthetic import synthetic_batch
from sgr.policies import WeightsUnavailable, build_policy, get_method, method_names

NEEDS_WEIGHTS = [m for m in method_names() if get_method(m).weights]
TRAINABLE = [m for m in method_names() if not get_method(m).weights]


def _tiny(method, ds=None, language=False):
    cfg = small_cfg(num_points=128)
    cfg.model.set_method(method, cfg.train.preset)
    cfg.model.language = language
    if ds is not None:
        cfg.data.datasets = (str(ds),)
    pn = cfg.model.point_net()
    if pn is not None:
        pn.width, pn.nsample, pn.head_mlps = 8, 16, (64, 64)
    if hasattr(cfg.model.policy, "head_mlps"):
        cfg.model.policy.head_mlps = (64, 64)
    cfg.model.semantic_dim = 16
    cfg.train.iters, cfg.train.save_every, cfg.train.log_every, cfg.train.warmup = 2, 2, 1, 1
    return RunConfig.from_dict(cfg.to_dict())


def _obs(ds, cams):
    with h5py.File(ds / keys.SAMPLES_FILE, "r") as f:
        obs = {keys.obs_key(c, fld): f[keys.obs_key(c, fld)][0] for c in cams for fld in keys.CAMERA_FIELDS}
        obs[keys.PROPRIO] = f[keys.PROPRIO][0]
        obs[keys.INSTRUCTION] = f[keys.INSTRUCTION][0].decode()
    return obs


def _assert_action(a: KeyframeAction, lead=()):
    assert a.pos.shape == (*lead, 3) and a.quat.shape == (*lead, 4)
    assert np.all(np.isfinite(a.pos)) and np.allclose(np.linalg.norm(a.quat, axis=-1), 1, atol=1e-5)
    assert set(np.atleast_1d(a.open).tolist()) <= {0, 1} and set(np.atleast_1d(a.ignore_collisions).tolist()) <= {0, 1}


def _roundtrip(cfg, tmp_path):
    """A few optimizer steps, checkpoint_state through a file, rebuild: identical outputs."""
    pol = build_policy(cfg)
    batch = synthetic_batch(cfg, get_method(cfg.model.method), 3, seed=1, image_hw=(64, 64))
    opt = torch.optim.AdamW(pol.trainable_parameters(), 1e-3)
    for _ in range(2):
        loss, logs = pol(batch)
        assert torch.isfinite(loss) and {"loss", "loss_trans", "trans_err_m", "rot_acc"} <= set(logs)
        opt.zero_grad()
        loss.backward()
        opt.step()
    torch.save({"config": cfg.to_dict(), "model": pol.checkpoint_state()}, tmp_path / "c.pt")
    state = torch.load(tmp_path / "c.pt", weights_only=True)
    pol2 = build_policy(RunConfig.from_dict(state["config"]))
    pol2.load_checkpoint_state(state["model"])
    pol.eval()
    pol2.eval()
    with torch.no_grad():
        a, b = pol.head_outputs(pol.encode(batch)), pol2.head_outputs(pol2.encode(batch))
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.mark.parametrize("method", TRAINABLE)
def test_method_trains_saves_reloads_and_predicts(method, synth_ds, tmp_path):
    from sgr.checkpoint import load_policy
    from sgr.train import train

    cfg = _tiny(method, synth_ds, language=method in ("peract", "densefusion"))
    _roundtrip(cfg, tmp_path)
    out = train(cfg, tmp_path / "run", progress=False)
    assert out["step"] == 2 and np.isfinite(out["loss"])
    pol = load_policy(out["checkpoint"])
    assert not pol.training and type(pol) is type(build_policy(cfg))
    obs = _obs(synth_ds, cfg.data.cameras)
    a = pol.predict_action(obs)
    _assert_action(a)
    assert np.all(a.pos >= np.asarray(cfg.model.bounds[:3]) - 1e-4) and np.all(
        a.pos <= np.asarray(cfg.model.bounds[3:]) + 1e-4
    )
    batched = {k: np.stack([v, v]) if not isinstance(v, str) else [v, v] for k, v in obs.items()}
    ab = pol.predict_action(batched)
    _assert_action(ab, (2,))
    assert np.allclose(ab.pos[0], a.pos, atol=1e-5)


def test_variants_differ_from_sgr_where_they_say():
    from sgr.policies.densefusion.modeling_densefusion import DenseFusionPolicy
    from sgr.policies.peract.modeling_peract import PerActPolicy

    lfs = build_policy(_tiny("pointnext-lfs"))
    assert not lfs.uses_semantics and lfs.point_features.rgb is not None
    assert build_policy(_tiny("sgr-rgb-points")).point_features.rgb is not None
    df = build_policy(_tiny("densefusion"))
    assert isinstance(df, DenseFusionPolicy) and df.uses_semantics
    assert all(p.requires_grad for p in df.scratch.parameters())
    cfg = _tiny("densefusion")
    batch = synthetic_batch(cfg, get_method("densefusion"), 2, image_hw=(64, 64))
    feats, _ = df._image_features(batch)
    from sgr.nn.encoders import encoder_class

    enc = encoder_class(cfg.model.encoder.name)
    assert feats.shape == (
        2,
        len(cfg.data.cameras),
        enc.dense_dim(False),
        *enc.feature_hw(cfg.model.encoder.image_size),
    )
    pa = build_policy(_tiny("peract"))
    assert isinstance(pa, PerActPolicy)
    v = _tiny("peract").model.policy.voxel_size
    pb = synthetic_batch(_tiny("peract"), get_method("peract"), 2, image_hw=(64, 64))
    assert pa.encode(pb).shape == (2, pa.global_dim + v**3)


def test_voxelize_places_points_in_their_cells():
    from sgr.policies.peract.modeling_peract import voxelize

    # one camera looking down -z from (0, 0, 1): every pixel at depth 1 lands on the plane z = 0
    h = w = 8
    intr = torch.tensor([[4.0, 0, 4], [0, 4.0, 4], [0, 0, 1]]).view(1, 1, 3, 3)
    extr = torch.tensor([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 1]]).view(1, 1, 3, 4)
    depth = torch.ones(1, 1, h, w)
    rgb = torch.full((1, 1, h, w, 3), 255, dtype=torch.uint8)
    g = voxelize(rgb, depth, intr, extr, torch.tensor([-1.0, -1, -0.5, 1, 1, 0.5]), 4)
    assert g.shape == (1, 7, 4, 4, 4)
    occ = g[0, 3]
    assert occ[:, :, 2].sum() > 0 and occ[:, :, [0, 1, 3]].sum() == 0  # z = 0 is cell 2 of [-0.5, 0.5)
    assert torch.allclose(g[0, :3][:, occ > 0], torch.ones(1))  # white
    assert torch.all(g[0, :3][:, occ == 0] == 0)


def test_peract_translation_is_the_argmax_cell():
    cfg = _tiny("peract")
    pol = build_policy(cfg)
    v = cfg.model.policy.voxel_size
    pos = torch.tensor([[0.0, 0.1, 0.2], [-0.6, -0.45, 0.9]])
    cells = pol.target_cells(pos)
    centres = pol.cell_centres(cells)
    size = (pol.bounds[3:] - pol.bounds[:3]) / v
    assert torch.all((centres - pos).abs() <= size / 2 + 1e-6)
    q = torch.full((2, v**3), -5.0)
    q[torch.arange(2), cells] = 5.0
    out = pol.head_outputs(torch.cat([torch.zeros(2, pol.global_dim), q], 1))
    assert torch.allclose(out["trans"], centres)


def test_peract_training_shifts_scene_and_target_together():
    from sgr.data import pointcloud

    cfg = _tiny("peract")
    pol = build_policy(cfg)
    torch.manual_seed(0)
    b, k, h, w = 3, 2, 4, 5
    rot = torch.linalg.qr(torch.randn(b, k, 3, 3))[0]
    extr = torch.cat([rot, torch.randn(b, k, 3, 1)], -1)
    lo, hi = pol.bounds[:3], pol.bounds[3:]
    pos = torch.stack([(lo + hi) / 2, (lo + hi) / 2, hi])  # the last one at the box's corner
    batch = {
        keys.EXTRINSIC: extr,
        keys.B_ACT_POS: pos,
        keys.DEPTH: torch.rand(b, k, h, w) + 0.5,
        keys.INTRINSIC: torch.eye(3).expand(b, k, 3, 3),
    }
    pol.train()
    out = pol.shift_batch(batch)
    s = out[keys.B_ACT_POS] - pos
    assert torch.all(s.abs() <= cfg.augment.translation) and float(s[:2].abs().sum()) > 0
    assert torch.all((out[keys.B_ACT_POS] >= lo) & (out[keys.B_ACT_POS] <= hi))  # the target stays in the box
    for i in range(b):  # every camera's points moved by the sample's shift
        before = pointcloud.multiview_points(batch[keys.DEPTH][i], batch[keys.INTRINSIC][i], extr[i])[0]
        after = pointcloud.multiview_points(batch[keys.DEPTH][i], batch[keys.INTRINSIC][i], out[keys.EXTRINSIC][i])[0]
        assert torch.allclose(after - before, s[i].expand_as(before), atol=1e-4)
    pol.eval()
    assert pol.shift_batch(batch) is batch  # evaluation sees the scene as it is
    pol.train()
    cfg.augment.se3 = False
    assert pol.shift_batch(batch) is batch


def test_peract_film_starts_as_peract_and_conditions_every_voxel_on_the_sentence():
    cfg = _tiny("peract", language=True)
    assert cfg.model.policy.lang_film  # the smoke and cpu presets turn it on
    off = RunConfig.from_dict(cfg.to_dict())
    off.model.policy.lang_film = False
    film, plain = build_policy(cfg), build_policy(off)
    assert plain.film is None
    plain.load_state_dict({k: v for k, v in film.state_dict().items() if not k.startswith("film.")})
    film.eval(), plain.eval()
    batch = dict(synthetic_batch(cfg, get_method("peract"), 2, image_hw=(64, 64)))
    dim = film.film.in_features
    batch[keys.B_TEXT_EMB] = torch.nn.functional.normalize(torch.randn(2, dim), dim=-1)
    with torch.no_grad():
        assert torch.equal(film.encode(batch), plain.encode(batch))  # zero-initialised: PerAct's network
        torch.nn.init.normal_(film.film.weight)
        moved = film.encode(batch)
        other = dict(batch, **{keys.B_TEXT_EMB: -batch[keys.B_TEXT_EMB]})
        assert not torch.allclose(moved, plain.encode(batch))
        assert not torch.allclose(moved, film.encode(other))  # another sentence, another Q-map


@pytest.mark.parametrize("method", NEEDS_WEIGHTS)
def test_weights_methods_refuse_without_weights(method, synth_ds, tmp_path, capsys):
    from sgr.train import main

    with pytest.raises(WeightsUnavailable) as e:
        build_policy(_tiny(method))
    assert "cannot be had here" in str(e.value) and "\n" not in str(e.value)
    args = [
        "--dataset",
        str(synth_ds),
        "--method",
        method,
        "--preset",
        "smoke",
        "--encoder",
        "random",
        "--encoder-size",
        "64",
        "--out",
        str(tmp_path / "run"),
        "--no-progress",
    ]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {method}:") and "cannot be had here" in err[0]
    assert main([*args, "--weights", str(tmp_path / "missing.pt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0]
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_r3m_loads_a_checkpoint_in_r3m_format(tmp_path):
    """The loader on a file of R3M's layout (random trunk weights, written here only to test the format)."""
    import torchvision

    from sgr.policies.r3m.modeling_r3m import R3MPolicy

    net = torchvision.models.resnet50(weights=None)
    sd = {f"module.convnet.{k}": v for k, v in net.state_dict().items() if not k.startswith("fc.")}
    sd["module.lang_rew.0.weight"] = torch.zeros(1)
    torch.save({"r3m": sd}, tmp_path / "model.pt")
    cfg = _tiny("r3m")
    cfg.model.pretrained_weights = str(tmp_path / "model.pt")
    cfg.data.cameras = ("front",)
    cfg = RunConfig.from_dict(cfg.to_dict())
    pol = build_policy(cfg)
    assert isinstance(pol, R3MPolicy) and not any(p.requires_grad for p in pol.encoder.parameters())
    assert not any(k.startswith("encoder.") for k in pol.checkpoint_state())
    _roundtrip(cfg, tmp_path)
    pol.train()
    assert not pol.encoder.training
    torch.save({"r3m": {"module.convnet.conv1.weight": torch.zeros(64, 3, 7, 7)}}, tmp_path / "bad.pt")
    cfg.model.pretrained_weights = str(tmp_path / "bad.pt")
    with pytest.raises(WeightsUnavailable, match="no R3M ResNet-50 trunk"):
        build_policy(cfg)


@pytest.mark.parametrize(
    "method",
    # the demo's method in the default run; the others (peract alone about 8 s) in the slow tier
    [m if m == "sgrv2" else pytest.param(m, marks=pytest.mark.slow) for m in method_names()],
)
def test_bench_covers_every_method(method, capsys):
    from sgr.bench import main

    # PointNeXt-XL's strides 4^4 leave one point of 256 (BatchNorm then needs two clouds)
    points, batch = ("256", "2") if method == "sgrv2" else ("128", "1")
    args = [
        "--method",
        method,
        "--batch",
        batch,
        "--points",
        points,
        "--voxels",
        "10",
        "--iters",
        "1",
        "--warmup",
        "0",
        "--encoder",
        "random",
        "--device",
        "cpu",
    ]
    rc = main(args)
    out, err = capsys.readouterr()
    if get_method(method).weights:
        assert rc == 2 and len(err.strip().splitlines()) == 1 and "cannot be had here" in err
    else:
        lines = out.strip().splitlines()
        assert rc == 0 and lines[-2].startswith("step_s=") and lines[-1].startswith("peak_mem_mb="), out + err
