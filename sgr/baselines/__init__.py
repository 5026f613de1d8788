"""The paper's baselines and ablations, registered as methods of :mod:`sgr.methods`.

=================  ===========================================================  ======================
method             what it is                                                   batches carry
=================  ===========================================================  ======================
``pointnext-lfs``  PointNeXt-S alone from scratch, RGB as point features        points
``densefusion``    SGR, frozen encoder -> same-shaped CNN trained from scratch  points + raw views
``sgr-rgb-points`` SGR with RGB also embedded in the geometric branch's points  points + cached maps
``clip-2d``        frozen 2D encoder per view + depth CNN, fused, MLP           cached maps + views
``r3m``            as clip-2d with R3M's ResNet-50 (needs ``--weights``)        raw views
``pointnext-ulip`` ULIP-pretrained PointNeXt (needs weights; see its module)    points
``peract``         PerAct-style voxel grid + Perceiver, single level            raw views
=================  ===========================================================  ======================

Single-view variants are any method with ``--cameras front``.
"""

from __future__ import annotations

from sgr.baselines import clip_2d, densefusion, peract, pointnext_lfs, pointnext_ulip, r3m, sgr_rgb_points
from sgr.methods import MethodSpec, register_method

register_method(
    MethodSpec(
        name="pointnext-lfs",
        build=pointnext_lfs.build,
        image_features=False,
        points=True,
        description="PointNeXt-S alone, learned from scratch, RGB as point features",
    )
)
register_method(
    MethodSpec(
        name="densefusion",
        build=densefusion.build,
        image_features=False,
        points=True,
        images=True,
        description="SGR with its frozen encoder replaced by a same-shaped CNN trained from scratch",
    )
)
register_method(
    MethodSpec(
        name="sgr-rgb-points",
        build=sgr_rgb_points.build,
        description="SGR with RGB added to the geometric branch's points (ablation)",
    )
)
register_method(
    MethodSpec(
        name="clip-2d",
        build=clip_2d.build,
        image_features=True,
        points=False,
        images=True,
        description="frozen 2D encoder on the RGB views + 2D CNN on depth, fused, MLP head",
    )
)
register_method(
    MethodSpec(
        name="r3m",
        build=r3m.build,
        image_features=False,
        points=False,
        images=True,
        weights=r3m.MESSAGE,
        description="as clip-2d with R3M's frozen ResNet-50 (local weights: --weights PATH)",
    )
)
register_method(
    MethodSpec(
        name="pointnext-ulip",
        build=pointnext_ulip.build,
        image_features=False,
        points=True,
        weights=pointnext_ulip.MESSAGE,
        description="ULIP-pretrained frozen PointNeXt (local weights: --weights PATH)",
    )
)
register_method(
    MethodSpec(
        name="peract",
        build=peract.build,
        image_features=False,
        points=False,
        images=True,
        description="PerAct-style voxel grid + Perceiver, translation Q-map (single level)",
    )
)
