"""Depth -> world points, pixel <-> point maps, workspace crop and resampling.

Conventions: ManiSkill/SAPIEN cameras, OpenCV intrinsics ``intrinsic_cv (3, 3)``
and extrinsics ``extrinsic_cv (3, 4) = [R | t]`` mapping world to camera
(``x_cam = R x_world + t``). Pixel ``(row v, col u)`` is the square
``[u, u+1) x [v, v+1)`` in OpenCV image coordinates, so its centre is
``(u + 0.5, v + 0.5)`` (checked against ManiSkill's own point clouds in
``tests/sgr/test_sgr_geometry.py``). Depth is the camera-frame z in metres;
0 marks a pixel without a return.

Every point keeps the pixel it came from as ``(camera index, row, col)``.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from sgr.nn import pointops

#: Offset of a pixel centre from its integer corner (see module docstring).
PIXEL_CENTRE_OFFSET = 0.5


def backproject(depth: torch.Tensor, intrinsic_cv: torch.Tensor, extrinsic_cv: torch.Tensor) -> torch.Tensor:
    """World-frame point of every pixel.

    Args:
        depth: (B, H, W) metres (camera-frame z).
        intrinsic_cv: (B, 3, 3) OpenCV intrinsics.
        extrinsic_cv: (B, 3, 4) world -> camera ``[R | t]``.
    Returns:
        (B, H, W, 3) world points, pixel for pixel (pixels with depth 0 land on the camera centre).
    """
    if depth.dim() != 3:
        raise ValueError(f"depth must be (B, H, W), got shape {tuple(depth.shape)}")
    b, h, w = depth.shape
    dt = depth.dtype if depth.is_floating_point() else torch.float32
    depth = depth.to(dt)
    k = intrinsic_cv.to(device=depth.device, dtype=dt)
    e = extrinsic_cv.to(device=depth.device, dtype=dt)
    v = torch.arange(h, device=depth.device, dtype=dt) + PIXEL_CENTRE_OFFSET
    u = torch.arange(w, device=depth.device, dtype=dt) + PIXEL_CENTRE_OFFSET
    fx, fy = k[:, 0, 0].view(b, 1, 1), k[:, 1, 1].view(b, 1, 1)
    cx, cy = k[:, 0, 2].view(b, 1, 1), k[:, 1, 2].view(b, 1, 1)
    skew = k[:, 0, 1].view(b, 1, 1)
    y_n = (v.view(1, h, 1) - cy) / fy
    x_n = (u.view(1, 1, w) - cx - skew * y_n) / fx
    cam = torch.stack([x_n * depth, y_n.expand(b, h, w) * depth, depth], -1)  # (B, H, W, 3)
    rot, t = e[:, :, :3], e[:, :, 3]
    # x_world = R^T (x_cam - t)
    return torch.einsum("bhwi,bij->bhwj", cam - t.view(b, 1, 1, 3), rot)


def project(points: torch.Tensor, intrinsic_cv: torch.Tensor, extrinsic_cv: torch.Tensor) -> torch.Tensor:
    """Image coordinates of world points (inverse of :func:`backproject`).

    Args:
        points: (B, N, 3) world frame. intrinsic_cv: (B, 3, 3). extrinsic_cv: (B, 3, 4).
    Returns:
        (B, N, 3): (row, col, depth) with continuous row/col (pixel ``(r, c)`` holds
        ``[r, r+1) x [c, c+1)``) and camera-frame depth.
    """
    rot, t = extrinsic_cv[:, :, :3], extrinsic_cv[:, :, 3]
    cam = torch.einsum("bij,bnj->bni", rot, points) + t[:, None]
    uvw = torch.einsum("bij,bnj->bni", intrinsic_cv, cam)
    z = uvw[..., 2]
    return torch.stack([uvw[..., 1] / z, uvw[..., 0] / z, z], -1)


def pixel_grid(num_cameras: int, height: int, width: int, device: torch.device | None = None) -> torch.Tensor:
    """(K*H*W, 3) int64 (camera, row, col) of every pixel in camera-major, row-major order."""
    c, r, q = torch.meshgrid(
        torch.arange(num_cameras, device=device),
        torch.arange(height, device=device),
        torch.arange(width, device=device),
        indexing="ij",
    )
    return torch.stack([c, r, q], -1).reshape(-1, 3)


def flat_pixel_index(pixels: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(..., 3) (camera, row, col) -> (...,) index into a camera-major flattened (K*H*W) array."""
    return (pixels[..., 0] * height + pixels[..., 1]) * width + pixels[..., 2]


