"""SGRv2: the locality head's shapes and losses, point weights, save/load, and overfitting real samples."""

import json
import math

import h5py
import pytest
import torch
from sgr_testutils import small_cfg

from sgr.data import keys
from sgr.data.synthetic import synthetic_batch
from sgr.policies import build_policy, get_method
from sgr.policies.sgrv2.modeling_sgrv2 import DIST_DIM, NUM_WEIGHTS, SGRv2Policy, vote_mode


def _cfg(language=True, **kw):
    cfg = small_cfg()
    cfg.model.set_method("sgrv2", cfg.train.preset)
    cfg.model.language = language
    for k, v in kw.items():
        setattr(cfg.model.policy, k, v)
    from sgr.config import RunConfig

    return RunConfig.from_dict(cfg.to_dict())


def _batch(cfg, b=3, seed=0):
    return synthetic_batch(cfg, get_method("sgrv2"), b, seed=seed, image_hw=(64, 64))


@pytest.mark.parametrize("language", [False, True])
def test_per_point_outputs_and_weights_sum_to_one(language):
    cfg = _cfg(language)
    pol = build_policy(cfg)
    assert isinstance(pol, SGRv2Policy)
    batch = _batch(cfg)
    enc = pol.encode(batch)
    n = cfg.data.num_points
    assert enc["point_trans"].shape == (3, n, 3)
    assert enc["distributions"].shape == (3, n, DIST_DIM)
    assert enc["weights"].shape == (3, n, NUM_WEIGHTS)
    assert torch.allclose(enc["weights"].sum(1), torch.ones(3, NUM_WEIGHTS), atol=1e-5)
    assert (enc["point_trans"] >= pol.box_lo - 1e-6).all() and (enc["point_trans"] <= pol.box_hi + 1e-6).all()
    out = pol.head_outputs(enc)
    assert out["trans"].shape == (3, 3) and out["rot"].shape == (3, 3, keys.ROT_BINS)
    assert out["open"].shape == (3, 2) and out["collide"].shape == (3, 2)
    # pooled outputs are log-probabilities of mixtures: they sum to one
    for k in ("rot", "open", "collide"):
        assert torch.allclose(out[k].exp().sum(-1), torch.ones(out[k].shape[:-1]), atol=1e-4), k
    # the pooled translation is the weighted mean of the per-point ones, so it lies in their hull
    t = enc["point_trans"] * pol.scale + pol.centre
    assert ((out["trans"] >= t.min(1).values - 1e-5) & (out["trans"] <= t.max(1).values + 1e-5)).all()


def test_instruction_changes_the_point_weights():
    cfg = _cfg(True)
    pol = build_policy(cfg).eval()
    b1 = _batch(cfg, b=2)
    b2 = dict(b1)
    b2[keys.B_TEXT_EMB] = torch.nn.functional.normalize(torch.randn_like(b1[keys.B_TEXT_EMB]), dim=-1)
    with torch.no_grad():
        for p in pol.locality.query.parameters():
            p.normal_(0, 0.5)
        w1, w2 = pol.encode(b1)["weights"], pol.encode(b2)["weights"]
    assert not torch.allclose(w1, w2)


def test_dense_losses_weight_points_near_the_target():
    cfg = _cfg(False)
    pol = build_policy(cfg)
    batch = _batch(cfg, b=2)
    loss, logs = pol(batch)
    assert torch.isfinite(loss) and logs["loss_dense"] > 0 and logs["loss_point_trans"] > 0
    loss.backward()
    assert all(p.grad is not None for n, p in pol.named_parameters() if n.startswith(("locality.", "decoder.")))
    # without dense supervision the loss is the pooled one alone
    cfg0 = _cfg(False, dense_loss=0.0)
    pol0 = build_policy(cfg0)
    pol0.load_state_dict(pol.state_dict())
    pol.train(), pol0.train()
    torch.manual_seed(0)
    l_full, lg = pol(batch)
    torch.manual_seed(0)
    l_pooled, lg0 = pol0(batch)
    assert "loss_dense" not in lg0
    assert torch.allclose(l_full - l_pooled, torch.tensor(lg["loss_dense"]), rtol=1e-3, atol=1e-3)
    # the per-point translation loss is the softmax(-d/T)-weighted L1: a hand computation agrees
    with torch.no_grad():
        enc = pol.encode(batch)
        pos = batch[keys.B_ACT_POS]
        pw = enc["p"] * pol.scale + pol.centre
        a = torch.softmax(-(pw - pos[:, None]).norm(dim=-1) / cfg.model.policy.temperature_trans, dim=1)
        tw = enc["point_trans"] * pol.scale + pol.centre
        want = (a * (tw - pos[:, None]).abs().mean(-1)).sum(1).mean()
        _, lg2 = pol(batch)
    assert abs(lg2["loss_point_trans"] - float(want)) < 1e-4


