from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import torch
import trimesh
from mani_skill.utils.registration import register_env

from maniskill_tasks.base import TABLE_TOP_Z, SGRTaskEnv
from maniskill_tasks.household import props


@dataclass(frozen=True)
class WaterPlantsConfig:
    body_radius: float = 0.045
    """radius of the can's cylindrical body (m)"""
    body_height: float = 0.10
    """height of the body (m)"""
    can_density: float = 300.0
    """density of the can's parts (kg/m^3): an empty plastic can of about 0.2 kg"""
    spout_elevation: float = np.deg2rad(35)
    """angle of the spout above horizontal when the can stands upright (rad)"""
    spout_base: tuple[float, float] = (0.04, 0.03)
    """(x, z) where the spout's axis leaves the body, in the can frame (m); the spout points along +x"""
    spout_length: float = 0.13
    """length of the spout up to its rose (m)"""
    spout_half_width: float = 0.007
    """half width of the spout (m)"""
    rose_half_length: float = 0.008
    """half length of the rose (sprinkler head) at the spout's end (m)"""
    handle_bar_half_size: tuple[float, float, float] = (0.035, 0.008, 0.007)
    """half sizes of the handle's top bar, along x (the spout's direction), y, z (m);
    the gripper closes across its y"""
    handle_height: float = 0.145
    """height of the bar's centre above the can's bottom (m)"""
    post_half_size: tuple[float, float] = (0.006, 0.008)
    """half sizes (x, y) of the two posts that carry the bar (m)"""
    pot_profile: tuple[tuple[float, float], ...] = ((0.04, 0.0), (0.055, 0.08), (0.062, 0.08), (0.062, 0.095))
    """(radius, z) outline of the flower pot, bottom to rim (m)"""
    can_x: tuple[float, float] = (-0.25, -0.1)
    """range of the can's start x (m)"""
    pot_x: tuple[float, float] = (-0.05, 0.12)
    """range of the pot's x (m)"""
    spawn_y: tuple[float, float] = (-0.2, 0.2)
    """range of the can's and the pot's y (m)"""
    min_separation: float = 0.2
    """minimum distance between the can's and the pot's centres (m)"""
    can_yaw: float = np.pi / 3
    """the can's yaw (its spout's heading) is uniform in +-this (rad)"""
    success_pour_angle: float = np.deg2rad(10)
    """success needs the spout's axis at least this far below horizontal (rad)"""
    success_radius: float = 0.05
    """success needs the spout's tip within this horizontal distance of the pot's axis (m)"""


ENV_ID = "WaterPlants-v1"


