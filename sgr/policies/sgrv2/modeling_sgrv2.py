"""SGRv2 (Zhang et al., CoRL 2024): the SGR representation with an encoder-decoder and the locality head.

The semantic + geometric representation of SGR (frozen 2D features lifted to the
points, fused into the point network at the 128-channel stage) is decoded back to
every input point (PointNeXt feature propagation), so each point has a feature
``h_i``. The locality head then acts point by point:

* **translation**: every point predicts an offset from its own (normalised) position,
  ``t_i = p_i + o_i`` clamped to the workspace box; the action is ``sum_i w_i t_i`` with
  ``w = softmax`` over the points of a weight logit (at inference, with ``vote_radius``, the
  same mean over the votes of the heaviest mode only: :func:`vote_mode`);
* **rotation (3 x 72 bins), gripper, ignore-collisions**: every point predicts
  distributions, pooled with a second softmax weight over the points (or, with
  ``sgrv2.rotation_pool="target"``, by the points' nearness to the target position);
* **dense supervision**: besides the pooled losses (L1 x 300, cross-entropy), every point's
  own prediction is supervised with weights ``softmax(-d_i / 0.1 m)`` (translation) and
  ``softmax(-d_i / 0.3 m)`` (the rest), ``d_i`` the point's distance to the target position.

Language (with ``model.language``) meets the points three ways: the projected sentence
embedding is an input feature of every point (as in SGR here), it FiLM-modulates every
decoder stage, and the weight logits have a bilinear term between the sentence and each
point's feature, so that which points vote is decided where the instruction meets what
identifies the target. The weight branch sees only the point features (not the global
vector), the offsets see the point feature, its position and the global vector.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import torch
import torch.nn as nn
import torch.nn.functional as F

from sgr.config import PolicyInputs
from sgr.data import keys
from sgr.nn.encoders import encoder_class
from sgr.nn.pointnext import PointNeXtDecoder
from sgr.policies.sgr.modeling_sgr import SGRPolicy
from sgr.policies.sgrv2.configuration_sgrv2 import SGRv2Config

NB = keys.ROT_BINS
#: Per-point distribution channels: rotation 3 x 72 | open 2 | collide 2.
DIST_DIM = 3 * NB + keys.NUM_OPEN_CLASSES + keys.NUM_COLLISION_CLASSES
#: Per-point weight logits: translation, rotation/gripper/collision.
NUM_WEIGHTS = 2


class LocalityHead(nn.Module):
    """Per-point offsets, distributions and attention logits.

    Args:
        point_dim: C of the decoder's point features. global_dim: G of the global vector.
        text_dim: D of the sentence embedding (0: no language term in the weights). hidden: H.
    """

    def __init__(self, point_dim: int, global_dim: int, text_dim: int, hidden: int, grounding: bool = False) -> None:
        super().__init__()
        self.grounding = bool(grounding and text_dim)
        extra = point_dim + 3 if self.grounding else 0
        self.trunk = nn.Sequential(
            nn.Linear(point_dim + 3 + global_dim + extra, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, hidden),
            nn.ReLU(inplace=True),
        )
        # with grounding, two more channels per point: alpha, beta of the relational offset below
        self.offset = nn.Linear(hidden, 3 + (2 if self.grounding else 0))
        self.rgc = nn.Linear(hidden, DIST_DIM)  # "rgc" in checkpoints: rotation, gripper, collision
        self.weight = nn.Sequential(nn.Linear(point_dim, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, NUM_WEIGHTS))
        self.text_dim = text_dim
        if text_dim:
            self.key = nn.Linear(point_dim, hidden)
            self.query = nn.Linear(text_dim, NUM_WEIGHTS * hidden)
        if self.grounding:
            self.ground_key = nn.Linear(point_dim, hidden)
            # the point's own colour gets a key of its own: a colour word meets the colour directly
            self.ground_colour = nn.Sequential(nn.Linear(3, 64), nn.ReLU(inplace=True), nn.Linear(64, hidden))
            self.ground_query = nn.Linear(text_dim, hidden)
        self.hidden = hidden

    def forward(
        self,
        h: torch.Tensor,
        p: torch.Tensor,
        g: torch.Tensor,
        text: torch.Tensor | None,
        colors: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """h (B, N, C), p (B, N, 3) normalised, g (B, G), text (B, D) or None, colors (B, N, 3) ->
        offsets (B, N, 3), distribution logits (B, N, DIST_DIM), weight logits (B, N, 2) and the
        grounding attention (B, N) (softmax over the points; None without grounding)."""
        n = h.shape[1]
        if self.text_dim and text is None:
            raise ValueError("this SGRv2 head is language-conditioned: the batch needs the sentence embedding")
        parts = [h, p, g.unsqueeze(1).expand(-1, n, -1)]
        attn = None
        if self.grounding:
            k = self.ground_key(h)
            if colors is not None:
                k = k + self.ground_colour(colors)
            # no 1/sqrt(H): the attention has to single out a few dozen of ~1000 points, and at
            # the usual scale it learns an order of magnitude slower (tests/sgr/test_sgr_locality.py)
            logit = torch.einsum("bnh,bh->bn", k, self.ground_query(text))
            attn = torch.softmax(logit, dim=1)
            # the offsets read the attention but do not train it: with the action losses (L1 x 300)
            # flowing back into it, it drifted off the named object (SlideBlock: 5.5 cm from it at
            # step 500, 10 cm at step 1500); only the grounding loss moves it
            a = attn.detach()
            feat = torch.einsum("bn,bnc->bc", a, h)  # what the instruction names ...
            where = torch.einsum("bn,bnc->bc", a, p)  # ... and where it is
            parts += [feat.unsqueeze(1).expand(-1, n, -1), where.unsqueeze(1) - p]
        z = self.trunk(torch.cat(parts, -1))
        off = self.offset(z)
        if self.grounding:
            off = _relational(off, p, where)
        w = self.weight(h)
        if self.text_dim:
            q = self.query(text).view(-1, NUM_WEIGHTS, self.hidden)  # (B, 2, H)
            w = w + torch.einsum("bnh,bkh->bnk", self.key(h), q) / math.sqrt(self.hidden)
        return off, self.rgc(z), w, attn


def _relational(raw: torch.Tensor, p: torch.Tensor, where: torch.Tensor) -> torch.Tensor:
    """raw (B, N, 5) = offset o | alpha | beta, p (B, N, 3), where (B, 3) the grounded position ->
    offsets (B, N, 3) of ``q + alpha * u + beta * r`` from p, with ``q = p + o`` and ``r`` the
    horizontal vector from q to the grounded position, ``u`` its direction.

    A point on the object to move says where that object is (o, a local question) and how far
    to go towards or away from the named one (alpha: "5.7 cm behind the block, away from the
    target", beta: "all the way to the target"). Written as an MLP of ``where - p`` the
    direction is a normalisation the trunk has to learn; here it is a product of two numbers
    the points predict and a direction computed exactly."""
    o, alpha, beta = raw[..., :3], raw[..., 3:4], raw[..., 4:5]
    q = p + o
    r = where.unsqueeze(1) - q
    r = torch.cat([r[..., :2], torch.zeros_like(r[..., 2:])], -1)
    u = r / r.norm(dim=-1, keepdim=True).clamp_min(1e-3)
    return o + alpha * u + beta * r


def vote_mode(votes: torch.Tensor, w: torch.Tensor, radius: float, candidates: int = 256) -> torch.Tensor:
    """The weighted mean of the votes around their heaviest mode.

    Args:
        votes: (B, N, 3) the points' translation votes. w: (B, N) their weights (summing to one).
        radius: metres (in the votes' units). candidates: how many of the heaviest-weighted
            votes are tried as the mode's centre.
    Returns:
        (B, 3): among the candidates, the vote ``c`` with the most weight within ``radius`` of it;
        the weighted mean of the votes within ``radius`` of ``c``. Where the weights split between
        two objects, the plain mean ``sum_i w_i t_i`` lies between them; this lies on the heavier.
    """
    k = min(candidates, votes.shape[1])
    top = w.topk(k, dim=1).indices  # (B, k)
    centres = torch.gather(votes, 1, top.unsqueeze(-1).expand(-1, -1, 3))  # (B, k, 3)
    near = (torch.cdist(centres, votes) <= radius).to(w.dtype)  # (B, k, N)
    best = (near @ w.unsqueeze(-1)).squeeze(-1).argmax(1)  # (B,)
    sel = near[torch.arange(votes.shape[0], device=votes.device), best] * w  # (B, N), the centre's own weight > 0
    return (sel.unsqueeze(-1) * votes).sum(1) / sel.sum(1, keepdim=True)


def _split_distributions(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., DIST_DIM) -> rot (..., 3, 72), open (..., 2), collide (..., 2)."""
    rot = x[..., : 3 * NB].reshape(*x.shape[:-1], 3, NB)
    o = 3 * NB
    return rot, x[..., o : o + keys.NUM_OPEN_CLASSES], x[..., o + keys.NUM_OPEN_CLASSES :]


class SGRv2Policy(SGRPolicy):
    """SGRv2: SGR's representation, a PointNeXt decoder to every point, and the locality head.

    ``encode(batch)`` returns the per-point predictions (a dict); ``head_outputs`` pools them
    into the action (``trans (B, 3)`` world metres, ``rot (B, 3, 72)``, ``open (B, 2)``,
    ``collide (B, 2)`` as log-probabilities), so decoding is the shared one.
    """

    def __init__(self, conf: SGRv2Config, inputs: PolicyInputs) -> None:
        super().__init__(conf, inputs, semantic=True, global_head=False)
        m = inputs
        text_dim = encoder_class(m.encoder.name).text_dim if m.language else 0
        chans = self.fusion.encoder.stage_channels
        self.decoder = PointNeXtDecoder(chans, film_dim=text_dim)
        self.locality = LocalityHead(self.decoder.out_dim, chans[-1], text_dim, conf.head_dim, conf.grounding)
        lo = (self.bounds[:3] - self.centre) / self.scale
        hi = (self.bounds[3:] - self.centre) / self.scale
        self.register_buffer("box_lo", lo.clone())
        self.register_buffer("box_hi", hi.clone())

    def encode(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """Per-point predictions: ``p`` (B, N, 3) normalised input points, ``point_trans`` (B, N, 3)
        normalised and clamped to the box, ``distributions`` (B, N, DIST_DIM) logits, ``weights`` (B, N, 2)
        softmax over the points (translation, the rest)."""
        x = self.network_inputs(batch)
        stages = self.fusion.stages(x["p"], x["f"], x["plan"], x["pixels"], x["image_feats"], x["text"], x["image_hw"])
        g = stages[-1][1].amax(dim=1)
        h = self.decoder(stages, x["text"])
        off, dists, wlog, attn = self.locality(h, x["p"], g, x["text"], x["colors"])
        t = torch.maximum(torch.minimum(x["p"] + off, self.box_hi), self.box_lo)
        out = {"p": x["p"], "point_trans": t, "distributions": dists, "weights": torch.softmax(wlog, dim=1)}
        if attn is not None:
            out["grounding"] = attn
        return out

    def head_outputs(
        self, enc: Mapping[str, torch.Tensor], target: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """Pool the per-point predictions: trans (B, 3) world, rot (B, 3, 72), open (B, 2), collide (B, 2)
        as log-probabilities of the weighted mixtures. In eval mode with ``sgrv2.vote_radius > 0`` the
        translation is :func:`vote_mode`'s (training's pooled loss always takes the mean of every vote).
        With ``sgrv2.rotation_pool == "target"`` the rest is pooled around ``target`` (B, 3) world
        (training: the keyframe's position), else around the pooled translation."""
        conf = self.conf
        w_t, w_r = enc["weights"][..., 0], enc["weights"][..., 1]
        if not self.training and conf.vote_radius > 0:
            trans = vote_mode(enc["point_trans"] * self.scale + self.centre, w_t, conf.vote_radius)
        else:
            trans = (w_t.unsqueeze(-1) * enc["point_trans"]).sum(1) * self.scale + self.centre
        if conf.rotation_pool == "target":
            where = (trans.detach() if target is None else target.to(trans)).unsqueeze(1)  # (B, 1, 3)
            d = (enc["p"] * self.scale + self.centre - where).norm(dim=-1)  # (B, N)
            w_r = torch.softmax(-d / conf.temperature_pool, dim=1)
        rot, opn, col = _split_distributions(enc["distributions"])

        def pool(logits: torch.Tensor) -> torch.Tensor:  # (B, N, ..., C) -> (B, ..., C) log of the mixture
            lw = torch.log(w_r.clamp_min(1e-30)).view(*w_r.shape, *([1] * (logits.dim() - 2)))
            return torch.logsumexp(F.log_softmax(logits, -1) + lw, dim=1)

        return {"trans": trans, "rot": pool(rot), "open": pool(opn), "collide": pool(col)}

    def forward(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Pooled losses (as the v1 head) plus the dense per-point losses."""
        enc = self.encode_amp(batch)
        out = self.head_outputs(enc, target=batch[keys.B_ACT_POS])
        loss, logs = self.compute_loss(out, batch)
        conf, m = self.conf, self.inputs
        p_world = enc["p"] * self.scale + self.centre  # (B, N, 3)
        if conf.dense_loss > 0:
            pos = batch[keys.B_ACT_POS].to(out["trans"])
            d = (p_world - pos.unsqueeze(1)).norm(dim=-1)  # (B, N)
            a_t = torch.softmax(-d / conf.temperature_trans, dim=1)
            a_r = torch.softmax(-d / conf.temperature_rot, dim=1)
            t_world = enc["point_trans"] * self.scale + self.centre
            l_trans = (a_t * (t_world - pos.unsqueeze(1)).abs().mean(-1)).sum(1).mean()
            rot, opn, col = _split_distributions(enc["distributions"])
            n = rot.shape[1]
            bins = batch[keys.B_ACT_ROT_BINS].long().to(rot.device)  # (B, 3)
            ce_rot = (
                -torch.gather(F.log_softmax(rot, -1), 3, bins[:, None, :, None].expand(-1, n, -1, 1))
                .squeeze(-1)
                .sum(-1)
            )

            def ce(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:  # (B, N, C), (B,) -> (B, N)
                t = target.long().to(logits.device)[:, None, None].expand(-1, n, 1)
                return -torch.gather(F.log_softmax(logits, -1), 2, t).squeeze(-1)

            l_rot = (a_r * ce_rot).sum(1).mean()
            l_open = (a_r * ce(opn, batch[keys.B_ACT_OPEN])).sum(1).mean()
            l_col = (a_r * ce(col, batch[keys.B_ACT_COLLIDE])).sum(1).mean()
            dense = m.loss_trans * l_trans + m.loss_rot * l_rot + m.loss_open * l_open + m.loss_collide * l_col
            loss = loss + conf.dense_loss * dense
            logs["loss"] = float(loss.detach())
            logs["loss_dense"] = float(dense.detach())
            logs["loss_point_trans"] = float(l_trans.detach())
        if "grounding" in enc and conf.grounding_loss > 0 and keys.B_GROUND_POS in batch:
            gpos = batch[keys.B_GROUND_POS].to(enc["p"])  # (B, 3) world; NaN where the dataset has none
            known = torch.isfinite(gpos).all(-1)
            if bool(known.any()):
                known_points, attn = p_world[known], enc["grounding"][known]
                d = (known_points - gpos[known].unsqueeze(1)).norm(dim=-1)  # (b, N)
                target = torch.softmax(-d / conf.temperature_ground, dim=1)
                l_ground = -(target * torch.log(attn.clamp_min(1e-12))).sum(1).mean()
                loss = loss + conf.grounding_loss * l_ground
                logs["loss"] = float(loss.detach())
                logs["loss_ground"] = float(l_ground.detach())
                # how far the attention's pooled position is from the named object (metres)
                where = (attn.unsqueeze(-1) * known_points).sum(1)
                logs["ground_err_m"] = float((where - gpos[known]).norm(dim=-1).mean().detach())
        return loss, logs


def build(conf: SGRv2Config, inputs: PolicyInputs) -> SGRv2Policy:
    return SGRv2Policy(conf, inputs)
