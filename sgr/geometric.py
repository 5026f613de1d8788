"""Geometric branch: PointNeXt-S in pure torch, with precomputable sampling and linear-before-gather grouping.

Official SGR / openpoints configuration: stages with strides ``[1, 2, 2, 2, 2, 1]``
and channels ``[32, 64, 128, 256, 512, 512]``; stage 0 is a linear stem, the
stride-2 stages are set abstractions (FPS, ball query with radius 0.15 x 1.5 per
stage in normalised coordinates, 32 neighbours, ``dp_fj`` features with ``dp``
divided by the radius, two shared-MLP layers ``[C+3 -> C_out/2 -> C_out]`` with
BatchNorm and ReLU, max reduction, a residual skip conv), and the last stage
aggregates all points (``[C+3 -> 512 -> 512]`` then a global max).

Speed (CPU):

* FPS and ball-query indices depend only on the positions and are invariant
  under the rigid augmentations, so :func:`build_plan` computes them once per
  cached resampling (:mod:`sgr.data`); the step only gathers.
* The first shared-MLP layer is linear in ``[dp, f_j]``:
  ``W [ (p_j - p_i) / r ; f_j ] = (W_p p_j / r + W_f f_j) - W_p p_i / r``,
  so it runs once per input point, *before* the gather, instead of once per
  (centre, neighbour) pair. The result equals openpoints' (tested).
* Features stay channels-last ``(B, N, C)`` inside the stages, so every layer is
  one large matmul; the public interfaces take ``f (B, C, N)``.
"""

from __future__ import annotations

import warnings

import torch
import torch.nn as nn
import torch.nn.functional as F

from sgr import keys, pointops
from sgr.config import PointNetConfig

#: Elements of the second layer's output per chunk of :func:`grouped_mlp_max`
#: (chunk rows = this / output channels): cache-sized on CPUs, large on GPUs.
CPU_CHUNK_ELEMS = 1 << 22
GPU_CHUNK_ELEMS = 1 << 24


def build_plan(p: torch.Tensor, cfg: PointNetConfig) -> dict[str, torch.Tensor]:
    """FPS and ball-query indices of every downsampling stage.

    Args:
        p: (B, N, 3) normalised positions (the network's input frame).
        cfg: the point network configuration.
    Returns:
        ``{keys.fps_key(s): (B, M_s) int64 into the stage s-1 points,
        keys.nbr_key(s): (B, M_s, nsample) int64 into the stage s-1 points,
        keys.order_key(s): (B, M_s * nsample) int64 transpose_order of the neighbours}``
        for every downsampling stage s.
    """
    plan: dict[str, torch.Tensor] = {}
    radii = cfg.radii()
    cur = p
    for s in cfg.down_stages():
        m = cur.shape[1] // cfg.strides[s]
        fps = pointops.furthest_point_sample(cur, m).to(p.device)
        q = pointops.gather_points(cur, fps)
        plan[keys.fps_key(s)] = fps
        nbr = pointops.ball_query(cur, q, radii[s], cfg.nsample)
        plan[keys.nbr_key(s)] = nbr
        plan[keys.order_key(s)] = transpose_order(nbr)
        cur = q
    return plan


def chunk_elems(device: torch.device) -> int:
    """Elements of one chunk of :func:`grouped_mlp_max`'s (rows x k x C) products on ``device``:
    cache-sized on CPU, larger on GPUs (:mod:`sgr.cost` counts a step as it would run on either)."""
    return CPU_CHUNK_ELEMS if device.type == "cpu" else GPU_CHUNK_ELEMS


def _bn_act(x: torch.Tensor, bn: nn.BatchNorm1d, act: bool) -> torch.Tensor:
    shape = x.shape
    y = bn(x.reshape(-1, shape[-1])).view(shape)
    return F.relu(y, inplace=True) if act else y


def _update_running(bn: nn.BatchNorm1d, mean: torch.Tensor, var: torch.Tensor, count: int) -> None:
    if bn.running_mean is None or bn.running_var is None:
        return
    mom = bn.momentum if bn.momentum is not None else 0.1
    unbiased = var * (count / max(count - 1, 1))
    bn.running_mean.mul_(1 - mom).add_(mom * mean.to(bn.running_mean.dtype))
    bn.running_var.mul_(1 - mom).add_(mom * unbiased.to(bn.running_var.dtype))
    if bn.num_batches_tracked is not None:
        bn.num_batches_tracked.add_(1)