def test_grounding_attention_is_supervised_with_the_named_object():
    cfg = _cfg(True, grounding=True)
    pol = build_policy(cfg)
    batch = _batch(cfg, b=2)
    enc = pol.encode(batch)
    assert enc["grounding"].shape == (2, cfg.data.num_points)
    assert torch.allclose(enc["grounding"].sum(1), torch.ones(2), atol=1e-5)
    loss, logs = pol(batch)
    # the cross-entropy against softmax(-d / T), d the distance to the named object: by hand
    with torch.no_grad():
        g = batch[keys.B_GROUND_POS]
        pw = enc["p"] * pol.scale + pol.centre
        q = torch.softmax(-(pw - g[:, None]).norm(dim=-1) / cfg.model.policy.temperature_ground, dim=1)
        want = -(q * enc["grounding"].log()).sum(1).mean()
    assert abs(logs["loss_ground"] - float(want)) < 1e-3
    loss.backward()
    assert pol.locality.ground_key.weight.grad.abs().sum() > 0
    # an unknown position (NaN: the dataset has none) or a zero weight: no grounding loss
    unknown = dict(batch)
    unknown[keys.B_GROUND_POS] = torch.full_like(g, float("nan"))
    _, lg = pol(unknown)
    assert "loss_ground" not in lg and math.isfinite(lg["loss"])
    _, lg0 = build_policy(_cfg(True, grounding=True, grounding_loss=0.0))(batch)
    assert "loss_ground" not in lg0
    # without language, or switched off (the default), there is no grounding attention
    assert "grounding" not in build_policy(_cfg(False, grounding=True)).encode(_batch(_cfg(False), b=2))
    assert "grounding" not in build_policy(_cfg(True, grounding=False)).encode(batch)
    assert "grounding" not in build_policy(_cfg(True)).encode(batch)


def test_relational_offset_goes_towards_or_away_from_the_grounded_position():
    from sgr.policies.sgrv2.modeling_sgrv2 import _relational

    p = torch.tensor([[[0.0, 0.0, 0.1], [0.3, 0.4, 0.2]]])  # (1, 2, 3)
    where = torch.tensor([[0.6, 0.8, -0.5]])  # its height is never used
    o = torch.tensor([[[0.1, 0.0, 0.05], [0.0, 0.0, 0.0]]])
    q = p + o

    def raw(alpha, beta):
        return torch.cat([o, torch.full((1, 2, 1), alpha), torch.full((1, 2, 1), beta)], -1)

    # alpha, beta = 0: the plain offset
    assert torch.allclose(_relational(raw(0.0, 0.0), p, where), o)
    # beta = 1: all the way to the grounded position in x, y; the height stays q's
    t = p + _relational(raw(0.0, 1.0), p, where)
    assert torch.allclose(t[..., :2], where[:, None, :2].expand(1, 2, 2), atol=1e-6)
    assert torch.allclose(t[..., 2], q[..., 2])
    # alpha = -0.2: 0.2 further from it, horizontally, on the line through q
    t = p + _relational(raw(-0.2, 0.0), p, where)
    d_q = (where[:, None, :2] - q[..., :2]).norm(dim=-1)
    d_t = (where[:, None, :2] - t[..., :2]).norm(dim=-1)
    assert torch.allclose(d_t - d_q, torch.full_like(d_q, 0.2), atol=1e-6)
    assert torch.allclose(t[..., 2], q[..., 2])
    cross = (t[..., 0] - q[..., 0]) * (where[:, None, 1] - q[..., 1]) - (t[..., 1] - q[..., 1]) * (
        where[:, None, 0] - q[..., 0]
    )
    assert cross.abs().max() < 1e-6


def test_grounded_head_offsets_read_the_grounded_position():
    cfg = _cfg(True, grounding=True)
    torch.manual_seed(0)
    pol = build_policy(cfg)
    head = pol.locality
    with torch.no_grad():  # only beta: every point goes to the grounded position's x, y
        head.offset.weight.zero_()
        head.offset.bias.zero_()
        head.offset.bias[4] = 1.0
    enc = pol.encode(_batch(cfg, b=2))
    where = torch.einsum("bn,bnc->bc", enc["grounding"], enc["p"])
    t = enc["point_trans"]
    assert torch.allclose(t[..., :2], where[:, None, :2].expand_as(t[..., :2]), atol=1e-5)
    assert torch.allclose(t[..., 2], enc["p"][..., 2].clamp(pol.box_lo[2], pol.box_hi[2]), atol=1e-6)