@register_env(ENV_ID, max_episode_steps=400)
class WaterPlantsEnv(SGRTaskEnv):
    """**Task Description:**
    Pick up the watering can by its handle and water the plant. The can is a green
    cylinder (0.09 m across, 0.1 m tall) with an orange bar handle on top and a spout
    rising at 35 degrees that ends in a yellow rose; the plant grows in a terracotta pot
    (0.095 m tall, rim radius 0.062 m). The foliage is visual only (no collision).

    **Randomizations:**
    - the can's centre x in [-0.25, -0.1], the pot's x in [-0.05, 0.12], both y in
      [-0.2, 0.2], at least 0.2 m apart
    - the can's yaw (the heading of its spout) uniform in [-60, 60] degrees

    **Success Conditions:**
    - the spout's tip is within 0.05 m (horizontally) of the pot's axis and above the
      pot's rim, and the spout points at least 10 degrees below horizontal, i.e. the can
      is tilted at least 45 degrees toward the spout
    """

    INSTRUCTION_TEMPLATES = (
        "water the {}",
        "pick up the watering can and water the {}",
        "pour water over the {}",
    )
    MAX_DECISIONS = 8
    WORKSPACE_BOUNDS = (-0.37, -0.37, TABLE_TOP_Z + 0.005, 0.24, 0.37, 0.50)
    """The crop fitted to this task's keyframes (:mod:`maniskill_tasks.household`)."""
    cfg = WaterPlantsConfig()

    def _load_objects(self, options: dict):
        c = self.cfg
        # ---- the watering can; origin at the centre of its bottom, spout along +x
        b = self.scene.create_actor_builder()
        green, handle_rgb = (0.16, 0.55, 0.3), (0.95, 0.55, 0.08)
        props.add_z_cylinder(
            b, c.body_radius, c.body_height / 2, (0, 0, c.body_height / 2), green, density=c.can_density
        )
        props.add_z_cylinder(
            b, c.body_radius * 0.8, 0.001, (0, 0, c.body_height + 0.001), (0.1, 0.35, 0.2), collision=False
        )
        d = self.spout_direction_local.numpy()
        pitch = sapien.Pose(q=[np.cos(-c.spout_elevation / 2), 0, np.sin(-c.spout_elevation / 2), 0]).q
        base = np.array([c.spout_base[0], 0.0, c.spout_base[1]])
        props.add_box(
            b,
            (c.spout_length / 2, c.spout_half_width, c.spout_half_width),
            base + d * c.spout_length / 2,
            (0.12, 0.45, 0.25),
            q=pitch,
            density=c.can_density,
        )
        rose = sapien.Pose(p=base + d * (c.spout_length + c.rose_half_length), q=pitch)
        b.add_cylinder_visual(
            pose=rose,
            radius=0.013,
            half_length=c.rose_half_length,
            material=props.render_material((0.95, 0.85, 0.15)),
        )
        bx, by, bz = c.handle_bar_half_size
        px, py = c.post_half_size
        props.add_box(
            b,
            c.handle_bar_half_size,
            (0, 0, c.handle_height),
            handle_rgb,
            density=c.can_density,
            material=props.grip_material(),
        )
        post_h = (c.handle_height - bz - c.body_height) / 2
        for s in (-1, 1):
            props.add_box(
                b,
                (px, py, post_h + bz / 2),
                (s * (bx - px), 0, c.body_height + post_h + bz / 2),
                handle_rgb,
                density=c.can_density,
            )
        b.initial_pose = sapien.Pose(p=[-0.2, 0.0, 0.0])
        self.can = b.build(name="watering_can")

        # ---- the potted plant (kinematic); the foliage has no collision
        b = self.scene.create_actor_builder()
        pot = props.revolved(c.pot_profile)
        props.add_mesh(b, "plant-pot", pot, (0.74, 0.36, 0.2), collision="convex")
        rim = self.pot_rim_height
        props.add_z_cylinder(
            b, c.pot_profile[1][0] - 0.003, 0.001, (0, 0, rim + 0.001), (0.3, 0.2, 0.1), collision=False
        )
        props.add_z_cylinder(b, 0.005, 0.03, (0, 0, rim + 0.03), (0.2, 0.5, 0.15), collision=False)
        leaf = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        leaf.apply_scale([0.035, 0.018, 0.008])
        for k in range(6):
            a = 2 * np.pi * k / 6
            m = leaf.copy()
            m.apply_transform(trimesh.transformations.rotation_matrix(0.35, [0, 1, 0]))
            m.apply_translation([0.028, 0, 0])
            m.apply_transform(trimesh.transformations.rotation_matrix(a, [0, 0, 1]))
            m.apply_translation([0, 0, rim + 0.045 + 0.012 * (k % 2)])
            props.add_mesh(b, f"plant-leaf{k}", m, (0.25, 0.65, 0.2) if k % 2 else (0.15, 0.5, 0.12))
        top = trimesh.creation.icosphere(subdivisions=2, radius=0.022)
        props.add_mesh(b, "plant-top", top, (0.3, 0.7, 0.25), pos=(0, 0, rim + 0.07))
        b.initial_pose = sapien.Pose(p=[0.05, 0.0, 0.0])
        self.plant = b.build_kinematic(name="plant")

    def _initialize_objects(self, env_idx, rngs):
        c = self.cfg
        can_xy, pot_xy, yaw = [], [], []
        for rng in rngs:
            while True:  # the can's and the pot's x ranges differ: draw both, keep them apart
                a = np.array([rng.uniform(*c.can_x), rng.uniform(*c.spawn_y)])
                p = np.array([rng.uniform(*c.pot_x), rng.uniform(*c.spawn_y)])
                if np.linalg.norm(a - p) >= c.min_separation:
                    break
            can_xy.append(a)
            pot_xy.append(p)
            yaw.append(rng.uniform(-c.can_yaw, c.can_yaw))
        can_xy = torch.as_tensor(np.stack(can_xy), dtype=torch.float32)
        pot_xy = torch.as_tensor(np.stack(pot_xy), dtype=torch.float32)
        yaw = torch.as_tensor(np.array(yaw), dtype=torch.float32)
        props.place_at_rest(self.can, props.planar_pose(can_xy, 0.0, yaw))
        self.plant.set_pose(props.planar_pose(pot_xy, 0.0, torch.zeros(len(env_idx))))
        return ["plant"] * len(env_idx)

    # ---------------------------------------------------------------- geometry
    @property
    def spout_direction_local(self) -> torch.Tensor:
        """``(3,)`` unit direction of the spout in the can frame."""
        e = self.cfg.spout_elevation
        return torch.tensor([np.cos(e), 0.0, np.sin(e)], dtype=torch.float32)

    @property
    def spout_tip_local(self) -> torch.Tensor:
        """``(3,)`` centre of the rose's outlet in the can frame."""
        c = self.cfg
        base = torch.tensor([c.spout_base[0], 0.0, c.spout_base[1]])
        return base + self.spout_direction_local * (c.spout_length + 2 * c.rose_half_length)

    @property
    def handle_local(self) -> torch.Tensor:
        """``(3,)`` centre of the handle bar in the can frame."""
        return torch.tensor([0.0, 0.0, self.cfg.handle_height])

    @property
    def pot_rim_height(self) -> float:
        return float(self.cfg.pot_profile[-1][1])

    def spout_tip(self) -> torch.Tensor:
        """``(B, 3)`` world position of the spout's tip."""
        return props.to_world(self.can.pose, self.spout_tip_local)

    def handle_position(self) -> torch.Tensor:
        """``(B, 3)`` world position of the handle bar's centre."""
        return props.to_world(self.can.pose, self.handle_local)

    def evaluate(self):
        c = self.cfg
        tip = self.spout_tip()
        rot = self.can.pose.to_transformation_matrix()[:, :3, :3]
        spout = rot @ self.spout_direction_local.to(rot.device)
        pour_angle = torch.asin(torch.clamp(-spout[:, 2], -1.0, 1.0))
        tip_dist = torch.linalg.norm(tip[:, :2] - self.plant.pose.p[:, :2], dim=1)
        over_pot = (tip_dist <= c.success_radius) & (tip[:, 2] >= self.pot_rim_height)
        pouring = pour_angle >= c.success_pour_angle
        return dict(
            success=over_pot & pouring,
            over_pot=over_pot,
            pour_angle=pour_angle,
            tip_to_pot=tip_dist,
            is_grasped=self.agent.is_grasping(self.can),
        )

    def compute_dense_reward(self, obs, action, info):
        tcp_to_handle = torch.linalg.norm(self.agent.tcp.pose.p - self.handle_position(), dim=1)
        grasped = info["is_grasped"].float()
        reward = 1 - torch.tanh(5 * tcp_to_handle) + grasped
        reward = reward + grasped * (1 - torch.tanh(5 * info["tip_to_pot"]))
        reward = reward + grasped * info["over_pot"].float() * torch.clamp(
            (info["pour_angle"] + self.cfg.spout_elevation) / (self.cfg.success_pour_angle + self.cfg.spout_elevation),
            0.0,
            1.0,
        )
        return torch.where(info["success"], torch.full_like(reward, 5.0), reward)

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info) / 5
