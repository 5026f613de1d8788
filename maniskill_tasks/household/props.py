"""Building blocks for the procedural household props (phone, books, umbrella, watering can).

Every prop is one SAPIEN actor made of boxes, cylinders and trimesh meshes, each part with
its own colour so that a 2D encoder can tell a handle from a body. Lengths are metres in
the prop's local frame; ``+z`` is up.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
import trimesh
from mani_skill.utils.structs.pose import Pose

from maniskill_tasks import assets

GRIP_FRICTION = 1.0
"""static and dynamic friction of the parts the gripper holds (the Panda's pads have 2.0)"""

# rotation that turns SAPIEN's x-axis cylinders into z-axis ones
_X_TO_Z = (float(np.cos(np.pi / 4)), 0.0, float(np.sin(np.pi / 4)), 0.0)


def grip_material() -> sapien.physx.PhysxMaterial:
    """The physical material of held parts (friction ``GRIP_FRICTION``, no bounce)."""
    return sapien.physx.PhysxMaterial(GRIP_FRICTION, GRIP_FRICTION, 0.0)


def render_material(rgb, roughness: float = 0.6, metallic: float = 0.0) -> sapien.render.RenderMaterial:
    return sapien.render.RenderMaterial(base_color=[*map(float, rgb), 1.0], roughness=roughness, metallic=metallic)


def add_box(
    builder,
    half_size,
    pos,
    rgb,
    q=(1.0, 0.0, 0.0, 0.0),
    collision: bool = True,
    density: float = 1000.0,
    material=None,
) -> None:
    """A box part: visual in ``rgb`` and (optionally) the same box as collision."""
    pose = sapien.Pose(p=[float(x) for x in pos], q=[float(x) for x in q])
    builder.add_box_visual(pose=pose, half_size=[float(h) for h in half_size], material=render_material(rgb))
    if collision:
        builder.add_box_collision(
            pose=pose, half_size=[float(h) for h in half_size], material=material, density=density
        )


def add_z_cylinder(
    builder,
    radius: float,
    half_length: float,
    pos,
    rgb,
    collision: bool = True,
    density: float = 1000.0,
    material=None,
) -> None:
    """A cylinder part with its axis along local ``z``, centred at ``pos``."""
    pose = sapien.Pose(p=[float(x) for x in pos], q=list(_X_TO_Z))
    builder.add_cylinder_visual(pose=pose, radius=radius, half_length=half_length, material=render_material(rgb))
    if collision:
        builder.add_cylinder_collision(
            pose=pose, radius=radius, half_length=half_length, material=material, density=density
        )


def add_mesh(
    builder,
    name: str,
    mesh: trimesh.Trimesh,
    rgb,
    pos=(0.0, 0.0, 0.0),
    collision: str | None = None,
    density: float = 1000.0,
    material=None,
) -> None:
    """A trimesh part. ``collision``: None (visual only), ``"convex"`` (its hull) or
    ``"pieces"`` (one convex hull per connected piece of the mesh)."""
    path = assets.mesh_file(name, mesh)
    pose = sapien.Pose(p=[float(x) for x in pos])
    builder.add_visual_from_file(path, pose=pose, material=render_material(rgb))
    if collision == "convex":
        builder.add_convex_collision_from_file(path, pose=pose, material=material, density=density)
    elif collision == "pieces":
        builder.add_multiple_convex_collisions_from_file(path, pose=pose, material=material, density=density)
    elif collision is not None:
        raise ValueError(f"collision={collision!r}: choose None, 'convex' or 'pieces'")


def revolved(profile, sections: int = 32) -> trimesh.Trimesh:
    """Solid of revolution about ``z`` of a ``(N, 2)`` profile of ``(radius, z)`` points,
    listed bottom to top; a radius of 0 closes the solid at that end."""
    profile = np.asarray(profile, dtype=np.float64)
    if profile[0, 0] > 0:
        profile = np.vstack([[0.0, profile[0, 1]], profile])
    if profile[-1, 0] > 0:
        profile = np.vstack([profile, [0.0, profile[-1, 1]]])
    mesh = trimesh.creation.revolve(profile, sections=sections)
    mesh.fix_normals()
    return mesh


def ring_segments(builder, inner: float, outer: float, z0: float, z1: float, n: int, rgb=None, material=None) -> None:
    """Collision boxes (visual too when ``rgb`` is given) approximating a tube wall
    between radii ``inner`` and ``outer`` from height ``z0`` to ``z1``."""
    mid = (inner + outer) / 2
    half_t = (outer - inner) / 2
    # each box spans its sector's chord at the outer radius, so neighbours overlap
    half_w = outer * np.tan(np.pi / n) + 1e-4
    for k in range(n):
        a = 2 * np.pi * k / n
        pose = sapien.Pose(p=[mid * np.cos(a), mid * np.sin(a), (z0 + z1) / 2], q=[np.cos(a / 2), 0, 0, np.sin(a / 2)])
        half = [half_t, half_w, (z1 - z0) / 2]
        builder.add_box_collision(pose=pose, half_size=half, material=material)
        if rgb is not None:
            builder.add_box_visual(pose=pose, half_size=half, material=render_material(rgb))


def place_at_rest(actor, pose: Pose) -> None:
    """Set a dynamic actor's pose for the envs being reset and zero its velocities (a
    pose alone keeps whatever motion the previous episode left)."""
    actor.set_pose(pose)
    zeros = torch.zeros(len(pose.p), 3)
    actor.set_linear_velocity(zeros)
    actor.set_angular_velocity(zeros)


def yaw_quat(yaw: torch.Tensor) -> torch.Tensor:
    """``(B, 4)`` wxyz quaternions of rotations by ``yaw`` (B,) about world z."""
    z = torch.zeros_like(yaw)
    return torch.stack([torch.cos(yaw / 2), z, z, torch.sin(yaw / 2)], 1)


def planar_pose(xy: torch.Tensor, z: float, yaw: torch.Tensor) -> Pose:
    """Batched pose at ``(x, y, z)`` rotated by ``yaw`` about z; xy ``(B, 2)``, yaw ``(B,)``."""
    p = torch.zeros(len(xy), 3)
    p[:, :2] = xy
    p[:, 2] = z
    return Pose.create_from_pq(p, yaw_quat(yaw))


def to_local(pose: Pose, points: torch.Tensor) -> torch.Tensor:
    """World points ``(B, 3)`` in the frame of the batched ``pose``."""
    rot = pose.to_transformation_matrix()[:, :3, :3]
    return ((points - pose.p)[:, None] @ rot)[:, 0]


def to_world(pose: Pose, local: torch.Tensor) -> torch.Tensor:
    """Local points ``(B, 3)`` (or one ``(3,)`` point for all) of the batched ``pose`` in the world."""
    mat = pose.to_transformation_matrix()
    local = local.to(mat.device, mat.dtype).expand(len(mat), 3)
    return (mat[:, :3, :3] @ local[:, :, None])[:, :, 0] + mat[:, :3, 3]


def local_axis(pose: Pose, axis: int) -> torch.Tensor:
    """``(B, 3)`` world direction of the pose's local x (0), y (1) or z (2) axis."""
    return pose.to_transformation_matrix()[:, :3, axis]


def yaw_of(pose: Pose) -> torch.Tensor:
    """``(B,)`` heading of the pose's local x axis about world z."""
    x = local_axis(pose, 0)
    return torch.atan2(x[:, 1], x[:, 0])


def wrap_pi(a: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to [-pi, pi)."""
    return torch.remainder(a + np.pi, 2 * np.pi) - np.pi
