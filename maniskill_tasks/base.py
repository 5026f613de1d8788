"""Shared base for the SGR tasks: a Panda with a wrist camera on a table, four RGB-D
cameras placed as RLBench places them, language instructions and attribute splits.

World frame (ManiSkill's ``TableSceneBuilder``): the table top is ``z = 0``, the robot
base stands at ``(-0.615, 0, 0)`` facing +x, the workspace is roughly
``x in [-0.35, 0.25]``, ``y in [-0.3, 0.3]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.scene_builder.table import TableSceneBuilder

from maniskill_tasks import robot
from maniskill_tasks.attributes import SPLITS

ROBOT_UID = robot.UID
"""ManiSkill's ``panda_wristcam`` with a box for the camera body (``maniskill_tasks.robot``)."""
ROBOT_BASE = (-0.615, 0.0, 0.0)
WRIST_CAMERA = "hand_camera"
"""ManiSkill's name for the Panda wrist camera (of ``panda_wristcam``)."""
TABLE_TOP_Z = 0.0
"""height of the table top (m): points below it (table legs, floor) are never part of a task's box"""


@dataclass(frozen=True)
class CameraPlacement:
    """A fixed camera: eye and look-at target in the world frame, vertical field of view."""

    eye: tuple[float, float, float]
    """camera position (m)"""
    target: tuple[float, float, float]
    """point the optical axis passes through (m)"""
    fov: float
    """vertical field of view (rad)"""


# RLBench: `front` faces the robot across the table; the shoulder cameras sit above and
# beside the robot base, looking down at the workspace.
STATIC_CAMERAS: dict[str, CameraPlacement] = {
    "front": CameraPlacement(eye=(0.6, 0.0, 0.5), target=(-0.12, 0.0, 0.05), fov=np.deg2rad(55)),
    "left_shoulder": CameraPlacement(eye=(-0.55, 0.5, 0.6), target=(0.0, 0.05, 0.0), fov=np.deg2rad(60)),
    "right_shoulder": CameraPlacement(eye=(-0.55, -0.5, 0.6), target=(0.0, -0.05, 0.0), fov=np.deg2rad(60)),
}
CAMERAS: tuple[str, ...] = (*STATIC_CAMERAS, WRIST_CAMERA)
"""The four RGB-D cameras of every task, in the order datasets and policies stack them: the one
definition of their names (``demos`` and ``eval`` take them from here; ``sgr`` reads them from a
dataset's ``cameras`` attribute or its configuration)."""


def set_actor_color(actor, env_idx, rgb) -> None:
    """Set the base colour of every render shape of ``actor`` in the sub-scenes ``env_idx``.

    rgb: ``(len(env_idx), 3)`` in [0, 1]. Works per episode without reconfiguring.
    """
    rgb = np.asarray(rgb, dtype=np.float32).reshape(len(env_idx), 3)
    for k, i in enumerate(np.asarray(env_idx.cpu() if torch.is_tensor(env_idx) else env_idx).tolist()):
        body = actor._objs[i].find_component_by_type(sapien.render.RenderBodyComponent)
        for shape in body.render_shapes:
            parts = shape.parts if isinstance(shape, sapien.render.RenderShapeTriangleMesh) else [shape]
            for part in parts:
                part.material.set_base_color([*rgb[k].tolist(), 1.0])


