from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env

from maniskill_tasks.base import TABLE_TOP_Z, SGRTaskEnv
from maniskill_tasks.household import props
from maniskill_tasks.placement import sample_separated

BOOK_COLORS = ((0.75, 0.12, 0.1), (0.12, 0.25, 0.65), (0.15, 0.5, 0.2))
"""cover colours of the three books (red, blue, green)"""


@dataclass(frozen=True)
class BookshelfConfig:
    book_half_size: tuple[float, float, float] = (0.065, 0.03, 0.0125)
    """half length (local x), half width (y, the gripper closes across it) and half thickness of a book (m)"""
    book_density: float = 700.0
    """density of a book (kg/m^3); about 0.14 kg"""
    num_books: int = 3
    shelf_half_width: float = 0.13
    """half width of the bookshelf along its local y (m)"""
    shelf_half_depth: float = 0.07
    """half depth of the bookshelf along its local x; the open front faces -x (m)"""
    board: float = 0.012
    """thickness of the boards and panels (m)"""
    shelf_levels: tuple[float, float] = (0.11, 0.21)
    """heights of the top faces of the middle and the top shelf boards (m)"""
    shelf_height: float = 0.27
    """height of the side and back panels, which rise 0.06 m above the top shelf (m)"""
    shelf_x: tuple[float, float] = (-0.15, 0.0)
    """range of the bookshelf's centre x (m)"""
    shelf_abs_y: tuple[float, float] = (0.19, 0.23)
    """range of the bookshelf's centre |y| (m), on a random side; its front faces the
    middle of the table, clear of the hand's rest pose"""
    shelf_yaw: float = np.pi / 12
    """the bookshelf's yaw varies by +-this from facing the middle of the table (rad)"""
    book_x: tuple[float, float] = (-0.28, 0.05)
    """range of the books' centre x (m)"""
    book_y: tuple[float, float] = (-0.25, -0.03)
    """range of the books' centre y (m), measured toward the bookshelf's side: the books lie
    mostly on the other half of the table, so that the forearm, reaching for one, does not
    sweep over the bookshelf"""
    book_separation: float = 0.15
    """minimum distance between books' centres (m)"""
    book_shelf_separation: float = 0.23
    """minimum distance between a book's centre and the bookshelf's centre (m)"""
    success_height: float = 0.03
    """a book is on the top shelf when its centre is at most this above the shelf's top face (m)"""
    static_speed: float = 0.02
    """a book rests when its linear speed is below this (m/s)"""


ENV_ID = "PutBooksOnBookshelf-v1"


