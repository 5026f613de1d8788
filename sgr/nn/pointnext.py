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
* The grouped two-layer MLP and max of a set abstraction run in one custom autograd
  function, :func:`sgr.nn.grouped_mlp.grouped_mlp_max` (its own module).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from sgr.nn import plan_keys as keys
from sgr.nn import pointops
from sgr.nn.config import PointNetConfig
from sgr.nn.grouped_mlp import grouped_mlp_max, transpose_order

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
        x = _bn_act(x, self.bn_local, act=True).amax(dim=2)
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
        return x.amax(dim=1)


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
        proprio_in: int,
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
            to the output of ``stage`` (see :class:`sgr.nn.fusion.SGRFusion`).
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
        return last if isinstance(last, torch.Tensor) else last[1].amax(dim=1)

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
