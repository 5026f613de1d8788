from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import torch
import trimesh
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from maniskill_tasks.base import TABLE_TOP_Z, SGRTaskEnv
from maniskill_tasks.household import props


@dataclass(frozen=True)
class TakeUmbrellaConfig:
    canopy_profile: tuple[tuple[float, float], ...] = (
        (0.02, 0.0),
        (0.024, 0.04),
        (0.027, 0.10),
        (0.026, 0.15),
        (0.016, 0.19),
        (0.007, 0.205),
    )
    """(radius, z) outline of the furled canopy, bottom (the flat ferrule) to top (m); convex"""
    shaft_radius: float = 0.006
    """radius of the bare shaft between canopy and handle (m)"""
    handle_radius: float = 0.014
    """radius of the straight handle (m); the gripper closes across it"""
    handle_z: tuple[float, float] = (0.235, 0.325)
    """bottom and top of the handle above the umbrella's bottom (m)"""
    umbrella_density: float = 600.0
    """density of every umbrella part (kg/m^3); 0.25 kg in all"""
    stand_inner_radius: float = 0.045
    """inner radius of the stand's tube (m)"""
    stand_wall: float = 0.008
    """wall thickness of the tube (m)"""
    stand_height: float = 0.15
    """height of the stand's rim above the table (m)"""
    stand_floor: float = 0.01
    """thickness of the stand's floor, on which the umbrella stands (m)"""
    spawn_x: tuple[float, float] = (-0.2, 0.03)
    """range of the stand's centre x (m)"""
    spawn_abs_y: tuple[float, float] = (0.13, 0.25)
    """range of the stand's centre |y| (m), on either side: the arm's rest pose holds the
    hand 0.17-0.34 m above x in [-0.1, 0.11], |y| < 0.1, where the umbrella would be struck"""
    success_margin: float = 0.03
    """success when the umbrella's bottom is this far above the rim (m)"""


ENV_ID = "TakeUmbrellaOutOfStand-v1"


