from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import torch
import trimesh
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose

from maniskill_tasks import assets
from maniskill_tasks.attributes import COLOR_RGB, SEEN_COLORS, SEEN_SHAPES, SHAPES, split_names
from maniskill_tasks.base import SGRTaskEnv, set_actor_color
from maniskill_tasks.placement import sample_separated_xy


@dataclass(frozen=True)
class ReachShapeConfig:
    size: float = 0.06
    """footprint of each shape (m): cube side, cylinder and star diameter"""
    height: float = 0.04
    """height of each shape (m)"""
    spawn_x: tuple[float, float] = (-0.22, 0.12)
    """range of shape centres along x (m)"""
    spawn_y: tuple[float, float] = (-0.22, 0.22)
    """range of shape centres along y (m)"""
    min_separation: float = 0.11
    """minimum distance between shape centres (m)"""
    success_dist: float = 0.02
    """success when the TCP is within this distance of the target's surface (m)"""
    hover: float = 0.01
    """how far above the target's top face the solution hovers (m)"""


def shape_mesh(name: str, size: float, height: float) -> trimesh.Trimesh:
    """The mesh of one of ``SHAPES``, centred at its centroid, base at ``z = -height/2``."""
    if name == "cube":
        return trimesh.creation.box([size, size, height])
    if name == "cylinder":
        return trimesh.creation.cylinder(radius=size / 2, height=height, sections=32)
    if name == "triangular prism":
        return assets.extrude(*assets.triangle_outline(size * 1.15), height)
    if name == "star":
        return assets.extrude(*assets.star_outline(size * 0.6, size * 0.26), height)
    if name == "moon":
        return assets.extrude(*assets.moon_outline(size * 0.55, size * 0.45, size * 0.3), height)
    raise ValueError(f"shape {name!r}: choose one of {SHAPES}")


SHAPE_TEMPLATES = ("reach the {}", "touch the {}", "move the gripper to the {}")


ENV_ID = "ReachShape-v1"


