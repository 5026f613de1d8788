"""Procedural hinged articulations (microwave, door, fridge, toilet) and their shared task base.

Every object is one fixed-root articulation of two links built from boxes and cylinders: a
``body`` (the root, fixed to the table) and a ``door`` on a revolute joint (microwave door, door leaf,
fridge door, toilet seat). Both links are described in the object's frame: origin on the
table under the object's centre, ``-x`` the object's front (it faces the robot at yaw 0),
``z`` up. The door link's frame has its origin on the hinge axis and, at joint angle 0,
the object frame's orientation; a positive joint angle opens the door.

``HingedTaskEnv`` places the object with a seeded position and yaw, closes the door, and
scores the joint angle; a task module supplies the geometry (``_model``) and its numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import sapien.physx as physx
import torch
from mani_skill.utils.structs.pose import Pose

from maniskill_tasks.base import SGRTaskEnv

RGB = tuple[float, float, float]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Box:
    """One box of a link, in that link's frame."""

    center: Vec3
    """box centre (m)"""
    half_size: Vec3
    """half extents along the link's x, y, z (m)"""
    color: RGB
    """base colour, RGB in [0, 1]"""
    collision: bool = True
    """whether the box also gets a collision shape (False: visual only)"""


@dataclass(frozen=True)
class Cylinder:
    """One cylinder of a link, in that link's frame."""

    center: Vec3
    """cylinder centre (m)"""
    radius: float
    """radius (m)"""
    half_length: float
    """half of its length (m)"""
    axis: str
    """the link axis it lies along: ``"x"``, ``"y"`` or ``"z"``"""
    color: RGB
    """base colour, RGB in [0, 1]"""
    collision: bool = True
    """whether the cylinder also gets a collision shape (False: visual only)"""

    def __post_init__(self):
        if self.axis not in CYLINDER_AXES:
            raise ValueError(f"axis={self.axis!r}: choose one of {tuple(CYLINDER_AXES)}")

    @property
    def half_size(self) -> Vec3:
        """half extents of its bounding box along the link's x, y, z"""
        h = [self.radius] * 3
        h["xyz".index(self.axis)] = self.half_length
        return tuple(h)


CYLINDER_AXES = {
    "x": (1.0, 0.0, 0.0, 0.0),
    "y": (np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)),
    "z": (np.sqrt(0.5), 0.0, -np.sqrt(0.5), 0.0),
}
"""rotation (wxyz) that lays SAPIEN's cylinder (along its x) along each link axis"""

Part = Box | Cylinder


@dataclass(frozen=True)
class HingedModel:
    """Geometry of a body with one hinged door; see the module docstring for the frames."""

    body: tuple[Part, ...]
    """parts of the fixed body, in the object frame"""
    door: tuple[Part, ...]
    """parts of the door (handle included), in the door link's frame (origin on the hinge)"""
    hinge: Vec3
    """a point of the hinge axis, object frame (m); the door link's origin"""
    axis: Vec3
    """unit direction of the hinge axis, object frame; opening turns the door about it"""
    limits: tuple[float, float]
    """joint range (rad), 0 = closed"""
    handle: Vec3
    """centre of the handle's grip section, door link frame (m)"""
    grasp: sapien.Pose
    """TCP pose that grips the handle, door link frame (TCP z: approach, TCP y: finger closing)"""


@dataclass(frozen=True)
class HingedConfig:
    """Placement, joint dynamics and success threshold shared by the hinged tasks."""

    spawn_x: tuple[float, float]
    """range of the object origin's x (m)"""
    spawn_y: tuple[float, float]
    """range of the object origin's y (m)"""
    yaw: float
    """the object's yaw is uniform in ``base_yaw`` +- this (rad)"""
    open_angle: float
    """success when the joint angle exceeds this (rad)"""
    damping: float
    """joint damping (N m s / rad): resists motion, so the door neither swings on nor flies open"""
    friction: float
    """joint friction coefficient (PhysX articulation joint friction)"""
    door_density: float
    """density of the door's parts (kg / m^3), sets its mass"""
    base_yaw: float = 0.0
    """the object's mean yaw (rad); 0 faces the robot, pi/2 faces -y"""

    def __post_init__(self):
        if self.spawn_x[0] > self.spawn_x[1] or self.spawn_y[0] > self.spawn_y[1]:
            raise ValueError(f"spawn ranges {self.spawn_x}, {self.spawn_y}: low must not exceed high")
        if not 0 <= self.yaw < np.pi:
            raise ValueError(f"yaw={self.yaw!r}: must be in [0, pi)")
        if self.open_angle <= 0 or self.damping < 0 or self.friction < 0 or self.door_density <= 0:
            raise ValueError(
                f"open_angle={self.open_angle!r}, damping={self.damping!r}, friction={self.friction!r}, "
                f"door_density={self.door_density!r}: open_angle and door_density must be > 0, "
                "damping and friction >= 0"
            )