@register_env(ENV_ID, max_episode_steps=300)
class TakeUmbrellaOutOfStandEnv(SGRTaskEnv):
    """**Task Description:**
    Grasp the umbrella by its handle, lift it up and out of the umbrella stand. The furled
    umbrella (navy canopy, grey shaft, brown handle on top; 0.325 m long) stands upright
    on the floor of a teal tube 0.15 m tall; its straight 0.09 m handle spans 0.095 to
    0.185 m above the rim.

    **Randomizations:**
    - the stand's centre is uniform in x in [-0.2, 0.03], |y| in [0.13, 0.25] on a random
      side (clear of the hand's rest pose)
    - the umbrella stands in the middle of the stand, its yaw uniform in [0, 2 pi)

    **Success Conditions:**
    - the umbrella's bottom is at least 0.03 m above the stand's rim (z >= 0.18)
    """

    INSTRUCTION_TEMPLATES = (
        "take the {} out of the stand",
        "lift the {} out of the umbrella stand",
        "pull the {} out of its stand",
    )
    MAX_DECISIONS = 6
    WORKSPACE_BOUNDS = (-0.32, -0.37, TABLE_TOP_Z + 0.005, 0.15, 0.37, 0.66)
    """The crop fitted to this task's keyframes (:mod:`maniskill_tasks.household`)."""
    cfg = TakeUmbrellaConfig()

    def _load_objects(self, options: dict):
        c = self.cfg
        # ---- the umbrella; local origin at the centre of its bottom
        b = self.scene.create_actor_builder()
        canopy = props.revolved(c.canopy_profile)
        props.add_mesh(b, "umbrella-canopy", canopy, (0.12, 0.15, 0.45), collision="convex", density=c.umbrella_density)
        top = c.canopy_profile[-1][1]
        strap = trimesh.creation.cylinder(radius=0.0262, height=0.012, sections=32)
        props.add_mesh(b, "umbrella-strap", strap, (0.82, 0.75, 0.2), pos=(0, 0, 0.12))
        props.add_z_cylinder(
            b,
            c.shaft_radius,
            (c.handle_z[0] - top + 0.005) / 2,
            (0, 0, (c.handle_z[0] + top - 0.005) / 2),
            (0.6, 0.6, 0.62),
            density=c.umbrella_density,
        )
        props.add_z_cylinder(
            b,
            c.handle_radius,
            (c.handle_z[1] - c.handle_z[0]) / 2,
            (0, 0, sum(c.handle_z) / 2),
            (0.55, 0.3, 0.12),
            density=c.umbrella_density,
            material=props.grip_material(),
        )
        props.add_z_cylinder(
            b,
            c.handle_radius * 1.05,
            0.003,
            (0, 0, c.handle_z[1] + 0.002),
            (0.3, 0.16, 0.06),
            collision=False,
        )
        b.initial_pose = sapien.Pose(p=[0, 0, c.stand_floor])
        self.umbrella = b.build(name="umbrella")

        # ---- the stand: a floor disc and a tube wall (boxes for collision, a mesh to see)
        outer = c.stand_inner_radius + c.stand_wall
        b = self.scene.create_actor_builder()
        props.add_z_cylinder(b, outer, c.stand_floor / 2, (0, 0, c.stand_floor / 2), (0.1, 0.25, 0.28))
        wall = trimesh.creation.annulus(
            r_min=c.stand_inner_radius, r_max=outer, height=c.stand_height - c.stand_floor, sections=48
        )
        props.add_mesh(b, "umbrella-stand", wall, (0.15, 0.45, 0.5), pos=(0, 0, (c.stand_height + c.stand_floor) / 2))
        props.ring_segments(b, c.stand_inner_radius, outer, c.stand_floor, c.stand_height, 16)
        b.initial_pose = sapien.Pose(p=[0, 0, 0])
        self.stand = b.build_kinematic(name="umbrella_stand")

    def _initialize_objects(self, env_idx, rngs):
        c = self.cfg
        xy = torch.as_tensor(
            np.array([[r.uniform(*c.spawn_x), r.choice([-1, 1]) * r.uniform(*c.spawn_abs_y)] for r in rngs]),
            dtype=torch.float32,
        )
        yaw = torch.as_tensor(np.array([r.uniform(0, 2 * np.pi) for r in rngs]), dtype=torch.float32)
        self.stand.set_pose(props.planar_pose(xy, 0.0, torch.zeros(len(env_idx))))
        props.place_at_rest(self.umbrella, props.planar_pose(xy, c.stand_floor, yaw))
        return ["umbrella"] * len(env_idx)

    # ---------------------------------------------------------------- queries
    def handle_pose(self) -> Pose:
        """``(B,)`` pose of the handle's top centre (the umbrella's orientation)."""
        top = torch.tensor([0.0, 0.0, self.cfg.handle_z[1]])
        return Pose.create_from_pq(props.to_world(self.umbrella.pose, top), self.umbrella.pose.q)

    def umbrella_bottom_height(self) -> torch.Tensor:
        """``(B,)`` z of the lowest point of the umbrella's bottom rim (m)."""
        r = self.cfg.canopy_profile[0][0]
        up = props.local_axis(self.umbrella.pose, 2)
        # the rim point lowest in the world: along the horizontal part of the tilt, downhill
        tilt = torch.sqrt(torch.clamp(1 - up[:, 2] ** 2, min=0.0))
        return self.umbrella.pose.p[:, 2] - r * tilt

    def evaluate(self):
        c = self.cfg
        height = self.umbrella_bottom_height() - c.stand_height
        grasped = self.agent.is_grasping(self.umbrella)
        return dict(success=height >= c.success_margin, is_grasped=grasped, bottom_above_rim=height)

    def compute_dense_reward(self, obs, action, info):
        tcp_to_handle = torch.linalg.norm(self.agent.tcp.pose.p - self.handle_pose().p, dim=1)
        lift = torch.clamp(info["bottom_above_rim"] + (self.cfg.stand_height - self.cfg.stand_floor), min=0.0)
        reward = 1 - torch.tanh(5 * tcp_to_handle) + info["is_grasped"].float() * (1 + 10 * lift)
        return torch.where(info["success"], torch.full_like(reward, 5.0), reward)

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info) / 5