def test_grounding_loss_moves_the_attention_onto_the_named_object():
    cfg = _cfg(True, grounding=True, dense_loss=0.0)
    torch.manual_seed(0)
    pol = build_policy(cfg).train()
    batch = _batch(cfg, b=4, seed=1)
    # the named object's points look alike (one image-feature cell, the others random) and
    # lie at different places in every scene: the attention must find them by what they look like
    near = (batch[keys.B_POINTS] - batch[keys.B_GROUND_POS][:, None]).norm(dim=-1) < 0.1
    batch[keys.B_PIXELS][near] = torch.tensor([0, 0, 0])
    batch[keys.B_IMAGE_FEATS][:, 0, :, 0, 0] = 3.0
    opt = torch.optim.Adam(pol.parameters(), lr=1e-3)  # the cpu preset's rate
    errs = []
    for _ in range(40):
        loss, logs = pol(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        errs.append(logs["ground_err_m"])
    assert errs[-1] < 0.5 * errs[0], errs[::8]


def test_vote_mode_lands_on_the_heavier_of_two_clusters():
    g = torch.Generator().manual_seed(0)
    a = torch.tensor([0.0, 0.0, 0.05]) + 0.01 * torch.randn(60, 3, generator=g)
    b = torch.tensor([0.2, 0.0, 0.05]) + 0.01 * torch.randn(40, 3, generator=g)
    votes, w = torch.cat([a, b])[None], torch.full((1, 100), 0.01)
    mean = (w.unsqueeze(-1) * votes).sum(1)
    mode = vote_mode(votes, w, 0.06)
    assert 0.06 < float(mean[0, 0]) < 0.1  # the plain mean: between the two, on neither
    assert torch.allclose(mode[0], a.mean(0), atol=1e-6)
    # weight moved onto the smaller cluster moves the mode there
    w2 = torch.cat([torch.full((60,), 0.3 / 60), torch.full((40,), 0.7 / 40)])[None]
    assert torch.allclose(vote_mode(votes, w2, 0.06)[0], b.mean(0), atol=1e-6)
    # one cluster (every vote within the radius of every other): the mode is the weighted mean
    w3 = torch.softmax(torch.randn(1, 60, generator=g), 1)
    assert torch.allclose(vote_mode(a[None], w3, 0.1), (w3.unsqueeze(-1) * a[None]).sum(1), atol=1e-6)


def test_eval_pools_the_translation_at_the_vote_mode_training_at_the_mean():
    cfg = _cfg(False)
    assert cfg.model.policy.vote_radius == 0.06
    pol = build_policy(cfg)
    batch = _batch(cfg)
    with torch.no_grad():
        pol.train()
        enc = pol.encode(batch)
        votes = enc["point_trans"] * pol.scale + pol.centre
        w = enc["weights"][..., 0]
        mean = (w.unsqueeze(-1) * votes).sum(1)
        assert torch.allclose(pol.head_outputs(enc)["trans"], mean, atol=1e-6)
        pol.eval()
        assert torch.allclose(pol.head_outputs(enc)["trans"], vote_mode(votes, w, 0.06), atol=1e-6)
        pol.cfg.model.policy.vote_radius = 0.0
        assert torch.allclose(pol.head_outputs(enc)["trans"], mean, atol=1e-6)


def test_a_configuration_stored_before_vote_radius_pools_every_vote():
    """Stored before schema versions (version 1, no vote_radius): the mean of every vote, as it
    acted then. Written by hand today without the field: the documented default."""
    from sgr.config import SCHEMA_VERSION, RunConfig

    d = _cfg(True).to_dict()
    assert d["schema_version"] == SCHEMA_VERSION
    assert RunConfig.from_stored(d).model.policy.vote_radius == 0.06
    del d["model"]["policy"]["vote_radius"]
    assert RunConfig.from_dict(d).model.policy.vote_radius == 0.06  # a hand-written config: today's default
    old = {k: v for k, v in d.items() if k != "schema_version"}  # as version 1 stored it: every section
    old["model"] = {**{k: v for k, v in d["model"].items() if k != "policy"}, "sgrv2": d["model"]["policy"]}
    assert RunConfig.from_stored(old).model.policy.vote_radius == 0.0
    with pytest.raises(ValueError, match="newer than this code"):
        RunConfig.from_stored({**d, "schema_version": SCHEMA_VERSION + 1})
    d["model"]["policy"]["vote_radius"] = -0.01
    with pytest.raises(ValueError, match="vote_radius"):
        RunConfig.from_dict(d)


def test_save_load_round_trip_is_exact(tmp_path):
    cfg = _cfg(True)
    pol = build_policy(cfg)
    batch = _batch(cfg)
    pol(batch)[0].backward()  # move BN statistics
    torch.save(pol.checkpoint_state(), tmp_path / "w.pt")
    pol2 = build_policy(cfg)
    pol2.load_checkpoint_state(torch.load(tmp_path / "w.pt", weights_only=True))
    pol.eval(), pol2.eval()
    with torch.no_grad():
        a, b = pol.head_outputs(pol.encode(batch)), pol2.head_outputs(pol2.encode(batch))
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_paper_size_builds_pointnext_xl_blocks():
    from sgr.config import RunConfig, preset
    from sgr.nn.pointnext import InvResMLP

    cfg = preset("paper")
    cfg.model.set_method("sgrv2", cfg.train.preset)
    cfg.model.encoder.name = "random"
    cfg = RunConfig.from_dict(cfg.to_dict())
    pn = cfg.model.point_net()
    assert pn.blocks == (1, 4, 7, 4, 4) and pn.strides == (1, 4, 4, 4, 4) and pn.width == 64
    assert cfg.model.policy.head_dim == 256
    pol = build_policy(cfg)
    n_blocks = sum(isinstance(m, InvResMLP) for m in pol.modules())
    assert n_blocks == 3 + 6 + 3 + 3
    # a forward at a reduced point count runs through every block
    cfg.data.num_points = 512
    batch = synthetic_batch(cfg, get_method("sgrv2"), 1, image_hw=(64, 64))
    pol.eval()
    with torch.no_grad():
        out = pol.head_outputs(pol.encode(batch))
    assert torch.isfinite(out["trans"]).all()


@pytest.mark.slow  # 400 training steps on rendered demos: about 300 s on two cores
def test_overfits_eight_real_samples_under_one_centimetre(real_reach_ds, tmp_path):
    """sgrv2 fits 8 rendered ReachShape decisions to under 1 cm within 400 steps."""
    from sgr.config import RunConfig
    from sgr.train import train

    cfg = _cfg(True)
    cfg.data.datasets = (str(real_reach_ds),)
    with h5py.File(real_reach_ds / keys.SAMPLES_FILE, "r") as f:  # the cameras the real dataset records
        cfg.data.cameras = tuple(str(c) for c in f.attrs[keys.ATTR_CAMERAS])
    cfg.data.num_points = 512
    cfg.model.bounds = tuple(json.loads((real_reach_ds / keys.META_FILE).read_text())["workspace_bounds"])
    cfg.augment.se3 = False
    cfg.augment.color_drop = 0.0
    cfg.augment.resample = False
    t = cfg.train
    t.iters, t.batch_size, t.lr, t.warmup, t.log_every, t.save_every = 400, 8, 1e-3, 20, 1, 400
    cfg = RunConfig.from_dict(cfg.to_dict())
    run = tmp_path / "run"
    train(cfg, run, progress=False)
    recs = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]
    best = min(r["trans_err_m"] for r in recs[-50:])
    assert best < 0.01, (recs[0]["trans_err_m"], best)


