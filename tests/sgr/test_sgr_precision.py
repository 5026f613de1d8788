"""Mixed precision (``train.precision``): the autocast a run names, the fused kernel under it, and every
method's loss and checkpoint in bf16 and fp16 beside fp32 at a tiny size."""

import json

import pytest
import torch
import torch.nn as nn
from sgr_testutils import small_cfg

from sgr.config import RunConfig
from sgr.data.synthetic import synthetic_batch
from sgr.nn import precision
from sgr.nn.grouped_mlp import grouped_mlp_max, transpose_order
from sgr.policies import build_policy, get_method, method_names

TRAINABLE = [m for m in method_names() if not get_method(m).weights]


def _grouped_inputs(seed=0):
    g = torch.Generator().manual_seed(seed)
    b, n, m, k, m1, m2 = 2, 128, 32, 8, 16, 32
    s = (torch.randn(b, n, m1, generator=g) + 1).requires_grad_()
    c = torch.randn(b, m, m1, generator=g).requires_grad_()
    nbr = torch.randint(0, n, (b, m, k), generator=g)
    nbr[:, :, -2:] = nbr[:, :, :1]  # ball query pads with the first neighbour: exact ties in the max
    w2 = torch.randn(m2, m1, generator=g).requires_grad_()
    bn1, bn2 = nn.BatchNorm1d(m1), nn.BatchNorm1d(m2)
    with torch.no_grad():
        bn2.weight[:4] *= -1  # a negative gamma: the kernel's sign flip
    return s, c, nbr, w2, bn1, bn2


def _grouped(inputs, prec, fused):
    s, c, nbr, w2, bn1, bn2 = inputs
    params = (s, c, w2, bn1.weight, bn1.bias, bn2.weight, bn2.bias)
    for t in params:
        t.grad = None
    with precision.autocast("cpu", prec):
        if fused:
            out = grouped_mlp_max(s, c, nbr, w2, bn1, bn2, transpose_order(nbr), rows_per_chunk=100)
        else:  # the plain computation (SetAbstraction's fused=False reference) under the same autocast
            x = torch.stack([s[i][nbr[i]] for i in range(s.shape[0])]) - c.unsqueeze(2)
            y = torch.relu(bn1(x.reshape(-1, x.shape[-1])))
            out = bn2(nn.functional.linear(y, w2)).reshape(*nbr.shape[:2], nbr.shape[2], -1).amax(2)
    out = out.float()
    (out.square().sum() + out.sum()).backward()
    return [out.detach()] + [t.grad.clone() for t in params]


def _rel(a, b):
    return float((a - b).norm() / b.norm())


def test_the_fused_kernel_under_bf16_stays_near_autocasts_own_computation():
    """fp32: the fused kernel equals the plain computation to float rounding. bf16: its output and
    gradients are float32, the output within bf16's rounding of fp32's, the inputs' gradients as near
    as the plain computation's under the same autocast, the weights' within a few percent (measured:
    1.2, 2.9 and 4.0% for W2, gamma1 and beta1 where the plain computation gives 1.1, 0.6 and 0.7%):
    the reduced type reaches the two products, not the statistics."""
    inputs = _grouped_inputs()
    ref = _grouped(inputs, "fp32", fused=False)
    for a, b in zip(_grouped(inputs, "fp32", fused=True), ref):
        assert _rel(a, b) < 1e-4
    plain = _grouped(inputs, "bf16", fused=False)
    fused = _grouped(inputs, "bf16", fused=True)
    assert all(t.dtype == torch.float32 for t in fused)
    assert _rel(fused[0], ref[0]) < 0.01  # the output: bf16's 8 bits of mantissa
    for f, p, r in zip(fused[1:3], plain[1:3], ref[1:3]):  # the inputs' gradients: as near as autocast's
        assert _rel(f, r) < 2 * _rel(p, r), (_rel(f, r), _rel(p, r))
    for f, r in zip(fused[3:], ref[3:]):  # the weights': within bf16's few percent
        assert _rel(f, r) < 0.06, _rel(f, r)
    assert _rel(fused[1], _grouped(inputs, "fp32", fused=True)[1]) > 0  # it did run in bf16