DOWN_Q = (0.0, 1.0, 0.0, 0.0)
"""TCP pointing straight down, fingers closing along the frame's y, TCP x along +x"""
DOWN_FLIPPED_Q = (0.0, 0.0, 1.0, 0.0)
"""``DOWN_Q`` turned half a turn about the vertical (TCP x along -x): the same grasp with the
Panda's last joint half a turn away, leaving it room for the turn a door's arc asks"""

HANDLE_MATERIAL = dict(static_friction=1.0, dynamic_friction=1.0, restitution=0.0)
"""physical material of the door link (handle included): a firm grip for the fingers"""


def axis_quat(axis) -> np.ndarray:
    """wxyz quaternion of the rotation taking +x onto the unit vector ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    x = np.array([1.0, 0.0, 0.0])
    c = float(np.dot(x, a))
    if c > 1 - 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])
    if c < -1 + 1e-9:
        return np.array([0.0, 0.0, 0.0, 1.0])
    n = np.cross(x, a)
    n /= np.linalg.norm(n)
    ang = np.arccos(c)
    return np.array([np.cos(ang / 2), *(np.sin(ang / 2) * n)])


def axis_angle_pose(axis, angle: float, p=(0.0, 0.0, 0.0)) -> sapien.Pose:
    """Pose at ``p`` rotated by ``angle`` about the unit vector ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    return sapien.Pose(p=np.asarray(p, dtype=np.float64), q=[np.cos(angle / 2), *(np.sin(angle / 2) * a)])


def frame_quat(x_axis, y_axis, z_axis) -> np.ndarray:
    """wxyz quaternion of the frame whose axes are the given (orthonormal) vectors."""
    m = np.stack([x_axis, y_axis, z_axis], 1).astype(np.float64)
    return sapien.Pose(m4_from(m)).q


def m4_from(rot: np.ndarray) -> np.ndarray:
    """4x4 homogeneous matrix of a 3x3 rotation."""
    out = np.eye(4)
    out[:3, :3] = rot
    return out


def _add_parts(link, parts, density: float, material) -> None:
    for b in parts:
        look = sapien.render.RenderMaterial(base_color=[*b.color, 1.0], roughness=0.6)
        if isinstance(b, Cylinder):
            pose = sapien.Pose(p=list(b.center), q=list(CYLINDER_AXES[b.axis]))
            link.add_cylinder_visual(pose=pose, radius=b.radius, half_length=b.half_length, material=look)
            if b.collision:
                link.add_cylinder_collision(
                    pose=pose, radius=b.radius, half_length=b.half_length, density=density, material=material
                )
            continue
        pose = sapien.Pose(p=list(b.center))
        link.add_box_visual(pose=pose, half_size=list(b.half_size), material=look)
        if b.collision:
            link.add_box_collision(pose=pose, half_size=list(b.half_size), density=density, material=material)


def build_hinged(scene, name: str, model: HingedModel, cfg: HingedConfig, initial_pose: sapien.Pose):
    """The articulation ``name``: fixed body link ``{name}_body``, door link ``{name}_door`` on
    revolute joint ``{name}_hinge``. Returns ManiSkill's ``Articulation``."""
    builder = scene.create_articulation_builder()
    builder.initial_pose = initial_pose
    body = builder.create_link_builder()
    body.set_name(f"{name}_body")
    _add_parts(body, model.body, 500.0, None)
    door = builder.create_link_builder(body)
    door.set_name(f"{name}_door")
    door.set_joint_name(f"{name}_hinge")
    q = axis_quat(model.axis)
    door.set_joint_properties(
        "revolute",
        limits=[list(model.limits)],
        pose_in_parent=sapien.Pose(p=list(model.hinge), q=q),
        pose_in_child=sapien.Pose(q=q),
        friction=cfg.friction,
        damping=cfg.damping,
    )
    _add_parts(door, model.door, cfg.door_density, physx.PhysxMaterial(**HANDLE_MATERIAL))
    art = builder.build(name=name, fix_root_link=True)
    for joint in art.active_joints:  # ManiSkill's builder applies the damping but not the friction
        joint.set_friction(cfg.friction)
    return art


