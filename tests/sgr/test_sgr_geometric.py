import copy

import pytest
import torch
import torch.nn.functional as F

from sgr.config import PointNetConfig
from sgr.data import keys
from sgr.nn import pointops
from sgr.nn.pointnext import GlobalSetAbstraction, PointNeXtEncoder, SetAbstraction, build_plan


def _openpoints_sa(sa: SetAbstraction, p, f, fps, nbr):
    """openpoints' computation: group [dp / r, f_j], then Conv/BN/ReLU, max, residual."""
    q = pointops.gather_points(p, fps)
    dp = (pointops.gather_points(p, nbr) - q.unsqueeze(2)) / sa.radius
    x = torch.cat([dp, pointops.gather_points(f, nbr)], -1)  # (B, M, k, 3 + C)
    x = F.linear(x, sa.first.weight)
    for i, bn in enumerate(sa.bns):
        x = bn(x.reshape(-1, x.shape[-1])).view(x.shape)
        if i < len(sa.bns) - 1:
            x = F.linear(F.relu(x), sa.rest[i].weight)
    x = x.max(2).values
    return F.relu(x + sa.skip(pointops.gather_points(f, fps)))


def _data(b=2, n=64, m=16, k=8, c=5, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(b, n, 3, generator=g, dtype=dtype)
    f = torch.randn(b, n, c, generator=g, dtype=dtype)
    fps = torch.stack([torch.randperm(n, generator=g)[:m] for _ in range(b)])
    nbr = torch.randint(0, n, (b, m, k), generator=g)  # with duplicates: ties in the max
    return p, f, fps, nbr


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 1e-4)])
def test_fused_set_abstraction_equals_openpoints(dtype, tol):
    p, f, fps, nbr = _data(dtype=dtype)
    sa = SetAbstraction(5, 12, 0.3).to(dtype)
    with torch.no_grad():
        for bn in sa.bns:
            bn.weight.uniform_(-1, 1)  # negative gammas exercise the sign trick
            bn.bias.uniform_(-1, 1)
    ref = copy.deepcopy(sa)
    fa, fr = f.clone().requires_grad_(), f.clone().requires_grad_()
    _, out = sa(p, fa, fps, nbr)
    out_ref = _openpoints_sa(ref, p, fr, fps, nbr)
    assert out.shape == (2, 16, 12)
    assert (out - out_ref).abs().max() < tol
    w = torch.randn_like(out)
    (out * w).sum().backward()
    (out_ref * w).sum().backward()
    assert (fa.grad - fr.grad).abs().max() < tol
    for (name, a), (_, b) in zip(sa.named_parameters(), ref.named_parameters()):
        assert (a.grad - b.grad).abs().max() < tol * 10, name
    for (name, a), (_, b) in zip(sa.named_buffers(), ref.named_buffers()):
        assert (a.double() - b.double()).abs().max() < tol, name
    sa.eval()
    ref.eval()
    with torch.no_grad():
        assert (sa(p, f, fps, nbr)[1] - _openpoints_sa(ref, p, f, fps, nbr)).abs().max() < tol


def test_fused_and_plain_paths_agree_with_chunking():
    p, f, fps, nbr = _data(b=3, n=200, m=50, k=16, c=7, dtype=torch.float64, seed=1)
    sa = SetAbstraction(7, 16, 0.25)
    sa.double()
    plain = copy.deepcopy(sa)
    plain.fused = False
    from sgr.nn.grouped_mlp import grouped_mlp_max

    s = torch.randn(3, 200, 8, dtype=torch.float64, requires_grad=True)
    c = torch.randn(3, 50, 8, dtype=torch.float64, requires_grad=True)
    bn1, bn2 = sa.bns
    w2 = sa.rest[0].weight
    out_chunked = grouped_mlp_max(s, c, nbr, w2, bn1, bn2, rows_per_chunk=64)  # many chunks
    bn1.reset_running_stats()
    bn2.reset_running_stats()
    out_one = grouped_mlp_max(s, c, nbr, w2, bn1, bn2, rows_per_chunk=1 << 20)
    assert torch.allclose(out_chunked, out_one, atol=1e-12)
    assert torch.allclose(sa(p, f, fps, nbr)[1], plain(p, f, fps, nbr)[1], atol=1e-10)


def test_encoder_stage_shapes_and_plan():
    cfg = PointNetConfig()
    assert cfg.channels() == [32, 64, 128, 256, 512, 512]
    assert [round(r, 4) for r in cfg.radii()] == [0.15, 0.15, 0.225, 0.3375, 0.5062, 0.7594]
    n = 256
    p = torch.rand(2, n, 3) * 2 - 1
    plan = build_plan(p, cfg)
    sizes = cfg.stage_sizes(n)
    assert sizes == [256, 128, 64, 32, 16, 16]
    for s in cfg.down_stages():
        assert plan[keys.fps_key(s)].shape == (2, sizes[s])
        assert plan[keys.nbr_key(s)].shape == (2, sizes[s], cfg.nsample)
        assert plan[keys.nbr_key(s)].max() < sizes[s - 1]
        assert plan[keys.order_key(s)].shape == (2, sizes[s] * cfg.nsample)
    enc = PointNeXtEncoder(cfg, 96, {2: 128})
    seen = {}

    def hook(stage, p_s, f_s, chain):
        seen[stage] = (tuple(p_s.shape), tuple(f_s.shape), len(chain))
        return torch.zeros(2, p_s.shape[1], 128) if stage == 2 else None

    out = enc(p, torch.randn(2, 96, n), plan, hook)
    assert out.shape == (2, 512)
    assert seen[0] == ((2, 256, 3), (2, 256, 32), 0)
    assert seen[1] == ((2, 128, 3), (2, 128, 64), 1)
    assert seen[2] == ((2, 64, 3), (2, 64, 128), 2)
    assert seen[4] == ((2, 16, 3), (2, 16, 512), 4)
    assert isinstance(enc.stages[-1], GlobalSetAbstraction)
    assert enc.stages[2].skip.in_features == 256  # 128 geometric + 128 semantic channels


def test_backward_needs_training_mode_batch_stats():
    p, f, fps, nbr = _data(dtype=torch.float32)
    sa = SetAbstraction(5, 12, 0.3).eval()
    fr = f.clone().requires_grad_()
    _, out = sa(p, fr, fps, nbr)
    with pytest.raises(RuntimeError, match="training mode"):
        out.sum().backward()
