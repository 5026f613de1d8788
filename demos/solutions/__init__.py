"""Motion-planning solutions, one module per task; ``SOLUTIONS[env_id](env, solver)``."""

from demos.solutions import reach_shape, reach_target, slide_block

SOLUTIONS = {
    "ReachTarget-v1": reach_target.solve,
    "SlideBlockToColorTarget-v1": slide_block.solve,
    "ReachShape-v1": reach_shape.solve,
}
