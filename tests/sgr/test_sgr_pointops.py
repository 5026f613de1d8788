import pytest
import torch

from sgr.nn import pointops


def _brute_fps(p, m):
    n = p.shape[0]
    idx = [0]
    dist = torch.full((n,), float("inf"))
    for _ in range(m - 1):
        dist = torch.minimum(dist, ((p - p[idx[-1]]) ** 2).sum(-1))
        idx.append(int(dist.argmax()))
    return torch.tensor(idx)


def test_fps_matches_definition_and_is_deterministic():
    g = torch.Generator().manual_seed(0)
    p = torch.rand(3, 300, 3, generator=g)
    idx = pointops.furthest_point_sample(p, 40)
    assert idx.shape == (3, 40) and idx.dtype == torch.long
    for b in range(3):
        assert torch.equal(idx[b], _brute_fps(p[b], 40))
        assert len(set(idx[b].tolist())) == 40
    assert torch.equal(idx, pointops.furthest_point_sample(p, 40))


def test_fps_cpu_paths_agree_and_start_index():
    p = torch.rand(2, 500, 3)
    a = pointops._fps_torch(p, 64, torch.zeros(2, dtype=torch.long))
    b = pointops.furthest_point_sample(p, 64)
    assert torch.equal(a, b)
    s = pointops.furthest_point_sample(p, 8, start=torch.tensor([5, 7]))
    assert s[:, 0].tolist() == [5, 7]
    with pytest.raises(ValueError):
        pointops.furthest_point_sample(p, 501)
    for i in range(2):  # one cloud (a policy acting) takes its own loop: the same indices, and its start
        one = pointops.furthest_point_sample(p[i : i + 1], 64, start=3 + i)
        assert torch.equal(one, pointops._fps_torch(p[i : i + 1], 64, torch.tensor([3 + i])))
        assert torch.equal(pointops.furthest_point_sample(p[i : i + 1], 64)[0], b[i])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_fps_cuda_matches_cpu():
    p = torch.rand(2, 2000, 3)
    assert torch.equal(pointops.furthest_point_sample(p, 256), pointops.furthest_point_sample(p.cuda(), 256).cpu())
    q = pointops.gather_points(p, pointops.furthest_point_sample(p, 64))
    assert torch.equal(pointops.ball_query(p, q, 0.2, 16), pointops.ball_query(p.cuda(), q.cuda(), 0.2, 16).cpu())


def test_ball_query_semantics():
    g = torch.Generator().manual_seed(1)
    sup = torch.rand(2, 200, 3, generator=g)
    qry = sup[:, :30]
    r, k = 0.2, 8
    nb = pointops.ball_query(sup, qry, r, k, chunk_elems=1000)  # several chunks
    assert nb.shape == (2, 30, k)
    for b in range(2):
        for i in range(30):
            inside = ((sup[b] - qry[b, i]).norm(dim=-1) < r).nonzero().squeeze(-1).tolist()
            want = inside[:k] + [inside[0]] * max(0, k - len(inside))
            assert nb[b, i].tolist() == want
    far = pointops.ball_query(sup, torch.full((2, 1, 3), 10.0), r, k)
    assert (far == 0).all()


def test_gather_and_group_layouts():
    x = torch.arange(2 * 5 * 3, dtype=torch.float32).view(2, 5, 3)
    idx = torch.tensor([[4, 0], [1, 1]])
    assert torch.equal(pointops.gather_points(x, idx), torch.stack([x[0, [4, 0]], x[1, [1, 1]]]))
    f = x.transpose(1, 2)  # (B, C, N)
    nb = torch.tensor([[[0, 1], [2, 3]], [[4, 4], [0, 2]]])
    g = pointops.group(f, nb)
    assert g.shape == (2, 3, 2, 2) and torch.equal(g[1, :, 0, 0], f[1, :, 4])
    assert torch.equal(pointops.gather_features(f, idx)[0, :, 0], f[0, :, 4])
    assert pointops.knn(x, x[:, :2], 3)[0, 0, 0] == 0