@register_env(ENV_ID, max_episode_steps=200)
class ReachShapeEnv(SGRTaskEnv):
    """**Task Description:**
    Reach the language-instructed shape. Five shapes (cube, cylinder, triangular prism,
    star, moon) stand on the table; one is the target ("reach the star").

    **Randomizations:**
    - the target shape is drawn from the split's shapes (seen: cube, cylinder,
      triangular prism; unseen: star, moon; all: the five)
    - every shape's centre is drawn in x in [-0.22, 0.12], y in [-0.22, 0.22] with at
      least 0.11 m between centres, and its yaw in [0, 2 pi)
    - each shape gets a distinct colour drawn from the 10 seen colours

    **Success Conditions:**
    - the TCP is within 0.02 m of the target shape's surface (touching or hovering)
    """

    INSTRUCTION_TEMPLATES = SHAPE_TEMPLATES
    MAX_DECISIONS = 3
    # the shapes' region plus their footprint, 0.2 m of air above them; the table (z = 0) is cut
    WORKSPACE_BOUNDS = (-0.30, -0.30, 0.005, 0.20, 0.30, 0.25)
    cfg = ReachShapeConfig()

    def _load_objects(self, options: dict):
        c = self.cfg
        self.shapes = []
        surface = []
        for name in SHAPES:
            mesh = shape_mesh(name, c.size, c.height)
            path = assets.mesh_file(f"shape-{name.replace(' ', '_')}", mesh)
            builder = self.scene.create_actor_builder()
            builder.add_visual_from_file(path, material=sapien.render.RenderMaterial(base_color=[0.5, 0.5, 0.5, 1]))
            builder.add_convex_collision_from_file(path)
            builder.initial_pose = sapien.Pose(p=[0, 0, c.height / 2])
            self.shapes.append(builder.build_kinematic(name=name.replace(" ", "_")))
            surface.append(assets.surface_points(mesh, 192)[:192])
        self._surface = torch.as_tensor(np.stack(surface), device=self.device)  # (5, S, 3) local frame
        # a point on each shape's top face near its centroid (local frame): where to hover
        tops = []
        for pts in surface:
            top = pts[np.abs(pts[:, 2] - c.height / 2) < 1e-4]
            tops.append(top[np.argmin(np.linalg.norm(top[:, :2], axis=1))])
        self._top_point = torch.as_tensor(np.stack(tops), device=self.device)  # (5, 3)
        self.target_index = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)

    def _initialize_objects(self, env_idx, rngs):
        c = self.cfg
        b = len(env_idx)
        targets = split_names(SHAPES, SEEN_SHAPES, self.split)
        names, xy, yaw, colors = [], [], [], []
        for rng in rngs:
            names.append(targets[rng.randint(len(targets))])
            xy.append(sample_separated_xy(rng, len(SHAPES), c.spawn_x, c.spawn_y, c.min_separation))
            yaw.append(rng.uniform(0, 2 * np.pi, len(SHAPES)))
            colors.append(rng.choice(len(SEEN_COLORS), len(SHAPES), replace=False))
        xy = torch.as_tensor(np.stack(xy), dtype=torch.float32)
        yaw = torch.as_tensor(np.stack(yaw), dtype=torch.float32)
        for j, actor in enumerate(self.shapes):
            p = torch.zeros(b, 3)
            p[:, :2] = xy[:, j]
            p[:, 2] = c.height / 2
            q = torch.stack([torch.cos(yaw[:, j] / 2), 0 * yaw[:, j], 0 * yaw[:, j], torch.sin(yaw[:, j] / 2)], 1)
            actor.set_pose(Pose.create_from_pq(p, q))
            set_actor_color(actor, env_idx, [COLOR_RGB[SEEN_COLORS[k[j]]] for k in colors])
        self.target_index[env_idx] = torch.as_tensor([SHAPES.index(n) for n in names], device=self.device)
        return names

    # ---------------------------------------------------------------- queries
    def _target_pose(self) -> Pose:
        raw = torch.stack([s.pose.raw_pose for s in self.shapes], 1)  # (B, 5, 7)
        return Pose.create(raw[torch.arange(self.num_envs), self.target_index])

    def instructed_position(self) -> torch.Tensor:
        return self._target_pose().p

    def target_surface_points(self) -> torch.Tensor:
        """``(B, S, 3)`` world points on the target shape's surface."""
        pose = self._target_pose()
        local = self._surface[self.target_index]  # (B, S, 3)
        return _transform(pose, local)

    def _hover_points(self) -> torch.Tensor:
        """``(B, 5, 3)`` the point ``cfg.hover`` above each shape's top face."""
        p = torch.stack(
            [
                _transform(s.pose, self._top_point[j].expand(self.num_envs, 1, 3))[:, 0]
                for j, s in enumerate(self.shapes)
            ],
            1,
        )
        p[..., 2] += self.cfg.hover
        return p

    def target_hover_point(self) -> torch.Tensor:
        """``(B, 3)`` a point ``cfg.hover`` above the target's top face."""
        return self._hover_points()[torch.arange(self.num_envs, device=self.device), self.target_index]

    def distractor_positions(self) -> torch.Tensor:
        """The point ``cfg.hover`` above each other shape's top face (as :meth:`target_hover_point`)."""
        keep = torch.arange(len(self.shapes), device=self.device)[None] != self.target_index[:, None]
        return self._hover_points()[keep].view(self.num_envs, len(self.shapes) - 1, 3)

    def evaluate(self):
        tcp = self.agent.tcp.pose.p
        dist = torch.linalg.norm(self.target_surface_points() - tcp[:, None], dim=-1).min(1).values
        return dict(success=dist <= self.cfg.success_dist, tcp_to_target=dist)

    def compute_dense_reward(self, obs, action, info):
        return 1 - torch.tanh(5 * info["tcp_to_target"]) + info["success"].float()

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info) / 2


def _transform(pose: Pose, local: torch.Tensor) -> torch.Tensor:
    """Points ``(B, S, 3)`` in the frame ``pose`` (batch B) -> world ``(B, S, 3)``."""
    rot = pose.to_transformation_matrix()[:, :3, :3]
    return local @ rot.transpose(1, 2) + pose.p[:, None]
