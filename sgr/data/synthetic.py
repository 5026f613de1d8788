"""Synthetic data: a ray-cast dataset writer (tests, smoke runs) and random batches of a method's
shapes with a real FPS / ball-query plan (:mod:`sgr.bench`, :mod:`sgr.cost`)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Sequence

import h5py
import numpy as np
import torch

from sgr.config import RunConfig
from sgr.data import action as act
from sgr.data import keys, pointcloud
from sgr.data.needs import BatchNeeds
from sgr.nn.pointnext import build_plan
from sgr.utils import interrupt

#: The synthetic scene's cameras: three fixed views and one above the target (a wrist view). Also the
#: cameras of dataset-free configurations (benchmarks, tests) through :func:`with_synthetic_cameras`.
SYNTHETIC_CAMERAS: tuple[str, ...] = ("view0", "view1", "view2", "wrist")


def with_synthetic_cameras(cfg: RunConfig) -> RunConfig:
    """``cfg`` itself when it names cameras, else a copy with :data:`SYNTHETIC_CAMERAS` (a configuration
    that meets no dataset: benchmarks and counts on synthetic batches)."""
    if cfg.data.cameras:
        return cfg
    return RunConfig.from_dict({**cfg.to_dict(), "data": {**cfg.to_dict()["data"], "cameras": SYNTHETIC_CAMERAS}})


_COLOURS = {
    "red": (220, 40, 40),
    "green": (40, 190, 60),
    "blue": (40, 70, 220),
    "yellow": (230, 210, 40),
    "purple": (150, 50, 200),
    "cyan": (40, 200, 210),
}


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3, 4) OpenCV world->camera extrinsic (x right, y down, z forward)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0])
    if abs(np.dot(z, up)) > 0.99:
        up = np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])  # rows: camera axes in world
    return np.concatenate([rot, (-rot @ eye)[:, None]], 1)


def _render(
    eye: np.ndarray,
    ext: np.ndarray,
    intr: np.ndarray,
    h: int,
    w: int,
    spheres: list[tuple],
    table_z: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast a table plane and spheres: (H, W, 3) uint8 colours, (H, W) float32 depth (0 = miss)."""
    v, u = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    dirs_cam = np.stack([(u - intr[0, 2]) / intr[0, 0], (v - intr[1, 2]) / intr[1, 1], np.ones_like(u)], -1)
    rot = ext[:, :3]
    dirs = dirs_cam @ rot  # world directions with camera-z component 1
    best_t = np.full((h, w), np.inf)
    colour = np.zeros((h, w, 3))
    # table plane
    with np.errstate(divide="ignore", invalid="ignore"):
        t_plane = (table_z - eye[2]) / dirs[..., 2]
    hit = np.isfinite(t_plane) & (t_plane > 0)
    px = eye[None, None, :] + t_plane[..., None] * dirs
    on_table = hit & (np.abs(px[..., 0]) < 0.8) & (np.abs(px[..., 1]) < 0.8)
    best_t = np.where(on_table, t_plane, best_t)
    checker = ((np.floor(px[..., 0] / 0.1) + np.floor(px[..., 1] / 0.1)) % 2)[..., None]
    colour = np.where(on_table[..., None], 120 + 40 * checker + np.array([30, 15, 0]), colour)
    for centre, radius, rgb in spheres:
        oc = eye - centre
        a = (dirs**2).sum(-1)
        bq = 2 * (dirs * oc).sum(-1)
        cq = (oc**2).sum() - radius**2
        disc = bq**2 - 4 * a * cq
        ok = disc > 0
        t = np.where(ok, (-bq - np.sqrt(np.where(ok, disc, 0))) / (2 * a), np.inf)
        closer = ok & (t > 0) & (t < best_t)
        best_t = np.where(closer, t, best_t)
        shade = 0.75 + 0.25 * rng.random((h, w, 1))
        colour = np.where(closer[..., None], np.array(rgb)[None, None] * shade, colour)
    depth = np.where(np.isfinite(best_t), best_t, 0.0)  # t along dirs with unit camera-z = camera depth
    return np.clip(colour, 0, 255).astype(np.uint8), depth.astype(np.float32)


