from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from maniskill_tasks.attributes import COLOR_RGB, SEEN_COLORS, sample_colors
from maniskill_tasks.base import TABLE_TOP_Z, SGRTaskEnv, set_actor_color

# unit directions of the four targets around the block, in the layout's frame
TARGET_DIRECTIONS = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))


@dataclass(frozen=True)
class SlideBlockConfig:
    block_half_size: float = 0.025
    """half side of the block (m)"""
    target_half_size: float = 0.045
    """half side of each square target (m)"""
    target_distance: float = 0.15
    """distance from the block's start to each target centre (m)"""
    block_x: tuple[float, float] = (-0.12, -0.02)
    """range of the block's start x (m)"""
    block_y: tuple[float, float] = (-0.06, 0.06)
    """range of the block's start y (m)"""
    layout_yaw: float = np.pi / 12
    """the target layout is rotated about the block by a yaw uniform in +-this (rad)"""
    static_speed: float = 0.02
    """the block rests when its linear speed is below this (m/s)"""


ENV_ID = "SlideBlockToColorTarget-v1"


@register_env(ENV_ID, max_episode_steps=300)
class SlideBlockToColorTargetEnv(SGRTaskEnv):
    """**Task Description:**
    Slide the block to the language-instructed coloured square target ("slide the block
    to the blue target"). Four flat square targets of distinct colours lie symmetrically
    around the block (in front, behind, left and right of it).

    **Randomizations:**
    - the block starts at x in [-0.12, -0.02], y in [-0.06, 0.06], yaw 0
    - the four targets sit 0.15 m from the block's start, the layout rotated by a yaw in
      [-15, 15] degrees; which of the four is the target is random
    - target colours: seen split, all from the 10 seen colours; unseen split, the target
      from the 10 unseen colours and the distractors from all 20; all, from the 20. The
      block takes a seen colour that no target has

    **Success Conditions:**
    - the block's centre lies inside the target square (|dx|, |dy| < 0.045 m in the
      target's frame) and the block rests (speed < 0.02 m/s)
    """

    INSTRUCTION_TEMPLATES = (
        "slide the block to the {} target",
        "push the block onto the {} square",
        "move the block to the {} target",
    )
    MAX_DECISIONS = 5
    # block, the four targets 0.15 m around it and the pushing poses; the flat targets lie on the
    # table, so the table top stays in the box
    WORKSPACE_BOUNDS = (-0.36, -0.30, TABLE_TOP_Z - 0.005, 0.20, 0.30, 0.25)
    RELATIONAL = True  # the block goes where the named target is
    cfg = SlideBlockConfig()

    def _load_objects(self, options: dict):
        c = self.cfg
        self.block = actors.build_cube(
            self.scene,
            half_size=c.block_half_size,
            color=[0.5, 0.5, 0.5, 1],
            name="block",
            initial_pose=Pose.create_from_pq([0, 0, c.block_half_size]).sp,
        )
        self.targets = [
            actors.build_box(
                self.scene,
                half_sizes=[c.target_half_size, c.target_half_size, 0.001],
                color=[0.5, 0.5, 0.5, 1],
                name=f"target_{i}",
                body_type="kinematic",
                add_collision=False,
                initial_pose=Pose.create_from_pq([0.1 * i, 0, 0.001]).sp,
            )
            for i in range(len(TARGET_DIRECTIONS))
        ]
        self.target_index = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)

    def _initialize_objects(self, env_idx, rngs):
        c = self.cfg
        b = len(env_idx)
        start, yaw, slot, names = [], [], [], []
        for rng in rngs:
            start.append([rng.uniform(*c.block_x), rng.uniform(*c.block_y)])
            yaw.append(rng.uniform(-c.layout_yaw, c.layout_yaw))
            slot.append(rng.randint(len(TARGET_DIRECTIONS)))
            names.append(sample_colors(rng, len(TARGET_DIRECTIONS), self.split))
        start = torch.as_tensor(start, dtype=torch.float32)
        yaw = torch.as_tensor(yaw, dtype=torch.float32)
        p = torch.zeros(b, 3)
        p[:, :2] = start
        p[:, 2] = c.block_half_size
        self.block.set_pose(Pose.create_from_pq(p))
        block_colors = []
        for n in names:
            free = [k for k in SEEN_COLORS if k not in n]
            block_colors.append(COLOR_RGB[free[0]])
        set_actor_color(self.block, env_idx, block_colors)
        q = torch.stack([torch.cos(yaw / 2), 0 * yaw, 0 * yaw, torch.sin(yaw / 2)], 1)
        for j, target in enumerate(self.targets):
            ang = yaw + float(np.arctan2(TARGET_DIRECTIONS[j][1], TARGET_DIRECTIONS[j][0]))
            tp = torch.zeros(b, 3)
            tp[:, 0] = start[:, 0] + c.target_distance * torch.cos(ang)
            tp[:, 1] = start[:, 1] + c.target_distance * torch.sin(ang)
            tp[:, 2] = 0.001
            target.set_pose(Pose.create_from_pq(tp, q))
            # slot[k] is the target's position; colour 0 (the instructed one) goes there
            order = [(j - s) % len(TARGET_DIRECTIONS) for s in slot]
            set_actor_color(target, env_idx, [COLOR_RGB[n[o]] for n, o in zip(names, order)])
        self.target_index[env_idx] = torch.as_tensor(slot, device=self.device)
        return [n[0] for n in names]

    def target_pose(self) -> Pose:
        """The instructed target's pose per env, batch ``B``."""
        raw = torch.stack([t.pose.raw_pose for t in self.targets], 1)
        return Pose.create(raw[torch.arange(self.num_envs), self.target_index])

    def instructed_position(self) -> torch.Tensor:
        return self.target_pose().p

    def evaluate(self):
        tp = self.target_pose()
        rel = self.block.pose.p - tp.p
        rot = tp.to_transformation_matrix()[:, :3, :3]
        local = (rel[:, None] @ rot)[:, 0]  # into the target's frame
        inside = (local[:, :2].abs() < self.cfg.target_half_size).all(1)
        resting = torch.linalg.norm(self.block.linear_velocity, dim=1) < self.cfg.static_speed
        dist = torch.linalg.norm(rel[:, :2], dim=1)
        return dict(success=inside & resting, block_inside=inside, block_to_target=dist)

    def compute_dense_reward(self, obs, action, info):
        tcp_to_block = torch.linalg.norm(self.agent.tcp.pose.p - self.block.pose.p, dim=1)
        return (
            (1 - torch.tanh(5 * tcp_to_block))
            + 2 * (1 - torch.tanh(5 * info["block_to_target"]))
            + 2 * info["success"].float()
        )

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info) / 5
