from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from maniskill_tasks.base import TABLE_TOP_Z, SGRTaskEnv
from maniskill_tasks.household import props
from maniskill_tasks.placement import sample_separated_xy


@dataclass(frozen=True)
class PhoneOnBaseConfig:
    phone_half_size: tuple[float, float, float] = (0.07, 0.025, 0.0125)
    """half length (local x), half width (y, the gripper closes across it) and half thickness of the handset (m)"""
    phone_density: float = 1000.0
    """handset density (kg/m^3); 0.175 kg"""
    base_half_size: tuple[float, float, float] = (0.095, 0.045, 0.01)
    """half sizes of the base's slab (m); its top, the cradle floor, is at z = 0.02"""
    stop_half_size: tuple[float, float, float] = (0.008, 0.04, 0.0075)
    """half sizes of the two end stops that bound the cradle along the base's x (m)"""
    cradle_clearance: float = 0.0075
    """gap between each end of the handset and its stop when it is centred (m)"""
    spawn_x: tuple[float, float] = (-0.25, 0.12)
    """range of the handset's and the base's centre x (m)"""
    spawn_y: tuple[float, float] = (-0.24, 0.24)
    """range of their centre y (m)"""
    min_separation: float = 0.22
    """minimum distance between the handset's and the base's centres (m)"""
    yaw_range: float = np.pi / 3
    """handset and base yaws are uniform in +-this (rad)"""
    success_xy: tuple[float, float] = (0.015, 0.02)
    """handset centre within this of the cradle centre along the base's x and y (m)"""
    success_height: float = 0.01
    """handset bottom within this of the cradle floor (m)"""
    success_yaw: float = 0.2
    """handset long axis within this of the base's (either way round, rad)"""
    static_speed: float = 0.02
    """the handset rests when its linear speed is below this (m/s)"""


ENV_ID = "PhoneOnBase-v1"