class SGRViews:
    """What every env of this project shares, whoever defines its scene: the Panda with its
    box-drawn wrist camera at the rest pose plus noise, the four RLBench-placed RGB-D cameras, a
    split, and one instruction per parallel env. Mixed in before a ManiSkill env class: before
    ``BaseEnv`` by :class:`SGRTaskEnv`, before ManiSkill's own task classes by
    ``maniskill_tasks.upstream``.

    Keyword arguments beyond the env class's own:
        camera_size: side of every camera image in pixels (128 as in the paper).
        cameras: the views to render, a subset of ``CAMERAS``
            (``("front",)`` for the single-view setup).
        split: ``"seen"``, ``"unseen"`` or ``"all"``: which target attributes episodes draw
            (a task without attribute splits narrows ``SPLITS`` to ``("seen",)``).
        robot_init_qpos_noise: std of the noise added to the rest joint angles.

    After every reset ``instructions`` holds one instruction per parallel env and
    ``target_attributes`` the target's colour or shape name per env.
    """

    SPLITS: tuple[str, ...] = SPLITS
    """the splits the task accepts"""
    MAX_DECISIONS: int = 5
    """Keyframe decisions a policy gets in closed-loop evaluation."""
    WORKSPACE_BOUNDS: tuple[float, float, float, float, float, float] = (
        -0.7,
        -0.5,
        TABLE_TOP_Z - 0.01,
        0.3,
        0.5,
        0.98,
    )
    """Task-fitted crop (x0, y0, z0, x1, y1, z1), metres, world frame: where the task's objects and
    keyframes lie. ``demos.build_dataset`` writes it to ``meta.json`` and policies crop their point
    clouds to it (the official SGR crops to scene bounds). ``z0`` sits just under the table top, so
    nothing below the table is kept; tasks whose objects stand on the table raise it above the top
    to drop the table too.
    The default is a 1 m box over the table in front of the Panda."""
    RELATIONAL: bool = False
    """The instruction names an object the action is relative to, not the one acted on
    (SlideBlockToColorTarget: push the block onto the named target, 15 cm away).
    ``demos.build_dataset`` writes it to ``meta.json``; ``sgr.train --grounding auto`` gives
    SGRv2 its grounding attention and relational offset there."""

    def __init__(
        self,
        *args,
        robot_uids=ROBOT_UID,
        camera_size: int = 128,
        cameras=CAMERAS,
        split: str = "seen",
        robot_init_qpos_noise: float = 0.02,
        **kwargs,
    ):
        cameras = tuple(cameras)
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown or not cameras:
            raise ValueError(f"cameras={cameras!r}: choose a non-empty subset of {CAMERAS}")
        if split not in self.SPLITS:
            raise ValueError(f"split={split!r}: choose one of {self.SPLITS}")
        if int(camera_size) < 16:
            raise ValueError(f"camera_size={camera_size!r}: must be an integer >= 16")
        self.camera_size = int(camera_size)
        self.cameras = cameras
        self.split = split
        self.robot_init_qpos_noise = robot_init_qpos_noise
        self.instructions: list[str] = []
        self.target_attributes: list[str] = []
        sensor_configs = dict(kwargs.pop("sensor_configs", None) or {})
        sensor_configs.setdefault("width", self.camera_size)
        sensor_configs.setdefault("height", self.camera_size)
        kwargs.update(self._scene_kwargs())
        super().__init__(*args, robot_uids=robot_uids, sensor_configs=sensor_configs, **kwargs)

    def _scene_kwargs(self) -> dict:
        """Keyword arguments for the env class after this mixin (``BaseEnv`` takes none of ours)."""
        return {}

    # ------------------------------------------------------------------ views
    @property
    def _default_sensor_configs(self):
        return [
            CameraConfig(
                name,
                sapien_utils.look_at(eye=c.eye, target=c.target),
                self.camera_size,
                self.camera_size,
                c.fov,
                0.01,
                10,
            )
            for name, c in STATIC_CAMERAS.items()
            if name in self.cameras
        ]

    def _setup_sensors(self, options: dict):
        super()._setup_sensors(options)
        for uid in list(self._sensors):  # drop the wrist camera when it is not asked for
            if uid not in self.cameras:
                self._sensors.pop(uid)
                self._sensor_configs.pop(uid, None)

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[0.6, 0.7, 0.6], target=[-0.1, 0.0, 0.1])
        return CameraConfig("render_camera", pose, 512, 512, 1, 0.01, 100)

    # ---------------------------------------------------------------- episode
    def _initialize_robot(self, b: int) -> None:
        """Rest pose plus noise, drawn as ``TableSceneBuilder`` draws it for ``panda_wristcam``
        (the table scene knows only ManiSkill's robot uids, so it leaves this robot alone)."""
        qpos = robot.REST_QPOS + self._episode_rng.normal(0, self.robot_init_qpos_noise, (b, len(robot.REST_QPOS)))
        qpos[:, -2:] = robot.REST_QPOS[-2:]
        self.agent.reset(qpos)
        self.agent.robot.set_pose(sapien.Pose(list(ROBOT_BASE)))

    def _set_instructions(self, env_idx: torch.Tensor, instructions: list[str], attributes: list[str]) -> None:
        """Record the instruction and the target attribute of the envs ``env_idx``."""
        if len(self.instructions) != self.num_envs:
            self.instructions = [""] * self.num_envs
            self.target_attributes = [""] * self.num_envs
        for k, i in enumerate(env_idx.cpu().tolist()):
            self.instructions[i] = instructions[k]
            self.target_attributes[i] = attributes[k]

    def instructed_position(self) -> torch.Tensor | None:
        """``(B, 3)`` world position of the object the instruction names, or None where the task
        has no single such object. A training-only label: ``demos.build_dataset`` records it as
        ``grounding/pos`` and SGRv2's grounding attention is supervised with it; policies never
        see it at evaluation."""
        return None

    def distractor_positions(self) -> torch.Tensor | None:
        """``(B, K, 3)`` where a policy that took another object for the instructed one would go:
        for each of the K other objects, the point the task's solution reaches for its target
        (the ball's centre, the point above the shape). None where the task has no such objects.
        For failure analysis only (``eval.protocol.records.failure_category``: ``wrong object``);
        policies never see it."""
        return None