def test_target_pooling_takes_the_rotation_from_the_points_at_the_target():
    """``rotation_pool="target"``: the rotation, gripper and collision mixtures weigh each point by
    ``softmax(-d / temperature_pool)`` around the keyframe (training) or the pooled translation
    (inference); the learned weight no longer enters them."""
    import torch.nn.functional as F

    from sgr.policies.sgrv2.modeling_sgrv2 import _split_distributions

    cfg = _cfg(False, rotation_pool="target")
    pol = build_policy(cfg)
    batch = _batch(cfg)
    with torch.no_grad():
        enc = pol.encode(batch)
        p = enc["p"] * pol.scale + pol.centre
        target = p[:, 5] + 0.01  # a centimetre from one of the points

        def mixture(where):
            w = torch.softmax(-(p - where.unsqueeze(1)).norm(dim=-1) / 0.05, dim=1)
            rot = _split_distributions(enc["distributions"])[0]
            return torch.logsumexp(F.log_softmax(rot, -1) + torch.log(w)[..., None, None], dim=1)

        pol.train()
        out = pol.head_outputs(enc, target=target)
        assert torch.allclose(out["rot"], mixture(target), atol=1e-5)
        enc2 = dict(enc, weights=torch.softmax(torch.randn_like(enc["weights"]), 1))  # another learned weight
        assert torch.allclose(pol.head_outputs(enc2, target=target)["rot"], out["rot"], atol=1e-6)
        pol.eval()  # no target: around the translation the policy predicts
        out = pol.head_outputs(enc)
        assert torch.allclose(out["rot"], mixture(out["trans"]), atol=1e-5)
        pol.cfg.model.policy.rotation_pool = "learned"
        assert not torch.allclose(pol.head_outputs(enc)["rot"], out["rot"], atol=1e-3)
    pol.train()
    pol.cfg.model.policy.rotation_pool = "target"
    loss, _ = pol(batch)
    loss.backward()
    assert torch.isfinite(loss)
    with pytest.raises(ValueError, match="rotation_pool must be one of"):
        _cfg(False, rotation_pool="nearest")