@pytest.mark.parametrize("method", TRAINABLE)
@pytest.mark.parametrize("prec", ["bf16", "fp16"])
def test_every_method_trains_in_reduced_precision_with_float32_weights(method, prec, tmp_path):
    """One step's loss within a few percent of fp32's on the same batch and weights; the parameters,
    their gradients and the checkpoint stay float32; the saved policy loads and acts in any precision."""
    cfg = small_cfg()
    cfg.model.set_method(method, cfg.train.preset)
    cfg.model.language = True
    cfg = RunConfig.from_dict(cfg.to_dict())
    batch = synthetic_batch(cfg, get_method(method), 3, seed=1, image_hw=(64, 64))
    torch.manual_seed(0)
    pol = build_policy(cfg).train()
    state = {k: v.clone() for k, v in pol.checkpoint_state().items()}
    torch.manual_seed(1)
    loss32 = float(pol(batch)[0].detach())
    pol.load_checkpoint_state(state)  # BatchNorm's running statistics as before the fp32 step
    pol.precision = prec
    torch.manual_seed(1)
    loss, logs = pol(batch)
    assert loss.dtype == torch.float32 and torch.isfinite(loss)
    assert abs(float(loss.detach()) - loss32) <= 0.05 * abs(loss32) + 0.05, (float(loss.detach()), loss32)
    scaler = precision.grad_scaler("cpu", prec)
    scaler.scale(loss).backward()
    assert all(p.dtype == torch.float32 for p in pol.parameters())
    assert all(p.grad is None or (p.grad.dtype == torch.float32) for p in pol.parameters())
    assert all(v.dtype in (torch.float32, torch.int64) for v in pol.checkpoint_state().values())


def test_precision_is_a_checked_setting_the_trainer_and_loader_take(synth_ds, tmp_path):
    from sgr.checkpoint import checkpoint_paths, load_policy
    from sgr.train import TrainArgs, config_from_args, train

    with pytest.raises(ValueError, match="train.precision must be one of"):
        cfg = small_cfg()
        cfg.train.precision = "fp8"
        RunConfig.from_dict(cfg.to_dict())
    args = TrainArgs(dataset=(str(synth_ds),), out=str(tmp_path / "run"), preset="smoke", precision="bf16", iters=2)
    cfg = config_from_args(args)
    assert cfg.train.precision == "bf16"
    assert config_from_args(TrainArgs(dataset=(str(synth_ds),), out="x", preset="smoke")).train.precision == "fp32"
    cfg.model.encoder.name = "random"
    cfg.train.save_every = 2
    run = tmp_path / "run"
    train(RunConfig.from_dict(cfg.to_dict()), run, progress=False)
    saved = json.loads((run / "config.json").read_text())
    assert saved["train"]["precision"] == "bf16"
    ckpt = checkpoint_paths(run)[-1][1]
    assert load_policy(ckpt).precision == "bf16"
    assert load_policy(ckpt, precision="fp32").precision == "fp32"
    with pytest.raises(ValueError, match="choose from"):
        load_policy(ckpt, precision="fp64")


def test_cpu_support_names_the_units_or_says_it_is_emulated(monkeypatch):
    monkeypatch.setattr(precision, "cpu_flags", lambda: {"avx2", "avx512_bf16"})
    assert precision.cpu_support("bf16") == (True, "bf16 on this CPU's avx512_bf16 units")
    monkeypatch.setattr(precision, "cpu_flags", lambda: {"avx2"})
    ok, line = precision.cpu_support("bf16")
    assert not ok and "emulated" in line and "\n" not in line
    assert precision.cpu_support("fp32") == (True, "fp32")
    assert precision.autocast_dtype("fp16") is torch.float16 and precision.autocast_dtype("fp32") is None


def test_a_reduced_precision_run_has_a_feature_cache_of_its_own(synth_ds):
    """Built under the run's autocast (what its policy computes when it acts), so its own file; fp32
    runs keep the name their caches always had."""
    from sgr.data.caches import feature_cache_path

    cfg = small_cfg()
    fp32 = feature_cache_path(synth_ds, cfg)
    cfg.train.precision = "bf16"
    bf16 = feature_cache_path(synth_ds, RunConfig.from_dict(cfg.to_dict()))
    assert fp32 != bf16 and fp32.parent == bf16.parent
    assert feature_cache_path(synth_ds, small_cfg()) == fp32