def write_synthetic_dataset(
    path: str | os.PathLike,
    num_samples: int = 10,
    *,
    cameras: Sequence[str] = SYNTHETIC_CAMERAS,
    image_size: tuple[int, int] = (128, 128),
    seed: int = 0,
    env_id: str = "SyntheticReach-v0",
    keyframes_per_episode: int = 2,
    bounds: Sequence[float] | None = None,
) -> Path:
    """Write a dataset of the ``samples.h5`` schema with random ray-cast scenes.

    Every episode is a table with three coloured spheres; the instruction names the
    target's colour and the keyframe actions reach above it (then onto it), with a
    random yaw, so a policy can learn the task from the points and colours.

    Args:
        path: dataset directory (created). num_samples: S. cameras: names (:data:`SYNTHETIC_CAMERAS`).
        image_size: (H, W). seed: RNG seed. env_id: stored as a file attribute.
        keyframes_per_episode: samples per episode. bounds: workspace box the spheres lie in
            (defaults to :data:`sgr.config.DEFAULT_BOUNDS`).
    Returns:
        The dataset directory.
    """
    from sgr.config import DEFAULT_BOUNDS

    bd = np.asarray(bounds if bounds is not None else DEFAULT_BOUNDS, dtype=np.float64)
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    h, w = image_size
    centre = (bd[:3] + bd[3:]) / 2
    table_z = 0.0
    intr = np.array([[w * 0.9, 0, w / 2], [0, h * 0.9, h / 2], [0, 0, 1]], dtype=np.float64)
    eyes_base = [
        np.array([centre[0] + 0.9, centre[1], 0.75]),
        np.array([centre[0] + 0.3, centre[1] + 0.7, 0.8]),
        np.array([centre[0] + 0.3, centre[1] - 0.7, 0.8]),
        None,
    ]
    arrays: dict[str, list] = {
        k: []
        for k in (
            keys.PROPRIO,
            keys.ACTION_POS,
            keys.ACTION_QUAT,
            keys.ACTION_OPEN,
            keys.ACTION_IGNORE_COLLISIONS,
            keys.INSTRUCTION,
            keys.TARGET_ATTRIBUTE,
            keys.GROUND_POS,
            keys.EPISODE_ID,
            keys.SEED,
            keys.STEP,
        )
    }
    cam_arrays = {c: {f: [] for f in keys.CAMERA_FIELDS} for c in cameras}
    names = list(_COLOURS)
    episode, spheres, target, yaw = -1, [], None, 0.0
    for i in range(num_samples):
        step = i % keyframes_per_episode
        if step == 0:
            episode += 1
            picked = rng.choice(len(names), size=3, replace=False)
            spheres = []
            for j in picked:
                r = float(rng.uniform(0.03, 0.06))
                xy = rng.uniform(bd[:2] + 0.15, bd[3:5] - 0.15)
                spheres.append((np.array([xy[0], xy[1], table_z + r]), r, _COLOURS[names[j]], names[j]))
            target = spheres[0]
            yaw = float(rng.uniform(-np.pi, np.pi))
        above = 0.12 if step == 0 else 0.0
        pos = target[0] + np.array([0.0, 0.0, target[1] + above])
        quat = act.euler_to_quat(np.array([np.pi, 0.0, yaw]))
        is_open = 1 if step == 0 else 0
        arrays[keys.ACTION_POS].append(pos.astype(np.float32))
        arrays[keys.ACTION_QUAT].append(np.asarray(quat, np.float32))
        arrays[keys.ACTION_OPEN].append(is_open)
        arrays[keys.ACTION_IGNORE_COLLISIONS].append(int(step > 0))
        grip = 1.0 if step == 0 else float(rng.integers(0, 2))
        arrays[keys.PROPRIO].append(
            np.array(
                [
                    grip,
                    0.04 * grip,
                    0.04 * grip,
                    keys.normalized_timestep(step, max(keyframes_per_episode, 2)),
                ],
                np.float32,
            )
        )
        arrays[keys.INSTRUCTION].append(f"reach the {target[3]} ball")
        arrays[keys.TARGET_ATTRIBUTE].append(target[3])
        arrays[keys.GROUND_POS].append(target[0].astype(np.float32))
        arrays[keys.EPISODE_ID].append(episode)
        arrays[keys.SEED].append(seed * 100003 + episode)
        arrays[keys.STEP].append(step)
        scene = [(c, r, col) for c, r, col, _ in spheres]
        for ci, cam in enumerate(cameras):
            base = eyes_base[ci % len(eyes_base)]
            if base is None:  # wrist camera: above the target, looking down
                eye = target[0] + np.array([0.05, 0.0, 0.35]) + rng.normal(0, 0.01, 3)
            else:
                eye = base + rng.normal(0, 0.01, 3)
            ext = _look_at(eye, np.array([centre[0], centre[1], 0.05]) if base is not None else target[0])
            rgb, depth = _render(eye, ext, intr, h, w, scene, table_z, rng)
            cam_arrays[cam][keys.RGB].append(rgb)
            cam_arrays[cam][keys.DEPTH].append(depth)
            cam_arrays[cam][keys.INTRINSIC].append(intr.astype(np.float32))
            cam_arrays[cam][keys.EXTRINSIC].append(ext.astype(np.float32))
    rot_bins = act.quat_to_bins(np.stack(arrays[keys.ACTION_QUAT]).astype(np.float64))
    tmp = interrupt.scratch(out / f".{keys.SAMPLES_FILE}.tmp-{os.getpid()}")
    str_dt = h5py.string_dtype("utf-8")
    with h5py.File(tmp, "w") as f:
        for cam in cameras:
            for field, vals in cam_arrays[cam].items():
                f.create_dataset(keys.obs_key(cam, field), data=np.stack(vals))
        f.create_dataset(keys.PROPRIO, data=np.stack(arrays[keys.PROPRIO]))
        f.create_dataset(keys.ACTION_POS, data=np.stack(arrays[keys.ACTION_POS]))
        f.create_dataset(keys.ACTION_QUAT, data=np.stack(arrays[keys.ACTION_QUAT]))
        f.create_dataset(keys.GROUND_POS, data=np.stack(arrays[keys.GROUND_POS]))
        f.create_dataset(keys.ACTION_ROT_BINS, data=rot_bins.astype(np.int64))
        for k in (keys.ACTION_OPEN, keys.ACTION_IGNORE_COLLISIONS, keys.EPISODE_ID, keys.SEED, keys.STEP):
            f.create_dataset(k, data=np.asarray(arrays[k], np.int64))
        for k in (keys.INSTRUCTION, keys.TARGET_ATTRIBUTE):
            f.create_dataset(k, data=np.asarray(arrays[k], dtype=object), dtype=str_dt)
        f.attrs[keys.ATTR_ENV_ID] = env_id
        f.attrs[keys.ATTR_CAMERAS] = list(cameras)
        f.attrs[keys.ATTR_CAMERA_SIZE] = [h, w]
    interrupt.commit(tmp, out / keys.SAMPLES_FILE)
    meta = {
        "env_id": env_id,
        "num_samples": num_samples,
        "cameras": list(cameras),
        "camera_size": [h, w],
        "num_episodes": episode + 1,
        "synthetic": True,
        "keyframes_per_episode": keyframes_per_episode,
    }
    (out / keys.META_FILE).write_text(json.dumps(meta, indent=2))
    return out


