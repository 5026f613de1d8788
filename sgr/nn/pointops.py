"""Point operations in pure torch (CPU and CUDA): FPS, ball query, gathering and grouping.

Layout (openpoints naming): positions ``p (B, N, 3)``, features ``f (B, C, N)``;
samplers return indices. Everything here is deterministic.
"""

from __future__ import annotations

import numpy as np
import torch


def furthest_point_sample(p: torch.Tensor, m: int, start: int | torch.Tensor = 0) -> torch.Tensor:
    """Deterministic farthest point sampling.

    Args:
        p: (B, N, 3) positions (CPU or CUDA).
        m: number of samples, ``m <= N``.
        start: first index, an int for every cloud or a (B,) int64 tensor.
    Returns:
        (B, m) int64 indices on ``p``'s device; the first is ``start``, every next one
        the point farthest (squared Euclidean, float32) from those already chosen,
        ties to the lowest index. CPU and CUDA give the same indices.
    """
    b, n, _ = p.shape
    if not 0 < m <= n:
        raise ValueError(f"FPS needs 0 < m <= N, got m={m!r} for N={n}")
    if isinstance(start, torch.Tensor):
        far0 = start.to(dtype=torch.long).reshape(b)
    else:
        far0 = torch.full((b,), int(start), dtype=torch.long)
    if p.device.type == "cpu":
        # numpy has far less per-call overhead than torch for this sequential loop; one cloud (an
        # observation a policy acts on) takes a loop of scalars, 2.4 times as fast again
        pn = p.detach().float().numpy()
        if b == 1:
            return torch.from_numpy(_fps_numpy_one(pn[0], m, int(far0[0]))[None])
        return torch.from_numpy(_fps_numpy(pn, m, far0.cpu().numpy()))
    return _fps_torch(p.detach().float(), m, far0.to(p.device))


def _fps_numpy_one(p: np.ndarray, m: int, far: int) -> np.ndarray:
    """:func:`_fps_numpy` of one (N, 3) cloud: 1-D arrays and a scalar centre, the same indices."""
    n = p.shape[0]
    x, y, z = (np.ascontiguousarray(p[:, i]) for i in range(3))
    dist = np.full(n, np.inf, np.float32)
    d = np.empty(n, np.float32)
    t = np.empty(n, np.float32)
    idx = np.empty(m, np.int64)
    sub, mul, low = np.subtract, np.multiply, np.minimum
    for i in range(m):
        idx[i] = far
        cx, cy, cz = x[far], y[far], z[far]
        sub(x, cx, out=d)
        mul(d, d, out=d)
        sub(y, cy, out=t)
        mul(t, t, out=t)
        d += t
        sub(z, cz, out=t)
        mul(t, t, out=t)
        d += t
        low(dist, d, out=dist)
        far = int(dist.argmax())
    return idx


def _fps_numpy(p: np.ndarray, m: int, far: np.ndarray) -> np.ndarray:
    b, n, _ = p.shape
    x, y, z = (np.ascontiguousarray(p[..., i]) for i in range(3))
    dist = np.full((b, n), np.inf, np.float32)
    idx = np.empty((b, m), np.int64)
    rows = np.arange(b)
    d = np.empty((b, n), np.float32)
    t = np.empty((b, n), np.float32)
    far = far.astype(np.int64).copy()
    for i in range(m):
        idx[:, i] = far
        c = p[rows, far]
        np.subtract(x, c[:, 0:1], out=d)
        np.multiply(d, d, out=d)
        np.subtract(y, c[:, 1:2], out=t)
        np.multiply(t, t, out=t)
        d += t
        np.subtract(z, c[:, 2:3], out=t)
        np.multiply(t, t, out=t)
        d += t
        np.minimum(dist, d, out=dist)
        far = dist.argmax(-1)
    return idx


def _fps_torch(p: torch.Tensor, m: int, far: torch.Tensor) -> torch.Tensor:
    b, n, _ = p.shape
    x, y, z = (p[..., i].contiguous() for i in range(3))
    dist = torch.full((b, n), float("inf"), device=p.device)
    idx = torch.empty(b, m, dtype=torch.long, device=p.device)
    rows = torch.arange(b, device=p.device)
    d = torch.empty(b, n, device=p.device)
    t = torch.empty(b, n, device=p.device)
    for i in range(m):
        idx[:, i] = far
        c = p[rows, far]
        torch.sub(x, c[:, 0:1], out=d)
        d.square_()
        torch.sub(y, c[:, 1:2], out=t)
        d.add_(t.square_())
        torch.sub(z, c[:, 2:3], out=t)
        d.add_(t.square_())
        torch.minimum(dist, d, out=dist)
        far = dist.argmax(-1)
    return idx


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows of a channels-last tensor.

    Args:
        x: (B, N, C). idx: (B, M) or (B, M, K) int64 into N.
    Returns:
        (B, M, C) or (B, M, K, C).
    """
    b, _, c = x.shape
    flat = idx.reshape(b, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, c))
    return out.view(*idx.shape, c)


def gather_features(f: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Columns of a channels-first tensor: f (B, C, N), idx (B, M) -> (B, C, M)."""
    return torch.gather(f, 2, idx.unsqueeze(1).expand(-1, f.shape[1], -1))


def group(f: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Neighbour features: f (B, C, N), idx (B, M, K) -> (B, C, M, K)."""
    b, c, _ = f.shape
    _, m, k = idx.shape
    out = torch.gather(f, 2, idx.reshape(b, 1, m * k).expand(-1, c, -1))
    return out.view(b, c, m, k)


def ball_query(
    support: torch.Tensor, query: torch.Tensor, radius: float, k: int, chunk_elems: int = 1 << 24
) -> torch.Tensor:
    """Neighbours within ``radius`` (PointNet++ / openpoints semantics).

    For every query point, the first ``k`` support points in index order whose
    distance is ``< radius``; missing slots repeat the first neighbour found (a
    query with none at all gets index 0). Work is chunked over queries so that
    at most ``chunk_elems`` distances exist at once.

    Args:
        support: (B, N, 3). query: (B, M, 3). radius: > 0. k: neighbours.
    Returns:
        (B, M, k) int64 indices into ``support``.
    """
    b, n, _ = support.shape
    m = query.shape[1]
    r2 = float(radius) ** 2
    kk = min(k, n)
    out = torch.empty(b, m, k, dtype=torch.long, device=support.device)
    # rank score: earlier index -> larger score; outside the ball -> negative
    order = torch.arange(n, 0, -1, device=support.device, dtype=torch.float32)
    step = max(1, chunk_elems // max(1, b * n))
    s = support.float()
    for a in range(0, m, step):
        q = query[:, a : a + step].float()
        d2 = torch.cdist(q, s).square_()
        inside = d2 < r2
        score = torch.where(inside, order, torch.full_like(d2, -1.0))
        val, nb = score.topk(kk, dim=-1)  # largest score = lowest index inside the ball
        ok = val > 0
        first = nb[..., :1].expand_as(nb)
        nb = torch.where(ok, nb, first)
        nb = torch.where(ok[..., :1], nb, torch.zeros_like(nb))
        if kk < k:
            nb = torch.cat([nb, nb[..., :1].expand(-1, -1, k - kk)], -1)
        out[:, a : a + step] = nb
    return out


def knn(support: torch.Tensor, query: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the k nearest support points: (B, N, 3), (B, M, 3) -> (B, M, k), nearest first."""
    d = torch.cdist(query.float(), support.float())
    return d.topk(min(k, support.shape[1]), dim=-1, largest=False).indices