class SGRTaskEnv(SGRViews, BaseEnv):
    """Base for the SGR tasks (see the module docstring for the frame, :class:`SGRViews` for
    the keyword arguments and the cameras).

    A task subclass defines:
        ``_load_objects(options)``: build its actors (once per reconfiguration);
        ``_initialize_objects(env_idx, rngs) -> list[str]``: place and colour them for the
            envs ``env_idx``, drawing every random choice from ``rngs`` (one numpy RNG per
            env, from ``_batched_episode_rng``) so that a seed fixes the episode, and
            return the target attribute name per env;
        ``evaluate()`` with ``"success"``, and a dense reward.
    """

    SUPPORTED_ROBOTS = [ROBOT_UID]
    SUPPORTED_OBS_MODES = (
        "none",
        "state",
        "state_dict",
        "sensor_data",
        "rgb",
        "depth",
        "segmentation",
        "rgbd",
        "rgb+depth",
        "rgb+depth+segmentation",
        "rgb+segmentation",
        "depth+segmentation",
        "pointcloud",
    )
    INSTRUCTION_TEMPLATES: tuple[str, ...] = ("{}",)
    """Instruction templates; ``{}`` is replaced by the target attribute name."""

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=list(ROBOT_BASE)))

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(self, robot_init_qpos_noise=self.robot_init_qpos_noise)
        self.table_scene.build()
        self._load_objects(options)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            self.table_scene.initialize(env_idx)  # the table; it knows only ManiSkill's robot uids
            self._initialize_robot(len(env_idx))
            rngs = [self._batched_episode_rng[i] for i in env_idx.cpu().tolist()]
            names = self._initialize_objects(env_idx, rngs)
            instructions = [
                self.INSTRUCTION_TEMPLATES[int(rng.randint(len(self.INSTRUCTION_TEMPLATES)))].format(name)
                for rng, name in zip(rngs, names)
            ]
            self._set_instructions(env_idx, instructions, names)

    # -------------------------------------------------------------- helpers
    def _rng_uniform(self, rngs, low, high, size) -> torch.Tensor:
        """``(len(rngs), *size)`` float tensor, uniform in [low, high), one RNG per env."""
        vals = np.stack([r.uniform(low, high, size) for r in rngs])
        return torch.as_tensor(vals, dtype=torch.float32, device=self.device)

    def _get_obs_extra(self, info: dict):
        return dict(tcp_pose=self.agent.tcp.pose.raw_pose)
