"""The paper's baselines and ablations, one file a method.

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

Every module here is imported by :mod:`sgr.methods` when a method is first looked up; a module
registers its method with ``@register_method(name, ...)`` on its builder. A new baseline is one new
file here (``common.py`` holds shared pieces and registers nothing).
"""
