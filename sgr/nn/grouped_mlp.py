"""The fused grouped-MLP kernel of the set abstractions: a custom autograd function.

:func:`grouped_mlp_max` computes ``max_k BN2(W2 ReLU(BN1(s[nbr] - c)))`` of a two-layer
set abstraction without materialising the ``(B, M, k, C)`` intermediates (BatchNorm
statistics from sparse adjacency products, BN2 commuted with the max, BN1's backward
through two sparse products); :class:`sgr.nn.pointnext.SetAbstraction` uses it and keeps the
plain computation as its ``fused=False`` reference. :func:`transpose_order` is the
index-only preprocessing its backward needs, computed by the data pipeline outside the step.

Under ``torch.autocast`` (``--precision bf16|fp16``) the two large products (the second layer's
``y W2^T`` and its backward's) run in the autocast type, with the ReLU output stored in it; the
BatchNorm statistics, the sparse products and the returned gradients stay float32 (float64 where
the sums need it). The backward takes each (centre, channel)'s max neighbour from the forward
and the statistics' part of the gradient from the forward's moments of ``y`` (``y_sum``, its Gram
matrix), so it never recomputes the second product.
"""

from __future__ import annotations

import contextlib
import warnings

import torch
import torch.nn as nn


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


def _no_autocast(device_type: str):
    """Autocast off on ``device_type`` for the block (nothing on devices without autocast: ``meta``)."""
    if device_type in ("cpu", "cuda"):
        return torch.autocast(device_type, enabled=False)
    return contextlib.nullcontext()


