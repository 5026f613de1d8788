"""The paper's RLBench tasks as ManiSkill3 environments; importing this registers them."""

import logging
import os

from mani_skill.utils.logging_utils import logger as _ms_logger

# ManiSkill logs every trajectory merge at INFO and warns on every env that there is no
# CUDA renderer; keep the console for progress bars unless MS_LOG_LEVEL says otherwise.
_ms_logger.setLevel(os.environ.get("MS_LOG_LEVEL", "ERROR").upper())
logging.getLogger("mani_skill").setLevel(_ms_logger.level)

from maniskill_tasks.reach_shape import ReachShapeEnv
from maniskill_tasks.reach_target import ReachTargetEnv
from maniskill_tasks.slide_block import SlideBlockToColorTargetEnv

GENERALIZATION_TASKS = ("ReachTarget-v1", "SlideBlockToColorTarget-v1", "ReachShape-v1")
TASKS = GENERALIZATION_TASKS
"""Every task this package registers."""


def resolve_task(name: str) -> str:
    """``"ReachShape"`` or ``"ReachShape-v1"`` -> ``"ReachShape-v1"``; ValueError naming the choices."""
    env_id = name if name.endswith("-v1") else f"{name}-v1"
    if env_id not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of {', '.join(t[:-3] for t in TASKS)}")
    return env_id


__all__ = ["ReachShapeEnv", "ReachTargetEnv", "SlideBlockToColorTargetEnv", "TASKS", "GENERALIZATION_TASKS",
           "resolve_task"]
