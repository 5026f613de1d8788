"""Network pieces the policies share: PointNeXt (:mod:`~sgr.nn.pointnext`, sizes in
:mod:`~sgr.nn.config`) with its fused grouped-MLP kernel (:mod:`~sgr.nn.grouped_mlp`) and point
ops (:mod:`~sgr.nn.pointops`: FPS, ball query, interpolation), the semantic branch
(:mod:`~sgr.nn.semantic`), SGR's fusion of the two (:mod:`~sgr.nn.fusion`), the from-scratch
2D CNNs of the image baselines (:mod:`~sgr.nn.cnn`) and the frozen 2D encoders
(:mod:`sgr.nn.encoders`, a registry of its own). Pure torch, CPU and CUDA alike; this package
imports none of them.
"""