class _GroupedMLPMax(torch.autograd.Function):
    """``max_k BN2(W2 ReLU(BN1(s[nbr] - c)))`` without materialising the (B, M, k, C) intermediates
    beyond one ReLU output buffer (see :func:`grouped_mlp_max`)."""

    @staticmethod
    def forward(ctx, s, c, nbr, order, g1, b1, w2, g2, b2, bn1, bn2, training, rows_per_chunk, lp):
        with _no_autocast(s.device.type):  # every type below is chosen here
            return _GroupedMLPMax._forward(
                ctx, s, c, nbr, order, g1, b1, w2, g2, b2, bn1, bn2, training, rows_per_chunk, lp
            )

    @staticmethod
    def _forward(ctx, s, c, nbr, order, g1, b1, w2, g2, b2, bn1, bn2, training, rows_per_chunk, lp):
        b, n, m1 = s.shape
        _, m, k = nbr.shape
        m2 = w2.shape[0]
        ctx.in_dtypes = (s.dtype, c.dtype)
        wide = s.dtype if s.dtype in (torch.float32, torch.float64) else torch.float32
        s, c = s.to(wide), c.to(wide)  # the statistics and the sparse products: float32 (or float64)
        dt, dev = s.dtype, s.device
        mt = lp or dt  # the two matrix products' type: autocast's, where it is on
        s_flat = s.reshape(b * n, m1)
        c_flat = c.reshape(b * m, m1)
        idx = (nbr + (torch.arange(b, device=dev) * n).view(b, 1, 1)).reshape(b * m, k)
        step = max(1, rows_per_chunk // k)
        chunks = [(a, min(a + step, b * m)) for a in range(0, b * m, step)]
        total = b * m * k
        sgn = torch.where(g2.detach() < 0, -1.0, 1.0).to(dt)
        w2s = (w2 * sgn[:, None]).contiguous()
        w2m = w2s.to(mt)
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
        y_buf = torch.empty(total if training else step * k, m1, dtype=mt, device=dev)
        # y = ReLU(s_aff[nbr] - c_aff) in float32 (the two terms nearly cancel), stored in the products' type
        x_buf = torch.empty(step * k, m1, dtype=dt, device=dev) if mt != dt else None
        zmax = torch.empty(b * m, m2, dtype=mt, device=dev)
        arg = torch.empty(b * m, m2, dtype=torch.long, device=dev) if training else None
        for a, e in chunks:
            y = y_buf[a * k : e * k] if training else y_buf[: (e - a) * k]
            x = y if x_buf is None else x_buf[: (e - a) * k]
            torch.index_select(s_aff, 0, idx[a:e].reshape(-1), out=x)
            x.view(e - a, k, m1).sub_(c_aff[a:e].unsqueeze(1)).relu_()
            if x is not y:
                y.copy_(x)
            z = (y @ w2m.t()).view(e - a, k, m2)
            if training:  # the neighbour at each max: the backward's sparse part, without a second product
                torch.max(z, 1, out=(zmax[a:e], arg[a:e]))
            else:
                torch.amax(z, 1, out=zmax[a:e])
        if training:
            # BN2 statistics of z = y W2^T from the first two moments of y (float64 on small tensors)
            y_sum = y_buf.sum(0, dtype=dt if mt == dt else torch.float32).double()
            if mt == dt:
                gram = (y_buf.t() @ y_buf).double()
            else:  # chunk by chunk in the reduced type (its products accumulate in float32), summed in float64
                gram = torch.zeros(m1, m1, dtype=torch.float64, device=dev)
                for a, e in chunks:
                    y = y_buf[a * k : e * k]
                    gram += (y.t() @ y).double()
            w64 = w2s.double()
            mean2s = (w64 @ y_sum) / total
            var2 = (torch.einsum("ci,ij,cj->c", w64, gram, w64) / total - mean2s.square()).clamp_min(0)
        else:
            mean2s, var2 = bn2.running_mean.double() * sgn.double(), bn2.running_var.double()
        r2 = torch.rsqrt(var2 + bn2.eps).to(dt)
        mu2s = mean2s.to(dt)
        a2 = g2.abs() * r2
        out = (zmax.to(dt) - mu2s) * a2 + b2
        ctx.training = training
        if training:
            with torch.no_grad():
                _update_running(bn1, mean1, var1, total)
                _update_running(bn2, mean2s * sgn.double(), var2, total)
            ctx.save_for_backward(
                s, c, big_s, counts, zmax, arg, y_sum, gram, w2m, sgn, g1, g2, a1, r1, mu1, a2, r2, mu2s
            )
            ctx.y_buf = y_buf  # overwritten by dy in backward (single backward pass)
            ctx.pairs_t, ctx.centres_t = pairs_t, centres_t
            ctx.chunks = chunks
            ctx.shape = (b, n, m, k, m1, m2)
        return out.view(b, m, m2)

    @staticmethod
    def backward(ctx, dout):
        with _no_autocast(dout.device.type):
            return _GroupedMLPMax._backward(ctx, dout)

    @staticmethod
    def _backward(ctx, dout):
        if not ctx.training:
            raise RuntimeError("grouped_mlp_max: backward needs training mode (batch statistics)")
        if ctx.y_buf is None:
            raise RuntimeError("grouped_mlp_max: backward can run once (retain_graph is not supported)")
        s, c, big_s, counts, zmax, arg, y_sum, gram, w2m, sgn, g1, g2, a1, r1, mu1, a2, r2, mu2s = ctx.saved_tensors
        b, n, m, k, m1, m2 = ctx.shape
        total = b * m * k
        y_buf, ctx.y_buf = ctx.y_buf, None
        mt = y_buf.dtype  # the matrix products' type (float32, or the forward's autocast type)
        dout = dout.to(s.dtype).reshape(b * m, m2)
        s_flat = s.reshape(b * n, m1)
        c_flat = c.reshape(b * m, m1)
        # BN2, applied after the max: out = a2 (zmax - mu2) + beta2 -----------------------
        dzm = dout * a2
        da2 = (dout * (zmax.to(dout.dtype) - mu2s)).sum(0)
        db2 = dout.sum(0)
        dg2 = da2 * r2 * sgn
        dvar2 = -0.5 * r2**3 * (da2 * g2.abs())
        dmu2 = -dzm.sum(0)
        coef_b = 2 * dvar2 / total
        coef_a = dmu2 / total - coef_b * mu2s
        # dz = dz_dense + dz_max, with dz_dense = coef_a + coef_b z (the statistics' part, z = y W2s^T) and
        # dz_max = dzm at each (centre, channel)'s max neighbour. The dense part never needs z:
        #   dz_dense^T y = coef_a y_sum^T + diag(coef_b) W2s Gram    (the forward's moments of y)
        #   dz_dense W2s = r + y Q,  r = coef_a W2s,  Q = W2s^T diag(coef_b) W2s  (m1 x m1)
        # so each chunk scatters dzm to its max neighbours (D) and runs three products.
        w64 = w2m.double()
        cb64, ca64 = coef_b.double(), coef_a.double()
        dw2s = (ca64[:, None] * y_sum[None, :] + cb64[:, None] * (w64 @ gram)).to(s.dtype)
        q = (w64.t() @ (cb64[:, None] * w64)).to(mt)
        r = (ca64 @ w64).to(mt)
        dzm_m = dzm.to(mt)
        step = ctx.chunks[0][1] - ctx.chunks[0][0]
        d_buf = torch.empty(step, k, m2, dtype=mt, device=s.device)
        dy_chunk = torch.empty(0, dtype=mt, device=s.device)
        # dy in float32 for BN1's sums and sparse products (the chunks in the reduced type, when they are)
        dy = y_buf if mt == s.dtype else torch.empty(y_buf.shape, dtype=s.dtype, device=s.device)
        for a, e in ctx.chunks:
            y = y_buf[a * k : e * k]
            d = d_buf[: e - a].zero_()
            d.scatter_(1, arg[a:e].unsqueeze(1), dzm_m[a:e].unsqueeze(1))
            d = d.view(-1, m2)
            if mt == dw2s.dtype:
                dw2s.addmm_(d.t(), y)
            else:  # as autocast's own backward: the product in the reduced type, summed in float32
                dw2s += (d.t() @ y).float()
            dy_chunk = torch.addmm(r, y, q, out=dy_chunk.resize_(y.shape[0], m1))
            dy_chunk.addmm_(d, w2m)
            torch.ops.aten.threshold_backward.grad_input(dy_chunk, y, 0.0, grad_input=y)
            if dy is not y_buf:
                dy[a * k : e * k].copy_(y)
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
            ds.view(b, n, m1).to(ctx.in_dtypes[0]),
            dc.view(b, m, m1).to(ctx.in_dtypes[1]),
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
    from sgr.nn.precision import active_dtype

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
        active_dtype(s.device.type),
    )
