"""Procedural meshes (trimesh) and the cache that turns them into files SAPIEN can load.

Nothing is downloaded: every mesh is computed from a few numbers, written once to
``$SGR_CACHE/meshes`` (default ``~/.cache/sgr/meshes``) under a name that carries a hash
of its vertices, and reused.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import trimesh


def cache_root() -> Path:
    """``$SGR_CACHE`` (default ``~/.cache/sgr``): generated meshes and robot descriptions."""
    return Path(os.environ.get("SGR_CACHE", Path.home() / ".cache" / "sgr"))


def cache_dir() -> Path:
    path = cache_root() / "meshes"
    path.mkdir(parents=True, exist_ok=True)
    return path


def mesh_file(name: str, mesh: trimesh.Trimesh) -> str:
    """Write ``mesh`` as an .obj file (once) and return its path."""
    digest = hashlib.sha1(
        np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes()
        + np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes()
    ).hexdigest()[:12]
    path = cache_dir() / f"{name}-{digest}.obj"
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp.obj")
        mesh.export(tmp)
        os.replace(tmp, path)
    return str(path)


def extrude(outline: np.ndarray, faces: np.ndarray, height: float) -> trimesh.Trimesh:
    """Prism of ``height`` over a triangulated 2D outline, base at z = -height/2.

    outline: ``(V, 2)`` vertices; faces: ``(F, 3)`` triangles indexing them (any winding).
    """
    mesh = trimesh.creation.extrude_triangulation(outline, faces, height)
    mesh.apply_translation([0, 0, -height / 2])
    mesh.fix_normals()
    return mesh


def star_outline(outer: float, inner: float, points: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """A ``points``-pointed star: outline ``(2P + 1, 2)`` (centre last) and its fan triangles."""
    ang = np.pi / 2 + np.arange(2 * points) * np.pi / points
    rad = np.where(np.arange(2 * points) % 2 == 0, outer, inner)
    verts = np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1)
    verts = np.vstack([verts, [0.0, 0.0]])
    c = 2 * points
    faces = np.array([[c, i, (i + 1) % c] for i in range(c)])
    return verts, faces


def moon_outline(radius: float, cut: float, offset: float, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A crescent: the disc of ``radius`` minus a disc of radius ``cut`` shifted by ``offset`` in +x.

    Returns the outline ``(2n, 2)`` (outer arc then inner arc, tip to tip) and strip triangles.
    """
    # tips: intersections of the two circles
    xt = (radius**2 - cut**2 + offset**2) / (2 * offset)
    yt = np.sqrt(max(radius**2 - xt**2, 1e-12))
    a0 = np.arctan2(yt, xt)
    outer_ang = np.linspace(a0, 2 * np.pi - a0, n)
    b0 = np.arctan2(yt, xt - offset)
    inner_ang = np.linspace(b0, 2 * np.pi - b0, n)
    outer = np.stack([radius * np.cos(outer_ang), radius * np.sin(outer_ang)], 1)
    inner = np.stack([offset + cut * np.cos(inner_ang), cut * np.sin(inner_ang)], 1)
    verts = np.vstack([outer, inner])
    faces = []
    for i in range(n - 1):
        faces += [[i, i + 1, n + i], [i + 1, n + i + 1, n + i]]
    return verts, np.array(faces)


def triangle_outline(side: float) -> tuple[np.ndarray, np.ndarray]:
    """An equilateral triangle of ``side`` centred on its centroid."""
    r = side / np.sqrt(3)
    ang = np.pi / 2 + np.arange(3) * 2 * np.pi / 3
    return np.stack([r * np.cos(ang), r * np.sin(ang)], 1), np.array([[0, 1, 2]])


def surface_points(mesh: trimesh.Trimesh, n: int = 256, seed: int = 0) -> np.ndarray:
    """``(n + V, 3)`` points on the surface (seeded samples plus the vertices)."""
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.vstack([pts, mesh.vertices]).astype(np.float32)