def multiview_points(
    depth: torch.Tensor, intrinsic_cv: torch.Tensor, extrinsic_cv: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Back-project K views of one scene and flatten them.

    Args:
        depth: (K, H, W). intrinsic_cv: (K, 3, 3). extrinsic_cv: (K, 3, 4).
    Returns:
        points (K*H*W, 3) world frame; pixels (K*H*W, 3) int64 (camera, row, col);
        valid (K*H*W,) bool (finite, positive depth).
    """
    k, h, w = depth.shape
    pts = backproject(depth, intrinsic_cv, extrinsic_cv).reshape(-1, 3)
    d = depth.reshape(-1)
    valid = torch.isfinite(d) & (d > 0) & torch.isfinite(pts).all(-1)
    return pts, pixel_grid(k, h, w, depth.device), valid


def crop_mask(points: torch.Tensor, bounds: Sequence[float] | torch.Tensor) -> torch.Tensor:
    """(..., 3) points, bounds (x0, y0, z0, x1, y1, z1) -> (...,) bool, True inside the closed box."""
    bd = torch.as_tensor(bounds, dtype=points.dtype, device=points.device)
    return ((points >= bd[:3]) & (points <= bd[3:])).all(-1)


def bounds_centre_scale(bounds: Sequence[float] | torch.Tensor) -> tuple[torch.Tensor, float]:
    """Centre (3,) and isotropic half-extent of a workspace box.

    The point network works in ``(p - centre) / scale`` with ``scale`` the largest
    half-extent, so rigid augmentations stay rigid after normalisation and FPS /
    ball-query indices computed before them stay valid.
    """
    bd = torch.as_tensor(bounds, dtype=torch.float32)
    centre = (bd[:3] + bd[3:]) / 2
    scale = float((bd[3:] - bd[:3]).max()) / 2
    return centre, scale


def sample_point_indices(
    points: torch.Tensor,
    valid: torch.Tensor,
    num_points: int,
    bounds: Sequence[float] | torch.Tensor,
    *,
    candidates_ratio: float = 1200 / 1024,
    num_draws: int = 1,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Workspace crop and FPS resampling of one scene (the official SGR ``resample``).

    Points inside ``bounds`` are reduced by deterministic FPS (start index 0) to
    ``ceil(num_points * candidates_ratio)`` candidates, and every draw keeps a random
    subset of ``num_points`` of them (a different subset per draw, so resampling
    is an augmentation). With ``candidates_ratio == 1`` there is one FPS subset.
    A scene with fewer valid points than ``num_points`` repeats random points;
    a scene with none inside the bounds uses its valid points, then any points.

    Args:
        points: (P, 3) world frame. valid: (P,) bool. num_points: N.
        bounds: (6,) workspace box. num_draws: R. generator: torch RNG for the draws.
    Returns:
        (R, N) int64 indices into ``points``.
    """
    if candidates_ratio < 1:
        raise ValueError(f"candidates_ratio must be >= 1, got {candidates_ratio!r}")
    keep = valid & crop_mask(points, bounds)
    idx = keep.nonzero().squeeze(-1)
    if idx.numel() == 0:
        idx = valid.nonzero().squeeze(-1)
    if idx.numel() == 0:
        idx = torch.arange(points.shape[0], device=points.device)
    n_cand = min(idx.numel(), math.ceil(num_points * candidates_ratio))
    if idx.numel() > n_cand:
        sub = pointops.furthest_point_sample(points[idx][None].float(), n_cand)[0]
        idx = idx[sub]
    draws = []
    dev = idx.device
    for _ in range(num_draws):
        if idx.numel() >= num_points:
            perm = torch.randperm(idx.numel(), generator=generator)[:num_points].to(dev)
            draws.append(idx[perm])
        else:
            extra = torch.randint(idx.numel(), (num_points - idx.numel(),), generator=generator).to(dev)
            draws.append(torch.cat([idx, idx[extra]]))
    return torch.stack(draws)


def resample_seed(data_seed: int, sample_index: int) -> int:
    """Seed of the resampling draws of one sample (the dataset's cache; inference uses sample 0 of seed 0)."""
    return int(data_seed) * 1_000_003 + int(sample_index)


def colors_to_unit(rgb: torch.Tensor) -> torch.Tensor:
    """(..., 3) uint8 colours -> float32 in [-1, 1], the point networks' colour input."""
    return rgb.float() / 127.5 - 1.0


def observation_points(
    depth: torch.Tensor,
    intrinsic_cv: torch.Tensor,
    extrinsic_cv: torch.Tensor,
    rgb: torch.Tensor,
    bounds: Sequence[float] | torch.Tensor,
    num_points: int,
    *,
    candidates_ratio: float,
    num_draws: int,
    seed: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The one observation -> points function of training (the point cache) and inference.

    Back-projects the K views, crops to ``bounds`` and draws ``num_draws`` FPS resamplings
    (:func:`sample_point_indices`) with a generator seeded by ``seed``.

    Args:
        depth: (K, H, W) metres. intrinsic_cv: (K, 3, 3). extrinsic_cv: (K, 3, 4).
        rgb: (K, H, W, 3) uint8. bounds: (6,) workspace box. num_points: N.
    Returns:
        xyz (R, N, 3) float32 world frame, colours (R, N, 3) uint8, pixels (R, N, 3) int64
        (camera, row, col) of every point.
    """
    gen = torch.Generator().manual_seed(int(seed))
    pts, pix, valid = multiview_points(depth.float(), intrinsic_cv.float(), extrinsic_cv.float())
    sel = sample_point_indices(
        pts, valid, num_points, bounds, candidates_ratio=candidates_ratio, num_draws=num_draws, generator=gen
    )  # (R, N)
    p_sel = pix[sel]
    rgb = torch.as_tensor(rgb)
    cols = rgb[p_sel[..., 0], p_sel[..., 1], p_sel[..., 2]]
    return pts[sel].float(), cols, p_sel
