"""The sizes of the PointNeXt point network (:mod:`sgr.nn.pointnext`), shared by SGR, SGRv2 and the point baselines."""

from __future__ import annotations

from dataclasses import dataclass

from sgr.utils.checks import check, positive_int


@dataclass
class PointNetConfig:
    """PointNeXt-S geometric branch (the official SGR configuration by default)."""

    width: int = 32
    """Channels of the stem; doubled by every stride-2 stage."""
    strides: tuple[int, ...] = (1, 2, 2, 2, 2, 1)
    """Per-stage downsampling; the first 1 is the stem, a trailing 1 the global (all-point) stage."""
    blocks: tuple[int, ...] = (1, 1, 1, 1, 1, 1)
    """Blocks per stage: the set abstraction, then ``blocks - 1`` InvResMLP blocks (PointNeXt-S: all 1;
    PointNeXt-XL, SGRv2's paper size: 1, 4, 7, 4, 4). The stem (stage 0) has one."""
    radius: float = 0.15
    """Ball-query radius of the first stride-2 stage, in normalised coordinates (workspace half-extent = 1)."""
    radius_scaling: float = 1.5
    """Radius factor per stride-2 stage."""
    nsample: int = 32
    """Neighbours per ball query."""
    sa_layers: int = 2
    """Shared-MLP layers per set abstraction."""
    sa_use_res: bool = True
    """Residual (skip-conv) connection in the stride-2 set abstractions."""
    proprio_dim: int = 32
    """Proprioception is embedded by a linear layer to this many channels and tiled over the points."""
    rgb_dim: int = 0
    """Point colours are embedded by a linear layer 3 -> this (0 = no colour in the geometric branch: the
    paper's SGR; ``sgr-rgb-points`` and ``pointnext-lfs`` use 64)."""
    lang_dim: int = 32
    """With ``model.language`` the sentence embedding is embedded by a linear layer to this many channels
    and tiled over the points, beside the proprioception (language at the points)."""
    fuse_stage: int = 2
    """Semantic features are concatenated after this stage (stage 2 = the 128-channel stage)."""
    head_mlps: tuple[int, ...] = (512, 256)
    """Hidden sizes of the action head."""

    def __post_init__(self) -> None:
        self.strides = tuple(int(s) for s in self.strides)
        self.blocks = tuple(int(b) for b in self.blocks)
        self.head_mlps = tuple(int(h) for h in self.head_mlps)
        positive_int("pointnet.width", self.width)
        check(
            len(self.strides) >= 2 and self.strides[0] == 1,
            f"pointnet.strides must start with the stem's 1, got {self.strides!r}",
        )
        check(
            all(s in (1, 2, 4) for s in self.strides),
            f"pointnet.strides must be 1, 2 or 4, got {self.strides!r}",
        )
        check(
            all(s > 1 for s in self.strides[1:-1]),
            f"pointnet.strides: only the first and last stage may have stride 1, got {self.strides!r}",
        )
        check(
            len(self.blocks) == len(self.strides) and all(b >= 1 for b in self.blocks) and self.blocks[0] == 1,
            f"pointnet.blocks must be one count >= 1 per stage, 1 for the stem, got {self.blocks!r}",
        )
        check(
            self.strides[-1] != 1 or self.blocks[-1] == 1,
            f"pointnet.blocks: the global (stride 1) stage takes no InvResMLP blocks, got {self.blocks!r}",
        )
        check(self.radius > 0, f"pointnet.radius must be > 0, got {self.radius!r}")
        check(self.radius_scaling > 0, f"pointnet.radius_scaling must be > 0, got {self.radius_scaling!r}")
        positive_int("pointnet.nsample", self.nsample)
        positive_int("pointnet.sa_layers", self.sa_layers)
        positive_int("pointnet.proprio_dim", self.proprio_dim)
        positive_int("pointnet.lang_dim", self.lang_dim)
        check(
            isinstance(self.rgb_dim, int) and self.rgb_dim >= 0,
            f"pointnet.rgb_dim must be >= 0, got {self.rgb_dim!r}",
        )
        check(
            1 <= self.fuse_stage < len(self.strides) - (self.strides[-1] == 1),
            f"pointnet.fuse_stage must name a downsampling stage, got {self.fuse_stage!r}",
        )
        check(
            len(self.head_mlps) > 0 and all(h > 0 for h in self.head_mlps),
            f"pointnet.head_mlps must be positive sizes, got {self.head_mlps!r}",
        )

    # derived --------------------------------------------------------------------------
    def channels(self) -> list[int]:
        """Output channels of every stage: [32, 64, 128, 256, 512, 512] for PointNeXt-S."""
        out, w = [], self.width
        for s in self.strides:
            if s != 1:
                w *= 2
            out.append(w)
        return out

    def radii(self) -> list[float]:
        """Ball-query radius of every stage (openpoints ``_to_full_list`` with one block per stage)."""
        out, r = [], self.radius
        for s in self.strides:
            out.append(r)
            if s != 1:
                r *= self.radius_scaling
        return out

    def down_stages(self) -> list[int]:
        """Indices of the stages that subsample (FPS + ball query)."""
        return [i for i, s in enumerate(self.strides) if i > 0 and s != 1]

    def stage_sizes(self, num_points: int) -> list[int]:
        """Points after every stage for ``num_points`` inputs (the global stage keeps its input count)."""
        out, n = [], num_points
        for s in self.strides:
            n = n // s if s != 1 else n
            out.append(n)
        return out
