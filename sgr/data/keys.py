"""Every dataset, observation and batch key of the SGR library, in one module.

The dataset contract (shared with ``demos/``, the builder, and ``eval/``, the
evaluator). A dataset is a directory ``DS`` holding ``DS/samples.h5`` and
``DS/meta.json``. ``samples.h5`` datasets have leading dimension ``S`` (samples):

=====================================  ===================  ==========================================
key                                    shape / dtype        meaning
=====================================  ===================  ==========================================
``obs/<camera>/rgb``                   (S, H, W, 3) uint8   colour image
``obs/<camera>/depth``                 (S, H, W) float32    depth in metres (0 = no return)
``obs/<camera>/intrinsic_cv``          (S, 3, 3) float32    OpenCV intrinsics
``obs/<camera>/extrinsic_cv``          (S, 3, 4) float32    world -> camera, OpenCV convention
``proprio``                            (S, 4) float32       see ``PROPRIO_*`` below
``action/pos``                         (S, 3) float32       TCP position, world frame (m)
``action/quat``                        (S, 4) float32       TCP orientation, wxyz (SAPIEN)
``action/rot_bins``                    (S, 3) int64         Euler xyz in 5-degree bins, 72 per axis
``action/open``                        (S,) int64           gripper open 0/1
``action/ignore_collisions``           (S,) int64           planner ignores collisions 0/1
``instruction``                        (S,) str             language instruction (utf-8)
``target_attribute``                   (S,) str             generalization attribute ("" if none)
``episode_id`` / ``seed`` / ``step``   (S,) int64           provenance of the sample
=====================================  ===================  ==========================================

File attributes: ``env_id`` (str), ``cameras`` (list of names), ``camera_size``
((H, W) of every camera).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

# the sampling plan's keys (fps_<s>, nbr_<s>, nbrt_<s>) are the point network's (sgr.nn.plan_keys)
from sgr.nn.plan_keys import B_FPS_PREFIX, B_NBR_PREFIX, B_ORDER_PREFIX, fps_key, nbr_key, order_key  # noqa: F401

# --------------------------------------------------------------------------- files
SAMPLES_FILE = "samples.h5"
META_FILE = "meta.json"
#: Prefix of the per-encoder feature cache written beside ``samples.h5``
#: (``features-<encoder>-<hash>.h5``), see :mod:`sgr.data`.
FEATURE_CACHE_PREFIX = "features"
#: Prefix of the sentence-embedding cache of methods that take the instruction but no image
#: features (``text-<encoder>-<hash>.h5``).
TEXT_CACHE_PREFIX = "text"
#: Prefix of the geometry cache (cropped/resampled points, FPS and ball-query indices).
POINT_CACHE_PREFIX = "points"

# --------------------------------------------------------------------------- cameras
# The library names no camera: a dataset records its cameras (``ATTR_CAMERAS``), a run takes them
# as configuration (``DataConfig.cameras``, by default the datasets' own). The task scenes' cameras
# are named once, on the ManiSkill side (``maniskill_tasks.base.CAMERAS``).

# --------------------------------------------------------------------------- observations
OBS = "obs"
RGB = "rgb"
DEPTH = "depth"
INTRINSIC = "intrinsic_cv"
EXTRINSIC = "extrinsic_cv"
CAMERA_FIELDS: tuple[str, ...] = (RGB, DEPTH, INTRINSIC, EXTRINSIC)


def obs_key(camera: str, field: str) -> str:
    """HDF5 path of one camera field, e.g. ``obs_key("front", "rgb") == "obs/front/rgb"``."""
    if field not in CAMERA_FIELDS:
        raise ValueError(f"unknown camera field {field!r}; expected one of {CAMERA_FIELDS}")
    return f"{OBS}/{camera}/{field}"


def stack_cameras(
    read: Callable[[str], Any], cameras: Sequence[str], fields: Sequence[str] = CAMERA_FIELDS, axis: int = 0
) -> dict[str, np.ndarray]:
    """``{field: np.stack([read(obs_key(camera, field)) for camera in cameras], axis)}``: the camera
    dimension K of an observation, a dataset slice or a sample (``read`` looks a key up in any of them)."""
    return {f: np.stack([np.asarray(read(obs_key(c, f))) for c in cameras], axis) for f in fields}


# --------------------------------------------------------------------------- proprioception
PROPRIO = "proprio"
PROPRIO_DIM = 4
PROPRIO_GRIPPER_OPEN = 0
PROPRIO_LEFT_FINGER = 1
PROPRIO_RIGHT_FINGER = 2
PROPRIO_TIMESTEP = 3


def normalized_timestep(k: int, num_keyframes: int) -> float:
    """PerAct-style timestep feature of the decision at keyframe index ``k``.

    ``(1 - k / (K - 1)) * 2 - 1`` with ``K = num_keyframes`` (the task's maximum
    number of decisions): 1.0 at the first decision, -1.0 at the last.
    """
    if num_keyframes < 2:
        raise ValueError(f"num_keyframes must be >= 2, got {num_keyframes!r}")
    if not 0 <= k < num_keyframes:
        raise ValueError(f"keyframe index k={k!r} outside [0, {num_keyframes})")
    return (1.0 - k / (num_keyframes - 1)) * 2.0 - 1.0


# --------------------------------------------------------------------------- actions
ACTION = "action"
ACTION_POS = "action/pos"
ACTION_QUAT = "action/quat"
ACTION_ROT_BINS = "action/rot_bins"
ACTION_OPEN = "action/open"
ACTION_IGNORE_COLLISIONS = "action/ignore_collisions"
ACTION_KEYS: tuple[str, ...] = (
    ACTION_POS,
    ACTION_QUAT,
    ACTION_ROT_BINS,
    ACTION_OPEN,
    ACTION_IGNORE_COLLISIONS,
)

#: Rotation discretisation: Euler xyz angles in 5-degree bins, 72 per axis.
ROT_RESOLUTION_DEG = 5
ROT_BINS = 360 // ROT_RESOLUTION_DEG
NUM_OPEN_CLASSES = 2
NUM_COLLISION_CLASSES = 2

# --------------------------------------------------------------------------- per-sample metadata
INSTRUCTION = "instruction"
TARGET_ATTRIBUTE = "target_attribute"
#: (S, 3) world position of the object the instruction names (a training-only label: the
#: grounding attention's target). Written where the task knows it (``instructed_position``).
GROUND_POS = "grounding/pos"
EPISODE_ID = "episode_id"
SEED = "seed"
STEP = "step"

# --------------------------------------------------------------------------- file attributes
ATTR_ENV_ID = "env_id"
ATTR_CAMERAS = "cameras"
ATTR_CAMERA_SIZE = "camera_size"

# --------------------------------------------------------------------------- model batches
# Keys of the dict that :class:`sgr.data.SGRDataset` yields and ``policy.forward`` takes.
# N = points, K = cameras, M_s = points after stage s of the point network.
B_POINTS = "points"  # (B, N, 3) float32 world frame (after augmentation)
B_COLORS = "colors"  # (B, N, 3) float32 in [-1, 1] (geometry.colors_to_unit)
B_PIXELS = "pixels"  # (B, N, 3) int64 (camera index, row, col) of every point
B_PROPRIO = "proprio"  # (B, 4) float32
B_IMAGE_FEATS = "image_feats"  # (B, K, C_img, h, w) float32 frozen dense features (cached)
B_TEXT_EMB = "text_emb"  # (B, D_text) float32 frozen sentence embedding (cached)
B_RGB = "rgb"  # (B, K, H, W, 3) uint8, only when features are not cached
B_INSTRUCTION = "instruction"  # list[str] of length B
B_IMAGE_HW = "image_hw"  # (H, W) camera image size, python ints
B_TASK_ID = "task_id"  # (B,) int64 index of the dataset a sample came from
B_GROUND_POS = "ground_pos"  # (B, 3) float32 position of the instructed object (augmented; NaN: unknown)
B_ACT_POS = "act_pos"  # (B, 3) float32 target TCP position (augmented)
B_ACT_ROT_BINS = "act_rot_bins"  # (B, 3) int64 target rotation bins (augmented)
B_ACT_OPEN = "act_open"  # (B,) int64
B_ACT_COLLIDE = "act_ignore_collisions"  # (B,) int64