@register_env(ENV_ID, max_episode_steps=400)
class PhoneOnBaseEnv(SGRTaskEnv):
    """**Task Description:**
    Grasp the phone (a cordless handset lying flat on the table) and put it on its base:
    a slab whose top is a cradle bounded by two end stops. The handset is black with a
    light-blue screen; the base is light grey with dark stops.

    **Randomizations:**
    - the handset's and the base's centres are uniform in x in [-0.25, 0.12],
      y in [-0.24, 0.24], at least 0.22 m apart
    - their yaws are uniform in [-60, 60] degrees, independently

    **Success Conditions:**
    - the handset's centre lies within 0.015 m (along the base) and 0.02 m (across) of the
      cradle centre, its bottom within 0.01 m of the cradle floor (z = 0.02), its long
      axis within 0.2 rad of the base's
    - the gripper has released it and it rests (speed < 0.02 m/s)
    """

    INSTRUCTION_TEMPLATES = (
        "put the {} on the base",
        "place the {} onto its base",
        "put the {} back on its charger",
    )
    MAX_DECISIONS = 10
    WORKSPACE_BOUNDS = (-0.37, -0.36, TABLE_TOP_Z + 0.005, 0.24, 0.36, 0.27)
    """The crop fitted to this task's keyframes (:mod:`maniskill_tasks.household`)."""
    cfg = PhoneOnBaseConfig()

    def _load_objects(self, options: dict):
        c = self.cfg
        hx, hy, hz = c.phone_half_size
        b = self.scene.create_actor_builder()
        props.add_box(
            b,
            c.phone_half_size,
            (0, 0, 0),
            (0.1, 0.1, 0.12),
            density=c.phone_density,
            material=props.grip_material(),
        )
        props.add_box(b, (hx * 0.6, hy * 0.72, 0.0006), (-hx * 0.1, 0, hz), (0.55, 0.78, 0.97), collision=False)
        props.add_box(b, (0.004, hy * 0.4, 0.0006), (hx * 0.82, 0, hz), (0.55, 0.55, 0.58), collision=False)
        props.add_box(b, (0.004, hy * 0.5, 0.0006), (-hx * 0.82, 0, hz), (0.85, 0.2, 0.2), collision=False)
        b.initial_pose = sapien.Pose(p=[-0.1, 0.1, hz])
        self.phone = b.build(name="phone")

        bx, by, bz = c.base_half_size
        sx, sy, sz = c.stop_half_size
        b = self.scene.create_actor_builder()
        props.add_box(b, c.base_half_size, (0, 0, bz), (0.86, 0.86, 0.83))
        stop_x = hx + c.cradle_clearance + sx
        for s in (-1, 1):
            props.add_box(b, c.stop_half_size, (s * stop_x, 0, 2 * bz + sz), (0.25, 0.27, 0.32))
        props.add_box(b, (hx * 0.9, hy * 0.9, 0.0006), (0, 0, 2 * bz), (0.62, 0.64, 0.66), collision=False)
        props.add_box(b, (0.003, 0.006, 0.0008), (stop_x, by * 0.55, 2 * (bz + sz)), (0.1, 0.9, 0.2), collision=False)
        b.initial_pose = sapien.Pose(p=[0.05, -0.1, 0])
        self.base = b.build_kinematic(name="phone_base")

    def _initialize_objects(self, env_idx, rngs):
        c = self.cfg
        xy, yaw = [], []
        for rng in rngs:
            xy.append(sample_separated_xy(rng, 2, c.spawn_x, c.spawn_y, c.min_separation))
            yaw.append(rng.uniform(-c.yaw_range, c.yaw_range, 2))
        xy = torch.as_tensor(np.stack(xy), dtype=torch.float32)
        yaw = torch.as_tensor(np.stack(yaw), dtype=torch.float32)
        props.place_at_rest(self.phone, props.planar_pose(xy[:, 0], c.phone_half_size[2], yaw[:, 0]))
        self.base.set_pose(props.planar_pose(xy[:, 1], 0.0, yaw[:, 1]))
        return ["phone"] * len(env_idx)

    # ---------------------------------------------------------------- queries
    @property
    def cradle_height(self) -> float:
        """z of the cradle floor (m)."""
        return 2 * self.cfg.base_half_size[2]

    def cradle_pose(self) -> Pose:
        """``(B,)`` pose the handset has when it lies centred in the cradle."""
        p = self.base.pose.p.clone()
        p[:, 2] = self.cradle_height + self.cfg.phone_half_size[2]
        return Pose.create_from_pq(p, self.base.pose.q)

    def evaluate(self):
        c = self.cfg
        local = props.to_local(self.base.pose, self.phone.pose.p)
        in_xy = (local[:, 0].abs() <= c.success_xy[0]) & (local[:, 1].abs() <= c.success_xy[1])
        bottom = local[:, 2] - c.phone_half_size[2] - self.cradle_height
        on_floor = bottom.abs() <= c.success_height
        dyaw = props.wrap_pi(2 * (props.yaw_of(self.phone.pose) - props.yaw_of(self.base.pose))).abs() / 2
        aligned = dyaw <= c.success_yaw
        grasped = self.agent.is_grasping(self.phone)
        resting = torch.linalg.norm(self.phone.linear_velocity, dim=1) < c.static_speed
        on_base = in_xy & on_floor & aligned
        dist = torch.linalg.norm(self.phone.pose.p - self.cradle_pose().p, dim=1)
        return dict(success=on_base & ~grasped & resting, on_base=on_base, is_grasped=grasped, phone_to_cradle=dist)

    def compute_dense_reward(self, obs, action, info):
        tcp_to_phone = torch.linalg.norm(self.agent.tcp.pose.p - self.phone.pose.p, dim=1)
        reward = 1 - torch.tanh(5 * tcp_to_phone)
        reward = (
            reward
            + info["is_grasped"].float()
            + (info["is_grasped"] | info["on_base"]).float() * (1 - torch.tanh(5 * info["phone_to_cradle"]))
        )
        reward = reward + info["on_base"].float() * (~info["is_grasped"]).float()
        return torch.where(info["success"], torch.full_like(reward, 5.0), reward)

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info) / 5