def transpose_order(nbr: torch.Tensor) -> torch.Tensor:
    """Per-cloud stable argsort of the flattened neighbour lists.

    Args:
        nbr: (B, M, k) int64 neighbour indices.
    Returns:
        (B, M*k) int64: for every cloud, the positions of ``nbr[b].flatten()`` sorted by
        support index - the column structure of the transposed (support x centre)
        adjacency that :func:`grouped_mlp_max`'s backward scatters through. Depends on
        the indices only, so the data pipeline computes it outside the step.
    """
    b = nbr.shape[0]
    return torch.argsort(nbr.reshape(b, -1), dim=1, stable=True)


def _adjacency(
    idx: torch.Tensor, n_support: int, order: torch.Tensor | None, k: int, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sparse maps of flattened neighbour lists, as CSR matrices of ones.

    idx: (B*M, k) flat support indices. order: (B, M*k) per-cloud :func:`transpose_order` or None.
    Returns ``a`` (B*M x B*N, centre <- its neighbours), ``pairs_t`` (B*N x B*M*k, support <-
    the pairs naming it), ``centres_t`` (B*N x B*M, support <- the centres naming it, with
    multiplicity) and ``counts`` (B*N,) int64.
    """
    rows, kk = idx.shape
    dev = idx.device
    flat = idx.reshape(-1)
    ones = torch.ones(flat.numel(), dtype=dtype, device=dev)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        a = torch.sparse_csr_tensor(
            torch.arange(0, rows * kk + 1, kk, device=dev),
            flat,
            ones,
            size=(rows, n_support),
            check_invariants=False,
        )
    counts = torch.bincount(flat, minlength=n_support)
    if order is None:
        glob = torch.argsort(flat, stable=True)
    else:
        b = order.shape[0]
        glob = (order + (torch.arange(b, device=dev) * order.shape[1]).view(b, 1)).reshape(-1)
    crow = torch.zeros(n_support + 1, dtype=torch.long, device=dev)
    crow[1:] = counts.cumsum(0)
    pairs_t = torch.sparse_csr_tensor(crow, glob, ones, size=(n_support, rows * kk), check_invariants=False)
    centres_t = torch.sparse_csr_tensor(
        crow, torch.div(glob, k, rounding_mode="floor"), ones, size=(n_support, rows), check_invariants=False
    )
    return a, pairs_t, centres_t, counts


class _GroupedMLPMax(torch.autograd.Function):
    """``max_k BN2(W2 ReLU(BN1(s[nbr] - c)))`` without materialising the (B, M, k, C) intermediates
    beyond one ReLU output buffer (see :func:`grouped_mlp_max`)."""

    @staticmethod
    def forward(ctx, s, c, nbr, order, g1, b1, w2, g2, b2, bn1, bn2, training, rows_per_chunk):
        b, n, m1 = s.shape
        _, m, k = nbr.shape
        m2 = w2.shape[0]
        dt, dev = s.dtype, s.device
        s_flat = s.reshape(b * n, m1)
        c_flat = c.reshape(b * m, m1)
        idx = (nbr + (torch.arange(b, device=dev) * n).view(b, 1, 1)).reshape(b * m, k)
        step = max(1, rows_per_chunk // k)
        chunks = [(a, min(a + step, b * m)) for a in range(0, b * m, step)]
        total = b * m * k
        sgn = torch.where(g2.detach() < 0, -1.0, 1.0).to(dt)
        w2s = (w2 * sgn[:, None]).contiguous()
        if training:
            a_mat, pairs_t, centres_t, counts = _adjacency(idx, b * n, order, k, dt)
            # BN1 statistics of x = s[nbr] - c from the support/centre terms (float64):
            # sum x = sum_n cnt_n s_n - k sum_i c_i ; sum x^2 = sum_n cnt_n s_n^2 - 2 sum_i c_i S_i + k sum_i c_i^2
            s64, c64 = s_flat.double(), c_flat.double()
            big_s = (a_mat @ s_flat).double()  # (B*M, m1): S_i = sum_j s_nbr(i,j)
            cnt64 = counts.double().unsqueeze(1)
            sum1 = (cnt64 * s64).sum(0) - k * c64.sum(0)
            sq1 = (cnt64 * s64.square()).sum(0) - 2 * (c64 * big_s).sum(0) + k * c64.square().sum(0)
            mean1 = sum1 / total
            var1 = (sq1 / total - mean1.square()).clamp_min(0)
        else:
            mean1, var1 = bn1.running_mean.double(), bn1.running_var.double()
        r1 = torch.rsqrt(var1 + bn1.eps).to(dt)
        mu1 = mean1.to(dt)
        a1 = g1 * r1
        sh1 = b1 - mu1 * a1
        # BN1's affine folded into the small terms: a1 (s_n - c_i) + sh1 = (a1 s_n) - (a1 c_i - sh1)
        s_aff = s_flat * a1
        c_aff = c_flat * a1 - sh1
        y_buf = torch.empty(total if training else step * k, m1, dtype=dt, device=dev)
        zmax = torch.empty(b * m, m2, dtype=dt, device=dev)
        for a, e in chunks:
            y = y_buf[a * k : e * k] if training else y_buf[: (e - a) * k]
            torch.index_select(s_aff, 0, idx[a:e].reshape(-1), out=y)
            y.view(e - a, k, m1).sub_(c_aff[a:e].unsqueeze(1)).relu_()
            torch.amax((y @ w2s.t()).view(e - a, k, m2), 1, out=zmax[a:e])
        if training:
            # BN2 statistics of z = y W2^T from the first two moments of y (float64 on small tensors)
            y_sum = y_buf.sum(0).double()
            gram = (y_buf.t() @ y_buf).double()
            w64 = w2s.double()
            mean2s = (w64 @ y_sum) / total
            var2 = (torch.einsum("ci,ij,cj->c", w64, gram, w64) / total - mean2s.square()).clamp_min(0)
        else:
            mean2s, var2 = bn2.running_mean.double() * sgn.double(), bn2.running_var.double()
        r2 = torch.rsqrt(var2 + bn2.eps).to(dt)
        mu2s = mean2s.to(dt)
        a2 = g2.abs() * r2
        out = (zmax - mu2s) * a2 + b2
        ctx.training = training
        if training:
            with torch.no_grad():
                _update_running(bn1, mean1, var1, total)
                _update_running(bn2, mean2s * sgn.double(), var2, total)
            ctx.save_for_backward(s, c, big_s, counts, zmax, w2s, sgn, g1, g2, a1, r1, mu1, a2, r2, mu2s)
            ctx.y_buf = y_buf  # overwritten by dy in backward (single backward pass)
            ctx.pairs_t, ctx.centres_t = pairs_t, centres_t
            ctx.chunks = chunks
            ctx.shape = (b, n, m, k, m1, m2)
        return out.view(b, m, m2)

    @staticmethod
    def backward(ctx, dout):
        if not ctx.training:
            raise RuntimeError("grouped_mlp_max: backward needs training mode (batch statistics)")
        if ctx.y_buf is None:
            raise RuntimeError("grouped_mlp_max: backward can run once (retain_graph is not supported)")
        s, c, big_s, counts, zmax, w2s, sgn, g1, g2, a1, r1, mu1, a2, r2, mu2s = ctx.saved_tensors
        b, n, m, k, m1, m2 = ctx.shape
        total = b * m * k
        y_buf, ctx.y_buf = ctx.y_buf, None
        dout = dout.reshape(b * m, m2)
        s_flat = s.reshape(b * n, m1)
        c_flat = c.reshape(b * m, m1)
        # BN2, applied after the max: out = a2 (zmax - mu2) + beta2 -----------------------
        dzm = dout * a2
        da2 = (dout * (zmax - mu2s)).sum(0)
        db2 = dout.sum(0)
        dg2 = da2 * r2 * sgn
        dvar2 = -0.5 * r2**3 * (da2 * g2.abs())
        dmu2 = -dzm.sum(0)
        coef_b = 2 * dvar2 / total
        coef_a = dmu2 / total - coef_b * mu2s
        # chunks: dz (dense statistics part + the max's sparse part) -> dW2, dy (into y_buf)
        dw2s = torch.zeros_like(w2s)
        dy_chunk = torch.empty(0, dtype=s.dtype, device=s.device)
        for a, e in ctx.chunks:
            y = y_buf[a * k : e * k]
            z = (y @ w2s.t()).view(e - a, k, m2)
            dz = torch.addcmul(coef_a, z, coef_b)
            hit = z.sub_(zmax[a:e].unsqueeze(1)).eq_(0)  # 1.0 at the max (ties share the gradient)
            dz.addcmul_(hit, (dzm[a:e] / hit.sum(1)).unsqueeze(1))
            dz = dz.view(-1, m2)
            dw2s.addmm_(dz.t(), y)
            dy_chunk = torch.mm(dz, w2s, out=dy_chunk.resize_(dz.shape[0], m1))
            torch.ops.aten.threshold_backward.grad_input(dy_chunk, y, 0.0, grad_input=y)
        dy = y_buf
        # BN1: dx = a1 dy + alpha x + beta is linear in x = s[nbr] - c --------------------
        v = dy.view(b * m, k, m1).sum(1)  # sum_j dy_ij
        u = ctx.pairs_t @ dy  # scatter of dy to the supports (B*N, m1)
        t_c = ctx.centres_t @ c_flat  # scatter of the centre terms
        ctx.pairs_t = ctx.centres_t = None
        sum_dy = v.double().sum(0)
        sum_dyx = (s_flat.double() * u.double()).sum(0) - (c_flat.double() * v.double()).sum(0)
        sum_dy_f = sum_dy.to(s.dtype)
        d_a1 = sum_dyx.to(s.dtype) - mu1 * sum_dy_f
        db1 = sum_dy_f
        dg1 = d_a1 * r1
        dvar1 = -0.5 * r1**3 * (d_a1 * g1)
        dmu1 = -a1 * sum_dy_f
        alpha = 2 * dvar1 / total
        beta = dmu1 / total - alpha * mu1
        cnt = counts.to(s.dtype).unsqueeze(1)
        ds = a1 * u + alpha * (cnt * s_flat - t_c) + beta * cnt
        sx = big_s.to(s.dtype) - k * c_flat  # sum_j x_ij
        dc = -(a1 * v + alpha * sx + k * beta)
        dw2 = dw2s * sgn[:, None]
        return (
            ds.view(b, n, m1),
            dc.view(b, m, m1),
            None,
            None,
            dg1,
            db1,
            dw2,
            dg2,
            db2,
            None,
            None,
            None,
            None,
        )


def grouped_mlp_max(
    s: torch.Tensor,
    c: torch.Tensor,
    nbr: torch.Tensor,
    w2: torch.Tensor,
    bn1: nn.BatchNorm1d,
    bn2: nn.BatchNorm1d,
    order: torch.Tensor | None = None,
    rows_per_chunk: int = 1 << 14,
) -> torch.Tensor:
    """The grouped part of a two-layer set abstraction, fused and chunked.

    Computes ``max_k BN2(W2 ReLU(BN1(s[nbr] - c)))`` with batch statistics over all
    ``B * M * k`` (centre, neighbour) pairs in training mode and running statistics in
    eval mode, updating the running statistics like ``nn.BatchNorm1d``. Equal (to
    float rounding) to the plain computation, which :class:`SetAbstraction` keeps as
    its ``fused=False`` reference. Only the ReLU output ``(B*M*k, m1)`` is stored:

    * BN1's statistics come from the support and centre terms through the sparse
      adjacency (no pass over the grouped tensor);
    * BN2 is an affine map per channel; with the rows of ``W2`` multiplied by
      ``sign(gamma2)`` it is increasing, so it commutes with the max and is applied
      to the ``(B, M, m2)`` result; its statistics come from the moments of the
      ReLU output;
    * BN1's backward is linear in ``x = s[nbr] - c``, so the gradient reaches ``s``
      and ``c`` through two sparse products instead of a scatter of ``(B, M, k, m1)``.

    Args:
        s: (B, N, m1) support term of the first layer (``W_dp p_j / r + W_f f_j``).
        c: (B, M, m1) centre term (``W_dp p_i / r``).
        nbr: (B, M, k) int64 neighbour indices into N.
        w2: (m2, m1) second-layer weight (no bias). bn1, bn2: the two BatchNorm1d modules.
        order: (B, M*k) :func:`transpose_order` of ``nbr`` (computed here when None).
        rows_per_chunk: (centre, neighbour) pairs per chunk.
    Returns:
        (B, M, m2).
    """
    return _GroupedMLPMax.apply(
        s,
        c,
        nbr,
        order,
        bn1.weight,
        bn1.bias,
        w2,
        bn2.weight,
        bn2.bias,
        bn1,
        bn2,
        bn1.training,
        rows_per_chunk,
    )


class SetAbstraction(nn.Module):
    """A downsampling set abstraction (PointNeXt ``SetAbstraction`` with stride > 1).

    Args:
        c_in: input feature channels C. c_out: output channels.
        radius: ball-query radius (``dp`` is divided by it). layers: shared-MLP depth.
        use_res: residual skip conv (linear C -> c_out on the centre features).
    """

    def __init__(self, c_in: int, c_out: int, radius: float, layers: int = 2, use_res: bool = True) -> None:
        super().__init__()
        self.radius = float(radius)
        mid = c_out // 2 if layers > 1 else c_out
        chans = [c_in + 3] + [mid] * (layers - 1) + [c_out]
        # column order of `first` is openpoints' [dp (3), f_j (C)]
        self.first = nn.Linear(chans[0], chans[1], bias=False)
        self.rest = nn.ModuleList(nn.Linear(chans[i], chans[i + 1], bias=False) for i in range(1, len(chans) - 1))
        self.bns = nn.ModuleList(nn.BatchNorm1d(c) for c in chans[1:])
        self.use_res = use_res
        self.skip = nn.Linear(c_in, c_out) if use_res else None
        #: use :func:`grouped_mlp_max` (two layers); False runs the plain reference computation
        self.fused = True

    def forward(
        self,
        p: torch.Tensor,
        f: torch.Tensor,
        fps: torch.Tensor,
        nbr: torch.Tensor,
        order: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One stage.

        Args:
            p: (B, N, 3) positions. f: (B, N, C) channels-last features.
            fps: (B, M) centre indices. nbr: (B, M, k) neighbour indices (both into N).
            order: (B, M*k) :func:`transpose_order` of ``nbr``, or None.
        Returns:
            (q (B, M, 3) centre positions, (B, M, c_out) channels-last features).
        """
        q = pointops.gather_points(p, fps)
        w = self.first.weight
        w_dp, w_f = w[:, :3] / self.radius, w[:, 3:]
        support = torch.baddbmm(F.linear(f, w_f), p, w_dp.t().expand(p.shape[0], -1, -1))  # (B, N, mid)
        centre = F.linear(q, w_dp)  # (B, M, mid)
        if len(self.bns) == 2 and self.fused:
            x = grouped_mlp_max(
                support,
                centre,
                nbr,
                self.rest[0].weight,
                self.bns[0],
                self.bns[1],
                order,
                rows_per_chunk=max(1, chunk_elems(p.device) // self.rest[0].out_features),
            )
        else:
            x = pointops.gather_points(support, nbr) - centre.unsqueeze(2)  # (B, M, k, mid)
            n_layers = len(self.bns)
            for i, bn in enumerate(self.bns):
                last = i == n_layers - 1
                x = _bn_act(x, bn, act=not last)
                if not last:
                    x = F.linear(x, self.rest[i].weight)
            x = x.max(dim=2).values  # (B, M, c_out)
        if self.skip is None:
            return q, F.relu(x)
        return q, F.relu(x + self.skip(pointops.gather_points(f, fps)), inplace=True)


class InvResMLP(nn.Module):
    """PointNeXt's inverted-residual block at a fixed resolution (the blocks after a stage's set abstraction).

    Local aggregation (ball query among the stage's own points, ``[dp / r, f_j]`` -> linear -> BN ->
    ReLU -> max), then a pointwise MLP ``C -> 4C -> C`` with BN, a residual connection and ReLU.

    Args:
        channels: C. radius: ball-query radius. nsample: neighbours. expansion: MLP width factor.
    """

    def __init__(self, channels: int, radius: float, nsample: int, expansion: int = 4) -> None:
        super().__init__()
        self.radius, self.nsample = float(radius), int(nsample)
        self.local = nn.Linear(channels + 3, channels, bias=False)
        self.bn_local = nn.BatchNorm1d(channels)
        self.pw1 = nn.Linear(channels, channels * expansion, bias=False)
        self.bn1 = nn.BatchNorm1d(channels * expansion)
        self.pw2 = nn.Linear(channels * expansion, channels, bias=False)
        self.bn2 = nn.BatchNorm1d(channels)

    def forward(self, p: torch.Tensor, f: torch.Tensor, nbr: torch.Tensor | None = None) -> torch.Tensor:
        """p (B, M, 3), f (B, M, C) channels-last, nbr (B, M, k) or None (ball query here) -> (B, M, C)."""
        if nbr is None:
            with torch.no_grad():
                nbr = pointops.ball_query(p, p, self.radius, self.nsample)
        w = self.local.weight
        support = torch.baddbmm(F.linear(f, w[:, 3:]), p, (w[:, :3] / self.radius).t().expand(p.shape[0], -1, -1))
        centre = F.linear(p, w[:, :3] / self.radius)
        x = pointops.gather_points(support, nbr) - centre.unsqueeze(2)  # (B, M, k, C)
        x = _bn_act(x, self.bn_local, act=True).max(dim=2).values
        x = _bn_act(F.linear(x, self.pw1.weight), self.bn1, act=True)
        x = _bn_act(F.linear(x, self.pw2.weight), self.bn2, act=False)
        return F.relu(x + f)


class GlobalSetAbstraction(nn.Module):
    """The all-point stage (stride 1): shared MLP on ``[p, f]`` of every point, then a global max.

    Args:
        c_in: input channels C. c_out: output channels. layers: MLP depth.
    """

    def __init__(self, c_in: int, c_out: int, layers: int = 2) -> None:
        super().__init__()
        chans = [c_in + 3] + [c_out] * layers
        self.linears = nn.ModuleList(nn.Linear(chans[i], chans[i + 1], bias=False) for i in range(layers))
        self.bns = nn.ModuleList(nn.BatchNorm1d(c) for c in chans[1:])

    def forward(self, p: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        """p (B, N, 3), f (B, N, C) -> (B, c_out)."""
        x = torch.cat([p, f], -1)
        for lin, bn in zip(self.linears, self.bns):
            x = _bn_act(F.linear(x, lin.weight), bn, act=True)
        return x.max(dim=1).values


class PointFeatures(nn.Module):
    """Per-point input features of the geometric branch: RGB (3 -> rgb_dim), proprioception (4 -> 32)
    and, with language, the sentence embedding (D -> lang_dim).

    All are single linear layers without activation (official ``preprocess``); the
    proprioception and sentence embeddings are tiled over every point.
    """

    def __init__(
        self,
        rgb_dim: int,
        proprio_dim: int,
        proprio_in: int = keys.PROPRIO_DIM,
        text_dim: int = 0,
        lang_dim: int = 0,
    ) -> None:
        super().__init__()
        self.rgb = nn.Linear(3, rgb_dim) if rgb_dim > 0 else None
        self.proprio = nn.Linear(proprio_in, proprio_dim)
        self.text = nn.Linear(text_dim, lang_dim) if (text_dim > 0 and lang_dim > 0) else None
        self.out_dim = rgb_dim + proprio_dim + (lang_dim if self.text is not None else 0)

    def forward(self, colors: torch.Tensor, proprio: torch.Tensor, text: torch.Tensor | None = None) -> torch.Tensor:
        """colors (B, N, 3) in [-1, 1], proprio (B, P) normalised, text (B, D) or None -> (B, out_dim, N)."""
        n = colors.shape[1]
        parts = [self.rgb(colors)] if self.rgb is not None else []
        parts.append(self.proprio(proprio).unsqueeze(1).expand(-1, n, -1))
        if self.text is not None:
            if text is None:
                raise ValueError("this policy takes the instruction: the batch needs its sentence embedding")
            parts.append(self.text(text.to(colors.dtype)).unsqueeze(1).expand(-1, n, -1))
        return torch.cat(parts, -1).transpose(1, 2)


class PointNeXtEncoder(nn.Module):
    """PointNeXt-S encoder with optional extra channels concatenated after given stages.

    Args:
        cfg: point network configuration.
        in_channels: channels of the input features ``f``.
        extra_channels: ``{stage: C_extra}``; the caller concatenates that many channels
            to the output of ``stage`` (see :class:`sgr.fusion.SGRFusion`).
    """

    def __init__(self, cfg: PointNetConfig, in_channels: int, extra_channels: dict[int, int] | None = None) -> None:
        super().__init__()
        extra = dict(extra_channels or {})
        self.cfg = cfg
        chans, radii = cfg.channels(), cfg.radii()
        self.stem = nn.Linear(in_channels, chans[0])
        stages, blocks = [], [nn.ModuleList()]
        c_prev = chans[0] + extra.get(0, 0)
        self.stage_channels = [c_prev]
        """channels of every stage's output, extra channels included"""
        for i in range(1, len(cfg.strides)):
            if cfg.strides[i] != 1:
                stages.append(SetAbstraction(c_prev, chans[i], radii[i], cfg.sa_layers, cfg.sa_use_res))
            else:
                stages.append(GlobalSetAbstraction(c_prev, chans[i], cfg.sa_layers))
            blocks.append(nn.ModuleList(InvResMLP(chans[i], radii[i], cfg.nsample) for _ in range(cfg.blocks[i] - 1)))
            c_prev = chans[i] + extra.get(i, 0)
            self.stage_channels.append(c_prev)
        self.stages = nn.ModuleList(stages)
        self.blocks = nn.ModuleList(blocks)
        self.out_dim = chans[-1] if cfg.strides[-1] == 1 else c_prev
        self.global_stage = cfg.strides[-1] == 1

    def forward(
        self, p: torch.Tensor, f: torch.Tensor, plan: dict[str, torch.Tensor], hook: object | None = None
    ) -> torch.Tensor:
        """Encode a point cloud to one vector.

        Args:
            p: (B, N, 3) normalised positions. f: (B, C_in, N) features.
            plan: :func:`build_plan` indices.
            hook: optional callable ``hook(stage, p, f, fps_chain) -> extra (B, M, C_extra) or None``
                called after every stage with channels-last ``f`` and the list of FPS index
                tensors applied so far; a returned tensor is concatenated to ``f``.
        Returns:
            (B, out_dim) global feature.
        """
        stages = self.forward_stages(p, f, plan, hook)
        last = stages[-1]
        return last if isinstance(last, torch.Tensor) else last[1].max(dim=1).values

    def forward_stages(
        self, p: torch.Tensor, f: torch.Tensor, plan: dict[str, torch.Tensor], hook: object | None = None
    ) -> list:
        """Every stage's output: ``[(p_s (B, M_s, 3), f_s (B, M_s, C_s)), ...]`` channels-last, from the
        stem to the last downsampling stage; with a global stage its (B, out_dim) vector comes last."""
        x = self.stem(f.transpose(1, 2))
        chain: list[torch.Tensor] = []
        if hook is not None:
            extra = hook(0, p, x, chain)
            if extra is not None:
                x = torch.cat([x, extra], -1)
        out: list = [(p, x)]
        for i, stage in enumerate(self.stages, start=1):
            if isinstance(stage, SetAbstraction):
                fps = plan[keys.fps_key(i)]
                p, x = stage(p, x, fps, plan[keys.nbr_key(i)], plan.get(keys.order_key(i)))
                chain.append(fps)
                for block in self.blocks[i]:
                    x = block(p, x)
            else:
                out.append(stage(p, x))
                return out
            if hook is not None:
                extra = hook(i, p, x, chain)
                if extra is not None:
                    x = torch.cat([x, extra], -1)
            out.append((p, x))
        return out


def three_nn_interpolate(p_to: torch.Tensor, p_from: torch.Tensor, f_from: torch.Tensor) -> torch.Tensor:
    """Inverse-distance interpolation from the 3 nearest points (PointNet++ feature propagation).

    p_to (B, N, 3), p_from (B, M, 3), f_from (B, M, C) -> (B, N, C)."""
    k = min(3, p_from.shape[1])
    with torch.no_grad():
        d, idx = torch.cdist(p_to, p_from).topk(k, dim=-1, largest=False)  # (B, N, k)
        w = 1.0 / (d + 1e-8)
        w = w / w.sum(-1, keepdim=True)
    return (pointops.gather_points(f_from, idx) * w.unsqueeze(-1)).sum(2)


class FeaturePropagation(nn.Module):
    """One decoder stage: interpolate the coarser stage to the finer points, concatenate the skip
    features, two linear-BN-ReLU layers (openpoints ``FeaturePropogation``)."""

    def __init__(self, c_coarse: int, c_skip: int, c_out: int) -> None:
        super().__init__()
        self.lin1 = nn.Linear(c_coarse + c_skip, c_out, bias=False)
        self.bn1 = nn.BatchNorm1d(c_out)
        self.lin2 = nn.Linear(c_out, c_out, bias=False)
        self.bn2 = nn.BatchNorm1d(c_out)

    def forward(
        self, p_fine: torch.Tensor, f_fine: torch.Tensor, p_coarse: torch.Tensor, f_coarse: torch.Tensor
    ) -> torch.Tensor:
        """(B, N, 3), (B, N, C_skip), (B, M, 3), (B, M, C_coarse) -> (B, N, c_out)."""
        x = torch.cat([three_nn_interpolate(p_fine, p_coarse, f_coarse), f_fine], -1)
        x = _bn_act(F.linear(x, self.lin1.weight), self.bn1, act=True)
        return _bn_act(F.linear(x, self.lin2.weight), self.bn2, act=True)


class PointNeXtDecoder(nn.Module):
    """Feature propagation from the deepest stage back to the input points (PointNeXt segmentation).

    Args:
        stage_channels: channels of every encoder stage output (:attr:`PointNeXtEncoder.stage_channels`).
        film_dim: size of a conditioning vector (the sentence embedding) that FiLM-modulates every
            decoder stage (``x * (1 + gamma) + beta``, initialised to the identity); 0 = none.
    Output: (B, N, stage_channels[0]) features of the input points.
    """

    def __init__(self, stage_channels: list[int], film_dim: int = 0) -> None:
        super().__init__()
        chans = list(stage_channels)
        self.fps = nn.ModuleList()
        self.films = nn.ModuleList()
        c = chans[-1]
        for i in range(len(chans) - 2, -1, -1):
            self.fps.append(FeaturePropagation(c, chans[i], chans[i]))
            film = nn.Linear(film_dim, 2 * chans[i]) if film_dim else None
            if film is not None:
                nn.init.zeros_(film.weight)
                nn.init.zeros_(film.bias)
            self.films.append(film if film is not None else nn.Identity())
            c = chans[i]
        self.film_dim = film_dim
        self.out_dim = chans[0]

    def forward(
        self, stages: list[tuple[torch.Tensor, torch.Tensor]], cond: torch.Tensor | None = None
    ) -> torch.Tensor:
        """stages: encoder outputs, finest first. cond: (B, film_dim) or None -> (B, N, C_0)."""
        p_c, x = stages[-1]
        for j, (fp, film) in enumerate(zip(self.fps, self.films)):
            p_f, f_f = stages[len(stages) - 2 - j]
            x = fp(p_f, f_f, p_c, x)
            if self.film_dim:
                if cond is None:
                    raise ValueError("this decoder is language-conditioned: it needs the sentence embedding")
                gamma, beta = film(cond).unsqueeze(1).chunk(2, dim=-1)
                x = x * (1 + gamma) + beta
            p_c = p_f
        return x
