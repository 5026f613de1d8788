from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from maniskill_tasks.attributes import COLOR_RGB, sample_colors
from maniskill_tasks.base import SGRTaskEnv, set_actor_color
from maniskill_tasks.placement import sample_separated


@dataclass(frozen=True)
class ReachTargetConfig:
    radius: float = 0.04
    """ball radius (m); enlarged from RLBench's so the balls are distinct in 128x128 RGB-D"""
    spawn_low: tuple[float, float, float] = (-0.25, -0.25, 0.08)
    """lower corner of the region of ball centres (m)"""
    spawn_high: tuple[float, float, float] = (0.15, 0.25, 0.4)
    """upper corner of the region of ball centres (m)"""
    min_separation: float = 0.14
    """minimum distance between ball centres (m)"""
    num_balls: int = 3


ENV_ID = "ReachTarget-v1"


@register_env(ENV_ID, max_episode_steps=200)
class ReachTargetEnv(SGRTaskEnv):
    """**Task Description:**
    Reach the language-instructed coloured ball ("reach the red ball"). Three balls of
    distinct colours float over the table; only their colours tell them apart.

    **Randomizations:**
    - the three colours: seen split, all from the 10 seen colours; unseen split, the
      target from the 10 unseen colours and the distractors from all 20; all, from the 20
    - ball centres uniform in x in [-0.25, 0.15], y in [-0.25, 0.25], z in [0.08, 0.4],
      at least 0.14 m apart

    **Success Conditions:**
    - the TCP is within the ball radius (0.04 m) of the target ball's centre
    """

    INSTRUCTION_TEMPLATES = ("reach the {} ball", "touch the {} ball", "move the gripper to the {} sphere")
    MAX_DECISIONS = 3
    # the balls' region plus their radius and a margin; the table (z = 0) is cut
    WORKSPACE_BOUNDS = (-0.32, -0.32, 0.005, 0.22, 0.32, 0.48)
    cfg = ReachTargetConfig()

    def _load_objects(self, options: dict):
        c = self.cfg
        self.balls = [
            actors.build_sphere(
                self.scene,
                radius=c.radius,
                color=[0.5, 0.5, 0.5, 1],
                name=f"ball_{i}",
                body_type="kinematic",
                add_collision=False,
                initial_pose=Pose.create_from_pq([0, 0, 0.2 + 0.1 * i]).sp,
            )
            for i in range(c.num_balls)
        ]

    def _initialize_objects(self, env_idx, rngs):
        c = self.cfg
        names, centres = [], []
        for rng in rngs:
            names.append(sample_colors(rng, c.num_balls, self.split))
            centres.append(sample_separated(rng, c.num_balls, c.spawn_low, c.spawn_high, c.min_separation))
        centres = torch.as_tensor(np.stack(centres), dtype=torch.float32)  # (b, 3, 3); ball 0 is the target
        for j, ball in enumerate(self.balls):
            ball.set_pose(Pose.create_from_pq(centres[:, j]))
            set_actor_color(ball, env_idx, [COLOR_RGB[n[j]] for n in names])
        return [n[0] for n in names]

    @property
    def target(self):
        """The target ball (ball 0 in every env; the colours say which it is)."""
        return self.balls[0]

    def instructed_position(self) -> torch.Tensor:
        return self.target.pose.p

    def distractor_positions(self) -> torch.Tensor:
        return torch.stack([b.pose.p for b in self.balls[1:]], 1)  # (B, 2, 3)

    def evaluate(self):
        dist = torch.linalg.norm(self.agent.tcp.pose.p - self.target.pose.p, dim=1)
        return dict(success=dist <= self.cfg.radius, tcp_to_target=dist)

    def compute_dense_reward(self, obs, action, info):
        return 1 - torch.tanh(5 * info["tcp_to_target"]) + info["success"].float()

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info) / 2
