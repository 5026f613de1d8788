"""The PerAct-style baseline's sizes (``model.policy`` of ``--method peract``): the voxel grid and the
Perceiver."""

from __future__ import annotations

from dataclasses import dataclass

from sgr.config import DEFAULT_HEAD, PolicyConfig
from sgr.utils.checks import check, positive_int


@dataclass
class PerActConfig(PolicyConfig):
    """The PerAct-style voxel baseline (``--method peract``, :mod:`sgr.policies.peract.modeling_peract`)."""

    voxel_size: int = 100
    """V: voxels per side of the workspace grid (PerAct: 100)."""
    patch_size: int = 5
    """Side of the 3D-conv patches (PerAct: 5, so 20^3 tokens); must divide ``voxel_size``."""
    voxel_dim: int = 64
    """Channels of the voxel preprocessing and patch embeddings (PerAct: 64)."""
    num_latents: int = 2048
    """Perceiver latents (PerAct: 2048)."""
    latent_dim: int = 512
    """Channels of the latents (PerAct: 512)."""
    depth: int = 6
    """Latent self-attention layers (PerAct: 6)."""
    heads: int = 8
    """Heads of the latent self-attention (cross-attention uses one, as PerAct)."""
    lang_tokens: int = 8
    """Language tokens made from the frozen sentence embedding (with ``model.language``)."""
    lang_film: bool = False
    """Also FiLM every voxel's features by the sentence embedding (``x * (1 + g) + b``, g and b a
    linear map of it; with ``model.language``). Not PerAct's: at the ``cpu`` budget the Perceiver
    alone never read the instruction (docs/policies/peract.md), so ``cpu`` and ``smoke`` turn it on."""
    loss_trans_ce: float = 1.0
    """Weight of the translation Q-map cross-entropy (PerAct: 1)."""
    head_mlps: tuple[int, ...] = DEFAULT_HEAD
    """Hidden sizes of the global head on the Perceiver's pooled latents (rotation, gripper, collision)."""

    def __post_init__(self) -> None:
        self.head_mlps = tuple(int(h) for h in self.head_mlps)
        check(
            len(self.head_mlps) > 0 and all(h > 0 for h in self.head_mlps),
            f"peract.head_mlps must be positive sizes, got {self.head_mlps!r}",
        )
        for name in (
            "voxel_size",
            "patch_size",
            "voxel_dim",
            "num_latents",
            "latent_dim",
            "depth",
            "heads",
            "lang_tokens",
        ):
            positive_int(f"peract.{name}", getattr(self, name))
        check(isinstance(self.lang_film, bool), f"peract.lang_film must be true or false, got {self.lang_film!r}")
        check(
            self.voxel_size % self.patch_size == 0,
            f"peract.patch_size={self.patch_size!r} must divide peract.voxel_size={self.voxel_size!r}",
        )
        check(
            self.latent_dim % self.heads == 0,
            f"peract.heads={self.heads!r} must divide peract.latent_dim={self.latent_dim!r}",
        )
        check(
            isinstance(self.loss_trans_ce, (int, float)) and self.loss_trans_ce >= 0,
            f"peract.loss_trans_ce must be >= 0, got {self.loss_trans_ce!r}",
        )

    def head_sizes(self) -> tuple[int, ...]:
        return self.head_mlps

    @classmethod
    def preset(cls, name: str) -> PerActConfig:
        """PerAct's sizes at a preset (:data:`PERACT_PRESETS`)."""
        return cls(**PERACT_PRESETS[name])


#: PerAct sizes of the presets: a grid a CPU step can take (smoke, cpu) and PerAct's own (paper).
PERACT_PRESETS: dict[str, dict[str, int | bool]] = {
    "smoke": {
        "voxel_size": 16,
        "patch_size": 4,
        "voxel_dim": 16,
        "num_latents": 32,
        "latent_dim": 64,
        "depth": 2,
        "heads": 4,
        "lang_film": True,
    },
    # PerAct's 2.5 cm cells over the 1 m box, narrower and fewer latents: 52 GFLOP a step at batch 8
    # (sgrv2's cpu step: 42), so it trains at the budget the others do (docs/policies/peract.md)
    "cpu": {
        "voxel_size": 40,
        "patch_size": 5,
        "voxel_dim": 16,
        "num_latents": 128,
        "latent_dim": 128,
        "depth": 2,
        "heads": 8,
        "lang_film": True,
    },
    "paper": {},
}
