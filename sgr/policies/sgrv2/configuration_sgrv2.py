"""SGRv2's sizes and losses (``model.policy`` of ``--method sgrv2``): the encoder-decoder point network
and the locality head."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from sgr.config import PolicyConfig
from sgr.nn.config import PointNetConfig
from sgr.utils.checks import check, positive_int


def _sgrv2_pointnet() -> PointNetConfig:
    return PointNetConfig(strides=(1, 2, 2, 2, 2), blocks=(1, 1, 1, 1, 1), rgb_dim=64)


ROTATION_POOLS = ("learned", "target")


@dataclass
class SGRv2Config(PolicyConfig):
    """SGRv2 (``--method sgrv2``): an encoder-decoder point network and the locality head.

    Every point predicts an offset from its own position, rotation / gripper / collision
    distributions and two attention logits; the action is their softmax-weighted pooling.
    Training adds dense supervision: per-point losses weighted by ``softmax(-d / T)``, d the
    point's distance to the target position (SGRv2, Zhang et al. 2024)."""

    pointnet: PointNetConfig = field(default_factory=_sgrv2_pointnet)
    """Encoder sizes (no global stage: the decoder brings every stage back to the points)."""
    head_dim: int = 128
    """Hidden width of the per-point head (official pointnext-xl_seg: 256)."""
    temperature_trans: float = 0.1
    """T (metres) of the per-point translation loss weights."""
    temperature_rot: float = 0.3
    """T (metres) of the per-point rotation / gripper / collision loss weights."""
    rotation_pool: str = "learned"
    """How the per-point rotation / gripper / collision distributions are pooled into the action:
    ``learned``, by the second softmax weight over the points (the official code); ``target``, by
    ``softmax(-d / temperature_pool)``, d the point's distance to the target position (the
    keyframe's in training, the pooled translation's at inference), so the points where the
    gripper goes decide its rotation. Measured on PhoneOnBase (docs/results.md): the learned
    weight sat on the gripper's own points, 25 cm from the grasp, with none within 3 cm of it."""
    temperature_pool: float = 0.05
    """T (metres) of ``rotation_pool="target"``."""
    dense_loss: float = 1.0
    """Weight of the per-point (dense) losses relative to the pooled ones (0 = no dense supervision)."""
    grounding: bool = False
    """With language: a sentence-queried attention over the points pools the feature and the position
    of what the instruction names, and every point's offset sees them (relative to itself)
    (``sgr.train --grounding``). ``sgr.train``'s default ``auto`` turns it on for relational
    instructions (the task's ``RELATIONAL``, in ``meta.json``) whose object's position the dataset
    records (``grounding/pos``)."""
    grounding_loss: float = 1.0
    """Weight of the grounding attention's cross-entropy against ``softmax(-d / temperature_ground)``,
    d the point's distance to the instructed object (datasets that record ``grounding/pos``)."""
    temperature_ground: float = 0.02
    """T (metres) of the grounding attention's target distribution."""
    vote_radius: float = 0.06
    """Inference only: the translation is the weighted mean of the point votes (``p_i + o_i``) within
    this distance (metres) of the heaviest mode of the votes (the vote with the most weight within
    it), not of all of them; where the weights split between two objects the mean lands between
    them. 0 pools every vote (the official code). Training's pooled loss always uses every vote.
    A configuration written before this field reads as 0, the pooling its checkpoints were
    evaluated with."""

    def __post_init__(self) -> None:
        if isinstance(self.pointnet, dict):
            self.pointnet = PointNetConfig(**self.pointnet)
        check(
            self.pointnet.strides[-1] != 1,
            f"sgrv2.pointnet.strides must not end in a global stage (1), got {self.pointnet.strides!r}",
        )
        positive_int("sgrv2.head_dim", self.head_dim)
        check(
            self.rotation_pool in ROTATION_POOLS,
            f"sgrv2.rotation_pool must be one of {ROTATION_POOLS}, got {self.rotation_pool!r}",
        )
        for name in ("temperature_trans", "temperature_rot", "temperature_ground", "temperature_pool"):
            v = getattr(self, name)
            check(isinstance(v, (int, float)) and v > 0, f"sgrv2.{name} must be > 0, got {v!r}")
        for name in ("dense_loss", "grounding_loss", "vote_radius"):
            v = getattr(self, name)
            check(isinstance(v, (int, float)) and v >= 0, f"sgrv2.{name} must be >= 0, got {v!r}")
        check(isinstance(self.grounding, bool), f"sgrv2.grounding must be true or false, got {self.grounding!r}")

    def point_net(self) -> PointNetConfig:
        return self.pointnet

    def head_sizes(self) -> tuple[int, ...]:
        return self.pointnet.head_mlps  # unused: SGRv2 brings its own per-point head

    @classmethod
    def preset(cls, name: str) -> SGRv2Config:
        return sgrv2_preset(name)


#: SGRv2 sizes of the presets: CPU-sized PointNeXt-S encoder-decoder (smoke, cpu) and the official
#: ``pointnext-xl_seg`` configuration (paper: blocks 1 4 7 4 4, strides 1 4 4 4 4, width 64, head 256).
SGRV2_PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {"head_dim": 32},
    "cpu": {},
    "paper": {
        "pointnet": {
            "width": 64,
            "strides": (1, 4, 4, 4, 4),
            "blocks": (1, 4, 7, 4, 4),
            "rgb_dim": 64,
            "radius": 0.1,
            "radius_scaling": 2.0,
            "sa_layers": 1,
            "sa_use_res": False,
        },
        "head_dim": 256,
    },
}


def sgrv2_preset(name: str) -> SGRv2Config:
    """The SGRv2 sizes of a preset (see :data:`SGRV2_PRESETS`)."""
    d = dict(SGRV2_PRESETS[name])
    pn = dataclasses.asdict(_sgrv2_pointnet())
    pn.update(d.pop("pointnet", {}))
    return SGRv2Config(pointnet=PointNetConfig(**pn), **d)