class HingedTaskEnv(SGRTaskEnv):
    """Base of the hinged household tasks: one ``HingedModel`` object, opened past ``open_angle``.

    A subclass sets ``cfg`` (a ``HingedConfig``), ``OBJECT_NAME`` (the instruction's noun; with
    spaces as underscores, the articulation's name), ``INSTRUCTION_TEMPLATES``, and defines
    ``_model() -> HingedModel`` (called once per reconfiguration, before the articulation is
    built).
    """

    cfg: HingedConfig
    OBJECT_NAME: str = "object"

    # ------------------------------------------------------------------ scene
    def _load_objects(self, options: dict):
        self.model = self._model()
        x0 = float(np.mean(self.cfg.spawn_x))
        y0 = float(np.mean(self.cfg.spawn_y))
        name = self.OBJECT_NAME.replace(" ", "_")
        yaw0 = self.cfg.base_yaw
        initial = sapien.Pose(p=[x0, y0, 0.0], q=[np.cos(yaw0 / 2), 0, 0, np.sin(yaw0 / 2)])
        self.hinged = build_hinged(self.scene, name, self.model, self.cfg, initial)
        self.door_link = self.hinged.links_map[f"{name}_door"]
        self.body_link = self.hinged.links_map[f"{name}_body"]

    def _initialize_objects(self, env_idx, rngs):
        c = self.cfg
        b = len(env_idx)
        xy = np.stack([[r.uniform(*c.spawn_x), r.uniform(*c.spawn_y)] for r in rngs])
        yaw = np.array([c.base_yaw + r.uniform(-c.yaw, c.yaw) for r in rngs])
        p = torch.zeros(b, 3)
        p[:, :2] = torch.as_tensor(xy, dtype=torch.float32)
        yaw_t = torch.as_tensor(yaw, dtype=torch.float32)
        q = torch.stack([torch.cos(yaw_t / 2), 0 * yaw_t, 0 * yaw_t, torch.sin(yaw_t / 2)], 1)
        self.hinged.set_pose(Pose.create_from_pq(p, q))
        zeros = torch.zeros(b, self.hinged.max_dof)
        self.hinged.set_qpos(zeros)
        self.hinged.set_qvel(zeros)
        return [self.OBJECT_NAME] * b

    # -------------------------------------------------------------- queries
    def door_angle(self) -> torch.Tensor:
        """``(B,)`` joint angle (rad), 0 closed."""
        return self.hinged.get_qpos()[:, 0]

    def handle_position(self) -> torch.Tensor:
        """``(B, 3)`` world position of the handle's grip section."""
        local = torch.as_tensor(self.model.handle, dtype=torch.float32, device=self.device)
        pose = self.door_link.pose
        rot = pose.to_transformation_matrix()[:, :3, :3]
        return pose.p + (rot @ local[:, None])[..., 0]

    def door_pose_at(self, angle: float) -> sapien.Pose:
        """World pose of env 0's door link when its joint is at ``angle`` (for solutions)."""
        m = self.model
        body = self.hinged.pose.sp
        return body * sapien.Pose(p=list(m.hinge)) * axis_angle_pose(m.axis, angle)

    def tcp_on_arc(self, tcp_in_door: sapien.Pose, angle: float) -> sapien.Pose:
        """World TCP pose that keeps ``tcp_in_door`` (a TCP pose in the door link frame) with the
        door at ``angle``: the waypoints a gripped handle follows (env 0, for solutions)."""
        return self.door_pose_at(angle) * tcp_in_door

    # --------------------------------------------------------------- scoring
    def evaluate(self):
        angle = self.door_angle()
        return dict(success=angle > self.cfg.open_angle, door_angle=angle)

    def compute_dense_reward(self, obs, action, info):
        tcp_to_handle = torch.linalg.norm(self.agent.tcp.pose.p - self.handle_position(), dim=1)
        progress = torch.clamp(info["door_angle"] / self.cfg.open_angle, 0, 1)
        return (1 - torch.tanh(5 * tcp_to_handle)) + 2 * progress + 2 * info["success"].float()

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info) / 5
