"""``peract``: a PerAct-style voxel policy (Shridhar et al. 2022), single level (no coarse-to-fine).

One voxel grid of ``V^3`` cells over the workspace box (``model.policy.voxel_size``:
100 as PerAct at the paper preset, 40 at ``cpu``, 16 at ``smoke``), built in the step
from every camera's back-projected depth. The network follows PerAct's
``PerceiverVoxelLangEncoder`` at one level:

1. voxel features (7 channels): mean RGB of the points in the cell (in [-1, 1], 0 if
   empty), occupancy (0/1), and the cell-centre coordinates (in [-1, 1]);
2. a 1^3 conv to ``voxel_dim`` (C) channels, then a 3D-conv patchify (kernel = stride =
   ``patch_size`` P) to ``(V/P)^3`` tokens, the embedded proprioception (4 -> C) tiled
   onto each, learned position embeddings;
3. with ``model.language``: ``lang_tokens`` language tokens (a linear map of the frozen
   encoder's sentence embedding) prepended to the voxel tokens (PerAct uses CLIP's
   per-token features; the registry's text encoders give one sentence vector); with
   ``peract.lang_film`` (on at ``cpu`` and ``smoke``, not PerAct's), step 2's voxel features are
   also FiLMed by that vector, ``x * (1 + g) + b`` per channel, before the patchify;
4. a Perceiver: ``num_latents`` latents (``latent_dim``) cross-attend to the tokens
   (one head), ``depth`` self-attention layers (``heads``), the tokens cross-attend back;
5. a transposed 3D conv upsamples the tokens to ``V^3``, concatenated with step 2's
   features, a 3^3 conv, and a 3^3 conv to one channel: the translation Q-map
   ``(B, V^3)``; its argmax cell centre is the predicted position;
6. rotation (3 x 72 bins), gripper and collision logits come from the shared keyframe
   head on [max over voxels, Q-softmax-weighted sum of voxel features, max over
   latents] (its three translation outputs are unused here).

Losses: cross-entropy of the Q-map against the cell holding the target position
(weight ``peract.loss_trans_ce``, 1 as PerAct) plus the shared rotation, gripper and
collision cross-entropies. Batches carry the raw views; no point or feature cache.

Training shifts each sample's scene and target together by a random translation (``augment``:
``se3`` and ``translation``, +-0.125 m as PerAct's ``apply_se3_augmentation``), drawn so the
target stays in the workspace, by moving the cameras' extrinsics (the yaw of the point methods'
augmentation is not applied here). Without it the policy learned the 480 ReachTarget scenes
by heart: a batch error of 0.007 m at 2,000 steps while the instruction no longer steered it
(every colour named gave the same ball in 11 of 12 new scenes).
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
import torch.nn as nn
import torch.nn.functional as F

from sgr.config import PolicyInputs
from sgr.data import keys, pointcloud
from sgr.policies.base import KeyframePolicy, image_observation
from sgr.policies.peract.configuration_peract import PerActConfig

VOXEL_FEATURES = 7  # rgb 3 | occupancy 1 | coordinates 3


def voxelize(
    rgb: torch.Tensor,
    depth: torch.Tensor,
    intrinsic: torch.Tensor,
    extrinsic: torch.Tensor,
    bounds: torch.Tensor,
    size: int,
) -> torch.Tensor:
    """Multi-view RGB-D -> voxel grid of the workspace.

    Args:
        rgb: (B, K, H, W, 3) uint8. depth: (B, K, H, W) metres. intrinsic: (B, K, 3, 3).
        extrinsic: (B, K, 3, 4) world -> camera. bounds: (6,) box. size: V.
    Returns:
        (B, 7, V, V, V) float32, axes (x, y, z): mean RGB in [-1, 1] (0 where empty),
        occupancy, cell-centre coordinates in [-1, 1].
    """
    b = rgb.shape[0]
    dev = depth.device
    lo, hi = bounds[:3].to(dev), bounds[3:].to(dev)
    v3 = size**3
    flats, cols = [], []
    for i in range(b):
        pts, pix, valid = pointcloud.multiview_points(depth[i], intrinsic[i], extrinsic[i])
        inside = valid & (pts >= lo).all(-1) & (pts < hi).all(-1)
        cell = ((pts[inside] - lo) / (hi - lo) * size).floor().long().clamp(0, size - 1)
        flats.append(i * v3 + (cell[:, 0] * size + cell[:, 1]) * size + cell[:, 2])
        p = pix[inside]
        cols.append(rgb[i][p[:, 0], p[:, 1], p[:, 2]].float() / 127.5 - 1.0)
    flat, col = torch.cat(flats), torch.cat(cols)
    sums = torch.zeros(b * v3, 3, device=dev).index_add_(0, flat, col)
    count = torch.zeros(b * v3, device=dev).index_add_(0, flat, torch.ones_like(flat, dtype=torch.float32))
    occ = (count > 0).float()
    mean = sums / count.clamp_min(1).unsqueeze(1)
    grid = torch.cat([mean, occ.unsqueeze(1)], 1).view(b, size, size, size, 4).permute(0, 4, 1, 2, 3)
    axis = (torch.arange(size, device=dev, dtype=torch.float32) + 0.5) / size * 2 - 1
    coords = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"))
    return torch.cat([grid, coords.unsqueeze(0).expand(b, -1, -1, -1, -1)], 1)


class _Attention(nn.Module):
    """Pre-norm attention + feed-forward block: x (B, Nq, D) attends to ctx (B, Nk, Dk)."""

    def __init__(self, dim: int, ctx_dim: int, heads: int, ff: bool = True) -> None:
        super().__init__()
        self.norm_q = nn.LayerNorm(dim)
        self.norm_k = nn.LayerNorm(ctx_dim)
        self.attn = nn.MultiheadAttention(dim, heads, kdim=ctx_dim, vdim=ctx_dim, batch_first=True)
        self.ff = (
            nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, 4 * dim), nn.GELU(), nn.Linear(4 * dim, dim))
            if ff
            else None
        )

    def forward(self, x: torch.Tensor, ctx: torch.Tensor | None = None) -> torch.Tensor:
        q = self.norm_q(x)
        kv = q if ctx is None else self.norm_k(ctx)
        x = x + self.attn(q, kv, kv, need_weights=False)[0]
        return x + self.ff(x) if self.ff is not None else x


class PerActPolicy(KeyframePolicy):
    """Single-level PerAct; ``encode`` gives (B, 2C + latent_dim + V^3): the head features then the Q-map."""

    def __init__(self, conf: PerActConfig, inputs: PolicyInputs) -> None:
        from sgr.nn.encoders import encoder_class

        c, v, p = conf.voxel_dim, conf.voxel_size, conf.patch_size
        self.global_dim = 2 * c + conf.latent_dim
        super().__init__(conf, inputs, self.global_dim)
        g = v // p
        tok = 2 * c
        act = nn.LeakyReLU(0.02, inplace=True)
        self.pre = nn.Sequential(nn.Conv3d(VOXEL_FEATURES, c, 1), act)
        self.patchify = nn.Sequential(nn.Conv3d(c, c, p, stride=p), act)
        self.proprio_emb = nn.Linear(keys.PROPRIO_DIM, c)
        self.pos_emb = nn.Parameter(torch.randn(1, g**3, tok) * 0.02)
        self.lang = None
        if inputs.language:
            text_dim = encoder_class(inputs.encoder.name).text_dim
            self.lang = nn.Linear(text_dim, conf.lang_tokens * tok)
            self.lang_pos = nn.Parameter(torch.randn(1, conf.lang_tokens, tok) * 0.02)
        self.film = None
        if inputs.language and conf.lang_film:
            self.film = nn.Linear(text_dim, 2 * c)  # zero-initialised: training starts from PerAct's network
            nn.init.zeros_(self.film.weight)
            nn.init.zeros_(self.film.bias)
        self.latents = nn.Parameter(torch.randn(conf.num_latents, conf.latent_dim) * 0.02)
        self.cross = _Attention(conf.latent_dim, tok, 1)
        self.layers = nn.ModuleList(
            [_Attention(conf.latent_dim, conf.latent_dim, conf.heads) for _ in range(conf.depth)]
        )
        self.decode = _Attention(tok, conf.latent_dim, 1, ff=False)
        self.up = nn.Sequential(nn.ConvTranspose3d(tok, c, p, stride=p), act)
        self.final = nn.Sequential(nn.Conv3d(2 * c, c, 3, padding=1), act)
        self.qmap = nn.Conv3d(c, 1, 3, padding=1)
        self.encoder: Any = None  # frozen text encoder, built on first use (not in checkpoints)

    # ------------------------------------------------------------------ encode
    def _text(self, batch: Mapping[str, Any]) -> torch.Tensor:
        text = batch.get(keys.B_TEXT_EMB)
        if text is None:

            def encode(texts: list[str]) -> torch.Tensor:
                if self.encoder is None:
                    from sgr.nn.encoders import build_encoder

                    e = self.inputs.encoder
                    self.encoder = build_encoder(e.name, e.image_size, e.clip_weights).to(self.centre.device)
                return self.encoder.encode_text(texts)

            text = self.sentence_embeddings(batch[keys.B_INSTRUCTION], encode)
        return text.to(self.centre.device, torch.float32)

    def encode(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """Raw views (``rgb``, ``depth``, ``intrinsic_cv``, ``extrinsic_cv``), ``proprio`` -> (B, D_head + V^3)."""
        dev = self.centre.device
        conf = self.conf
        grid = voxelize(
            batch[keys.B_RGB].to(dev),
            batch[keys.DEPTH].to(dev, torch.float32),
            batch[keys.INTRINSIC].to(dev, torch.float32),
            batch[keys.EXTRINSIC].to(dev, torch.float32),
            self.bounds,
            conf.voxel_size,
        )
        b = grid.shape[0]
        d0 = self.pre(grid)  # (B, C, V, V, V)
        text = self._text(batch) if self.lang is not None else None  # (B, text_dim)
        if self.film is not None:
            gain, shift = self.film(text).view(b, 2, -1, 1, 1, 1).unbind(1)  # (B, C, 1, 1, 1) each
            d0 = d0 * (1 + gain) + shift
        x = self.patchify(d0)  # (B, C, G, G, G)
        gs = x.shape[2:]
        z = self.proprio_emb(self.normalize_proprio(batch[keys.B_PROPRIO].to(dev, torch.float32)))
        tokens = torch.cat([x.flatten(2).transpose(1, 2), z.unsqueeze(1).expand(-1, x[0, 0].numel(), -1)], -1)
        tokens = tokens + self.pos_emb  # (B, G^3, 2C)
        n_lang = 0
        if self.lang is not None:
            lt = self.lang(text).view(b, conf.lang_tokens, -1) + self.lang_pos
            tokens = torch.cat([lt, tokens], 1)
            n_lang = conf.lang_tokens
        lat = self.cross(self.latents.unsqueeze(0).expand(b, -1, -1), tokens)
        for layer in self.layers:
            lat = layer(lat)
        tokens = self.decode(tokens, lat)[:, n_lang:]  # (B, G^3, 2C)
        u = self.up(tokens.transpose(1, 2).reshape(b, -1, *gs))
        u = self.final(torch.cat([u, d0], 1))  # (B, C, V, V, V)
        q = self.qmap(u).flatten(1)  # (B, V^3)
        uf = u.flatten(2)
        weighted = (uf * torch.softmax(q, -1).unsqueeze(1)).sum(-1)
        feat = torch.cat([uf.max(-1).values, weighted, lat.max(1).values], -1)
        return torch.cat([feat, q], -1)

    def forward(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training step, on the batch shifted by :meth:`shift_batch`."""
        return super().forward(self.shift_batch(batch))

    def shift_batch(self, batch: Mapping[str, Any], tries: int = 10) -> Mapping[str, Any]:
        """``batch`` with each sample's world moved by ``s ~ U(-t, t)^3`` (``augment.translation`` t,
        when ``augment.se3``): the target position plus ``s`` and every camera's extrinsic
        ``[R | c]`` made ``[R | c - R s]``, so its back-projected points move by ``s`` too. A sample
        keeps the first of ``tries`` draws whose target stays inside the workspace box, else no shift."""
        aug = self.inputs.augment
        if not (self.training and aug.se3 and aug.translation > 0):
            return batch
        pos = batch[keys.B_ACT_POS].to(self.centre.device, torch.float32)  # (B, 3)
        shifts = (torch.rand(tries, *pos.shape, device=pos.device) * 2 - 1) * aug.translation  # (T, B, 3)
        moved = pos[None] + shifts
        lo, hi = self.bounds[:3], self.bounds[3:]
        inside = ((moved >= lo) & (moved <= hi)).all(-1)  # (T, B)
        first = inside.float().argmax(0)
        s = shifts[first, torch.arange(pos.shape[0], device=pos.device)] * inside.any(0)[:, None]  # (B, 3)
        extr = batch[keys.EXTRINSIC].to(pos.device, torch.float32)  # (B, K, 3, 4)
        t = extr[..., 3] - torch.einsum("bkij,bj->bki", extr[..., :3], s)
        out = dict(batch)
        out[keys.EXTRINSIC] = torch.cat([extr[..., :3], t[..., None]], -1)
        out[keys.B_ACT_POS] = pos + s
        return out

    # ------------------------------------------------------------------ head and loss
    def cell_centres(self, index: torch.Tensor) -> torch.Tensor:
        """(B,) flat cell indices -> (B, 3) world cell centres."""
        v = self.conf.voxel_size
        ijk = torch.stack([index // (v * v), (index // v) % v, index % v], -1).float()
        lo, hi = self.bounds[:3], self.bounds[3:]
        return lo + (ijk + 0.5) / v * (hi - lo)

    def target_cells(self, pos: torch.Tensor) -> torch.Tensor:
        """(B, 3) world positions -> (B,) flat indices of the cells holding them (clamped to the grid)."""
        v = self.conf.voxel_size
        lo, hi = self.bounds[:3], self.bounds[3:]
        ijk = ((pos - lo) / (hi - lo) * v).floor().long().clamp(0, v - 1)
        return (ijk[:, 0] * v + ijk[:, 1]) * v + ijk[:, 2]

    def head_outputs(self, feat: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, D_head + V^3) -> the shared head's rot/open/collide logits, ``trans`` (B, 3) the argmax cell
        centre and ``trans_logits`` (B, V^3) the Q-map."""
        g, q = feat[:, : self.global_dim], feat[:, self.global_dim :]
        out = super().head_outputs(g)
        out["trans"] = self.cell_centres(q.argmax(-1))
        out["trans_logits"] = q
        return out

    def translation_loss(
        self, out: Mapping[str, torch.Tensor], pos: torch.Tensor
    ) -> tuple[torch.Tensor, float, dict[str, float]]:
        """Q-map cross-entropy against the cell holding the target (weight ``peract.loss_trans_ce``);
        the rotation, open and collide terms are the shared ones."""
        cells = self.target_cells(pos)
        with torch.no_grad():
            acc = float((out["trans_logits"].argmax(-1) == cells).float().mean())
        return F.cross_entropy(out["trans_logits"], cells), self.conf.loss_trans_ce, {"trans_cell_acc": acc}

    def prepare_observation(self, obs: Mapping[str, Any]) -> tuple[dict[str, Any], bool]:
        return image_observation(obs, self.inputs.cameras)


def build(conf: PerActConfig, inputs: PolicyInputs) -> PerActPolicy:
    return PerActPolicy(conf, inputs)