@register_env(ENV_ID, max_episode_steps=400)
class PutBooksOnBookshelfEnv(SGRTaskEnv):
    """**Task Description:**
    Pick up a book and put it on the top shelf of the bookshelf (RLBench variation 0: one
    book). Three books (red, blue, green covers; 0.13 x 0.06 x 0.025 m) lie flat on the
    table. The wooden bookshelf (0.26 m wide, 0.14 m deep) has a middle shelf at 0.11 m
    and its top shelf at 0.21 m, open above and in front, walled by the side and back
    panels that rise to 0.27 m.

    **Randomizations:**
    - the bookshelf's centre x in [-0.15, 0.0], |y| in [0.19, 0.23] on a random side,
      its front facing the middle of the table, its yaw perturbed by [-15, 15] degrees
    - the books' centres x in [-0.28, 0.05], y in [-0.25, -0.03] (sign flipped when the
      bookshelf stands at negative y, so that they lie on the other half), at least 0.15 m apart
      and 0.23 m from the bookshelf's centre; their yaws uniform in [0, pi)

    **Success Conditions:**
    - some book's centre lies over the top shelf (inside its walls and front edge, in the
      bookshelf's frame) at most 0.03 m above its top face (z in [0.21, 0.24])
    - the gripper has released that book and it rests (speed < 0.02 m/s)
    """

    INSTRUCTION_TEMPLATES = (
        "put a {} on the top shelf",
        "place a {} on the top shelf of the bookshelf",
        "put the {} on the bookshelf's top shelf",
    )
    MAX_DECISIONS = 10
    WORKSPACE_BOUNDS = (-0.40, -0.34, TABLE_TOP_Z + 0.005, 0.17, 0.34, 0.50)
    """The crop fitted to this task's keyframes (:mod:`maniskill_tasks.household`)."""
    cfg = BookshelfConfig()

    def _load_objects(self, options: dict):
        c = self.cfg
        hx, hy, hz = c.book_half_size
        self.books = []
        for k in range(c.num_books):
            b = self.scene.create_actor_builder()
            props.add_box(
                b,
                c.book_half_size,
                (0, 0, 0),
                BOOK_COLORS[k],
                density=c.book_density,
                material=props.grip_material(),
            )
            # page block showing on three edges, a title band on the cover
            props.add_box(b, (hx - 0.004, 0.0006, hz - 0.002), (0, hy, 0), (0.95, 0.93, 0.85), collision=False)
            for s in (-1, 1):
                props.add_box(b, (0.0006, hy - 0.004, hz - 0.002), (s * hx, 0, 0), (0.95, 0.93, 0.85), collision=False)
            props.add_box(b, (hx * 0.5, hy * 0.25, 0.0006), (0, -hy * 0.3, hz), (0.95, 0.85, 0.3), collision=False)
            b.initial_pose = sapien.Pose(p=[-0.2, -0.2 + 0.15 * k, hz])
            self.books.append(b.build(name=f"book_{k}"))

        # ---- the bookshelf (kinematic), open front toward local -x
        w, d, t = c.shelf_half_width, c.shelf_half_depth, c.board
        wood, dark = (0.62, 0.43, 0.25), (0.45, 0.3, 0.17)
        b = self.scene.create_actor_builder()
        props.add_box(b, (d, w, t / 2), (0, 0, t / 2), dark)  # bottom
        for level in c.shelf_levels:
            props.add_box(b, (d, w - t, t / 2), (0, 0, level - t / 2), wood)
        for s in (-1, 1):
            props.add_box(b, (d, t / 2, c.shelf_height / 2), (0, s * (w - t / 2), c.shelf_height / 2), dark)
        props.add_box(b, (t / 2, w - t, c.shelf_height / 2), (d - t / 2, 0, c.shelf_height / 2), wood)
        # a few books standing on the middle shelf (part of the furniture)
        y = -w + t + 0.012
        for thick, height, rgb in (
            (0.02, 0.075, (0.5, 0.2, 0.35)),
            (0.016, 0.085, (0.3, 0.3, 0.35)),
            (0.024, 0.07, (0.55, 0.5, 0.2)),
            (0.018, 0.08, (0.25, 0.4, 0.45)),
        ):
            y += thick / 2 + 0.002
            props.add_box(b, (0.045, thick / 2, height / 2), (0.01, y, c.shelf_levels[0] + height / 2), rgb)
            y += thick / 2
        b.initial_pose = sapien.Pose(p=[-0.1, 0.2, 0])
        self.shelf = b.build_kinematic(name="bookshelf")

    def _initialize_objects(self, env_idx, rngs):
        c = self.cfg
        shelf_xy, shelf_yaw, book_xy, book_yaw = [], [], [], []
        for rng in rngs:
            side = rng.choice([-1, 1])
            s = np.array([rng.uniform(*c.shelf_x), side * rng.uniform(*c.shelf_abs_y)])
            # local -x (the front) points at the middle of the table: toward -side * y
            shelf_yaw.append(side * np.pi / 2 + rng.uniform(-c.shelf_yaw, c.shelf_yaw))
            shelf_xy.append(s)
            while True:
                pts = sample_separated(
                    rng,
                    c.num_books,
                    (c.book_x[0], c.book_y[0]),
                    (c.book_x[1], c.book_y[1]),
                    c.book_separation,
                ) * [1, side]
                if (np.linalg.norm(pts - s, axis=1) >= c.book_shelf_separation).all():
                    break
            book_xy.append(pts)
            book_yaw.append(rng.uniform(0, np.pi, c.num_books))
        shelf_xy = torch.as_tensor(np.stack(shelf_xy), dtype=torch.float32)
        shelf_yaw = torch.as_tensor(np.array(shelf_yaw), dtype=torch.float32)
        book_xy = torch.as_tensor(np.stack(book_xy), dtype=torch.float32)
        book_yaw = torch.as_tensor(np.stack(book_yaw), dtype=torch.float32)
        self.shelf.set_pose(props.planar_pose(shelf_xy, 0.0, shelf_yaw))
        for k, book in enumerate(self.books):
            props.place_at_rest(book, props.planar_pose(book_xy[:, k], c.book_half_size[2], book_yaw[:, k]))
        return ["book"] * len(env_idx)

    # ---------------------------------------------------------------- queries
    def top_shelf_centre(self) -> torch.Tensor:
        """``(B, 3)`` world point at the middle of the top shelf's top face, between its walls."""
        c = self.cfg
        local = torch.tensor([-c.board / 2, 0.0, c.shelf_levels[1]])
        return props.to_world(self.shelf.pose, local)

    def _book_on_top_shelf(self, book) -> torch.Tensor:
        c = self.cfg
        local = props.to_local(self.shelf.pose, book.pose.p)
        inside = (local[:, 0] >= -c.shelf_half_depth) & (local[:, 0] <= c.shelf_half_depth - c.board)
        inside &= local[:, 1].abs() <= c.shelf_half_width - c.board
        height = local[:, 2] - c.shelf_levels[1]
        return inside & (height >= 0) & (height <= c.success_height)

    def evaluate(self):
        c = self.cfg
        target = self.top_shelf_centre()
        placed = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        on_shelf = torch.zeros_like(placed)
        grasped_any = torch.zeros_like(placed)
        dist = torch.full((self.num_envs,), np.inf, device=self.device)
        for book in self.books:
            on = self._book_on_top_shelf(book)
            grasped = self.agent.is_grasping(book)
            resting = torch.linalg.norm(book.linear_velocity, dim=1) < c.static_speed
            placed |= on & ~grasped & resting
            on_shelf |= on
            grasped_any |= grasped
            dist = torch.minimum(dist, torch.linalg.norm(book.pose.p - target, dim=1))
        return dict(success=placed, book_on_shelf=on_shelf, is_grasped=grasped_any, book_to_shelf=dist)

    def compute_dense_reward(self, obs, action, info):
        tcp = self.agent.tcp.pose.p
        tcp_to_book = torch.stack([torch.linalg.norm(tcp - b.pose.p, dim=1) for b in self.books], 1).min(1).values
        grasped = info["is_grasped"].float()
        reward = 1 - torch.tanh(5 * tcp_to_book) + grasped
        reward = reward + torch.maximum(grasped, info["book_on_shelf"].float()) * (
            1 - torch.tanh(5 * info["book_to_shelf"])
        )
        reward = reward + info["book_on_shelf"].float() * (1 - grasped)
        return torch.where(info["success"], torch.full_like(reward, 5.0), reward)

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info) / 5
