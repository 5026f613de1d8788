"""The batch keys of a point network's sampling plan (:func:`sgr.nn.pointnext.build_plan`): the FPS
indices, ball-query neighbours and their transposed order of every subsampling stage. They live with
the network that reads them; :mod:`sgr.data.keys` re-exports them beside the other batch keys."""

B_FPS_PREFIX = "fps_"  # fps_<s>: (B, M_s) int64 indices into the stage s-1 points
B_NBR_PREFIX = "nbr_"  # nbr_<s>: (B, M_s, k) int64 ball-query neighbours in stage s-1
B_ORDER_PREFIX = "nbrt_"  # nbrt_<s>: (B, M_s*k) int64 stable argsort of the flattened nbr_<s>


def fps_key(stage: int) -> str:
    """Batch key of the FPS indices produced by point-network stage ``stage``."""
    return f"{B_FPS_PREFIX}{stage}"


def nbr_key(stage: int) -> str:
    """Batch key of the ball-query neighbour indices used by point-network stage ``stage``."""
    return f"{B_NBR_PREFIX}{stage}"


def order_key(stage: int) -> str:
    """Batch key of the transposed-neighbour order (see ``sgr.nn.grouped_mlp.transpose_order``) of ``stage``."""
    return f"{B_ORDER_PREFIX}{stage}"