def synthetic_batch(
    cfg: RunConfig,
    spec: BatchNeeds,
    batch_size: int,
    *,
    seed: int = 0,
    image_hw: tuple[int, int] = (128, 128),
) -> dict[str, Any]:
    """A batch of the dataset's shapes with random content and a real FPS / ball-query plan.

    Points lie on random planes and spheres inside the workspace (so ball queries see
    realistic neighbourhoods); dense maps have the encoder's channels and map size.
    """
    from sgr.nn.encoders import encoder_class

    g = torch.Generator().manual_seed(seed)
    n, k = cfg.data.num_points, len(cfg.data.cameras or SYNTHETIC_CAMERAS)
    bd = torch.tensor(cfg.model.bounds)
    lo, hi = bd[:3], bd[3:]
    # half the points on the table plane, half on spheres
    table = lo + torch.rand(batch_size, n // 2, 3, generator=g) * (hi - lo)
    table[..., 2] = lo[2] + 0.02
    m = n - n // 2
    dirs = torch.randn(batch_size, m, 3, generator=g)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    centres = lo + 0.2 + torch.rand(batch_size, 4, 3, generator=g) * (hi - lo - 0.4)
    which = torch.randint(0, 4, (batch_size, m), generator=g)
    sph = torch.gather(centres, 1, which[..., None].expand(-1, -1, 3)) + 0.08 * dirs
    points = torch.cat([table, sph], 1)
    h, w = image_hw
    batch: dict[str, Any] = {
        keys.B_POINTS: points,
        keys.B_COLORS: torch.rand(batch_size, n, 3, generator=g) * 2 - 1,
        keys.B_PIXELS: torch.stack(
            [
                torch.randint(0, k, (batch_size, n), generator=g),
                torch.randint(0, h, (batch_size, n), generator=g),
                torch.randint(0, w, (batch_size, n), generator=g),
            ],
            -1,
        ),
        keys.B_PROPRIO: torch.rand(batch_size, keys.PROPRIO_DIM, generator=g),
        keys.B_ACT_POS: lo + torch.rand(batch_size, 3, generator=g) * (hi - lo),
        keys.B_GROUND_POS: centres[:, 0].clone(),
        keys.B_ACT_ROT_BINS: torch.randint(0, keys.ROT_BINS, (batch_size, 3), generator=g),
        keys.B_ACT_OPEN: torch.randint(0, 2, (batch_size,), generator=g),
        keys.B_ACT_COLLIDE: torch.randint(0, 2, (batch_size,), generator=g),
        keys.B_INSTRUCTION: ["reach the red ball"] * batch_size,
        keys.B_TASK_ID: torch.zeros(batch_size, dtype=torch.long),
        keys.B_IMAGE_HW: image_hw,
    }
    enc = encoder_class(cfg.model.encoder.name)
    if spec.image_features:
        fh, fw = enc.feature_hw(cfg.model.encoder.image_size)
        batch[keys.B_IMAGE_FEATS] = torch.randn(
            batch_size, k, enc.dense_dim(cfg.model.language), fh, fw, generator=g
        ).abs()
    if cfg.model.language and (spec.image_features or spec.points):
        # the sentence embeddings a training batch carries from its feature or text cache
        # (a method without image features reads them from the text cache: pointnext-lfs)
        batch[keys.B_TEXT_EMB] = torch.nn.functional.normalize(
            torch.randn(batch_size, enc.text_dim, generator=g), dim=-1
        )
    if spec.images:
        batch[keys.B_RGB] = torch.randint(0, 256, (batch_size, k, h, w, 3), generator=g, dtype=torch.uint8)
        batch["depth"] = 0.5 + torch.rand(batch_size, k, h, w, generator=g)
        batch["intrinsic_cv"] = (
            torch.tensor([[w * 0.9, 0, w / 2], [0, h * 0.9, h / 2], [0, 0, 1.0]]).expand(batch_size, k, 3, 3).clone()
        )
        batch["extrinsic_cv"] = (
            torch.cat([torch.eye(3), torch.tensor([[0.0], [0.0], [1.0]])], 1).expand(batch_size, k, 3, 4).clone()
        )
    if spec.points:
        centre, scale = pointcloud.bounds_centre_scale(cfg.model.bounds)
        batch.update(build_plan((points - centre) / scale, cfg.model.point_net()))
    return batch
