"""Datasets of keyframe samples, their caches, augmentation, sampling and a synthetic-data writer.

A dataset directory ``DS`` holds ``samples.h5`` and ``meta.json`` (schema in
:mod:`sgr.keys`). Training reads two caches written beside them once:

* ``DS/points-<hash>.h5``: for every sample, ``R`` resamplings of the cropped point
  cloud (``N`` points: world xyz, colour, source pixel) with the FPS and ball-query
  indices of every stage of the point network. Depends on the cameras, workspace
  bounds, N, R, the seed and the point network's strides/radii/neighbours.
* ``DS/features-<encoder>-<hash>.h5``: the frozen encoder's dense maps of every
  camera image (float16) and the sentence embedding of every distinct instruction.
  Depends on the encoder, its weights, input size and grounding mode.

Both are written to a temporary name and renamed; they are rebuilt when their key
changes. A step then only reads, augments and gathers.

Augmentation (training): the SE(3) perturbation (translation +-0.125 m per axis, yaw
+-45 degrees in 5 degree steps about the keyframe position, as the official code) moves
points and action together and keeps
the FPS / ball-query indices valid (it is rigid); colour drop zeroes a sample's
colours; resampling picks one of the R cached FPS resamplings.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from sgr import action as act
from sgr import geometry, interrupt, keys
from sgr.config import RunConfig
from sgr.geometric import build_plan, transpose_order
from sgr.methods import MethodSpec

CACHE_VERSION = 1


class DatasetError(RuntimeError):
    """A dataset is missing or malformed; the message is one line."""


# =========================================================================== dataset files
def check_dataset_dir(path: str | os.PathLike) -> Path:
    """The dataset directory as a Path, or :class:`DatasetError` naming what is missing."""
    p = Path(path)
    if not p.is_dir():
        raise DatasetError(f"dataset directory {p} does not exist")
    if not (p / keys.SAMPLES_FILE).is_file():
        raise DatasetError(f"dataset {p} has no {keys.SAMPLES_FILE}")
    if not (p / keys.META_FILE).is_file():
        raise DatasetError(f"dataset {p} has no {keys.META_FILE}")
    try:
        with h5py.File(p / keys.SAMPLES_FILE, "r") as f:
            if keys.ACTION_POS not in f:
                raise DatasetError(f"dataset {p}/{keys.SAMPLES_FILE} has no {keys.ACTION_POS}")
    except OSError as e:
        raise DatasetError(f"dataset {p}/{keys.SAMPLES_FILE} cannot be read: {e}") from e
    return p


def _str_list(ds: h5py.Dataset) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in ds[()]]


@dataclass
class DatasetInfo:
    """What the trainer needs to know about one dataset without loading it."""

    path: Path
    num_samples: int
    cameras: list[str]
    camera_size: tuple[int, int]
    env_id: str
    distinct_instructions: int
    has_target_attributes: bool
    workspace_bounds: tuple[float, ...] | None = None
    """``meta.json``'s optional ``workspace_bounds`` (x0, y0, z0, x1, y1, z1)."""


def dataset_info(path: str | os.PathLike) -> DatasetInfo:
    p = check_dataset_dir(path)
    with h5py.File(p / keys.SAMPLES_FILE, "r") as f:
        n = int(f[keys.ACTION_POS].shape[0])
        cams = [c.decode() if isinstance(c, bytes) else str(c) for c in f.attrs.get(keys.ATTR_CAMERAS, [])]
        size = tuple(int(v) for v in f.attrs.get(keys.ATTR_CAMERA_SIZE, (0, 0)))
        env_id = str(f.attrs.get(keys.ATTR_ENV_ID, ""))
        instr = _str_list(f[keys.INSTRUCTION]) if keys.INSTRUCTION in f else [""]
        attrs = _str_list(f[keys.TARGET_ATTRIBUTE]) if keys.TARGET_ATTRIBUTE in f else []
    try:
        meta = json.loads((p / keys.META_FILE).read_text())
    except (OSError, ValueError) as e:
        raise DatasetError(f"dataset {p}/{keys.META_FILE} is not valid JSON: {e}") from e
    wb = meta.get("workspace_bounds") if isinstance(meta, dict) else None
    if wb is not None and (not isinstance(wb, list) or len(wb) != 6):
        raise DatasetError(f"dataset {p}/{keys.META_FILE}: workspace_bounds must be 6 numbers, got {wb!r}")
    return DatasetInfo(
        p,
        n,
        cams,
        (size[0], size[-1]) if size else (0, 0),
        env_id,
        len(set(instr)),
        any(a.strip() for a in attrs),
        tuple(float(v) for v in wb) if wb else None,
    )


# =========================================================================== synthetic data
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
    cameras: Sequence[str] = keys.DEFAULT_CAMERAS,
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
        path: dataset directory (created). num_samples: S. cameras: names (four by default).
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


# =========================================================================== caches
def _file_identity(path: Path) -> str:
    st = path.stat()
    return f"{st.st_size}:{int(st.st_mtime_ns)}"


def _digest(obj: Any) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def point_cache_path(ds: Path, cfg: RunConfig) -> Path:
    pn = cfg.model.point_net()
    key = {
        "v": CACHE_VERSION,
        "samples": _file_identity(ds / keys.SAMPLES_FILE),
        "cams": list(cfg.data.cameras),
        "n": cfg.data.num_points,
        "ratio": cfg.data.candidates_ratio,
        "r": cfg.data.resamples,
        "seed": cfg.data.seed,
        "bounds": list(cfg.model.bounds),
        "strides": list(pn.strides),
        "radii": pn.radii(),
        "k": pn.nsample,
    }
    return ds / f"{keys.POINT_CACHE_PREFIX}-{_digest(key)}.h5"


def feature_cache_path(ds: Path, cfg: RunConfig, dense: bool = True) -> Path:
    """The frozen encoder's cache: dense maps and sentence embeddings, or (``dense=False``, for
    methods that take the instruction but no image features) the sentence embeddings alone."""
    e = cfg.model.encoder
    weights = os.path.abspath(e.clip_weights) if e.clip_weights else None
    key = {
        "v": CACHE_VERSION,
        "samples": _file_identity(ds / keys.SAMPLES_FILE),
        "cams": list(cfg.data.cameras),
        "enc": e.name,
        "size": e.image_size,
        "weights": weights,
        "grounded": cfg.model.language,
    }
    if not dense:
        key = {
            "v": CACHE_VERSION,
            "samples": key["samples"],
            "enc": e.name,
            "weights": weights,
            "text_only": True,
        }
    prefix = keys.FEATURE_CACHE_PREFIX if dense else keys.TEXT_CACHE_PREFIX
    return ds / f"{prefix}-{e.name}-{_digest(key)}.h5"


def _index_dtype(n: int) -> type:
    return np.int16 if n <= np.iinfo(np.int16).max else np.int32


def build_point_cache(ds: Path, cfg: RunConfig, out: Path, progress: bool = False, chunk: int = 8) -> Path:
    """Crop, FPS-resample (R draws) and plan every sample of ``ds`` into ``out``."""
    from tqdm import tqdm

    n, r = cfg.data.num_points, cfg.data.resamples
    pn = cfg.model.point_net()
    centre, scale = geometry.bounds_centre_scale(cfg.model.bounds)
    sizes = pn.stage_sizes(n)
    downs = pn.down_stages()
    tmp = interrupt.scratch(out.with_name(f".{out.name}.tmp-{os.getpid()}"))
    with h5py.File(ds / keys.SAMPLES_FILE, "r") as src, h5py.File(tmp, "w") as dst:
        s_total = int(src[keys.ACTION_POS].shape[0])
        missing = [c for c in cfg.data.cameras if keys.obs_key(c, keys.DEPTH) not in src]
        if missing:
            raise DatasetError(f"dataset {ds} has no camera(s) {missing}; it has {sorted(src[keys.OBS].keys())}")
        h, w = src[keys.obs_key(cfg.data.cameras[0], keys.DEPTH)].shape[1:3]
        dst.create_dataset("xyz", (s_total, r, n, 3), np.float32)
        dst.create_dataset("rgb", (s_total, r, n, 3), np.uint8)
        dst.create_dataset("pix", (s_total, r, n, 3), np.int16)
        for s in downs:
            m_prev = sizes[s - 1]
            dt = _index_dtype(m_prev)
            dst.create_dataset(keys.fps_key(s), (s_total, r, sizes[s]), dt)
            dst.create_dataset(keys.nbr_key(s), (s_total, r, sizes[s], pn.nsample), dt)
        dst.attrs["image_hw"] = [h, w]
        dst.attrs["num_points"] = n
        it = range(0, s_total, chunk)
        for a in tqdm(it, desc=f"points {ds.name}", disable=not progress, leave=False):
            e = min(a + chunk, s_total)
            depth = np.stack([src[keys.obs_key(c, keys.DEPTH)][a:e] for c in cfg.data.cameras], 1)
            rgb = np.stack([src[keys.obs_key(c, keys.RGB)][a:e] for c in cfg.data.cameras], 1)
            intr = np.stack([src[keys.obs_key(c, keys.INTRINSIC)][a:e] for c in cfg.data.cameras], 1)
            extr = np.stack([src[keys.obs_key(c, keys.EXTRINSIC)][a:e] for c in cfg.data.cameras], 1)
            xyz_l, rgb_l, pix_l = [], [], []
            for i in range(e - a):
                xyz_i, rgb_i, pix_i = geometry.observation_points(
                    torch.from_numpy(depth[i]),
                    torch.from_numpy(intr[i]),
                    torch.from_numpy(extr[i]),
                    torch.from_numpy(rgb[i]),
                    cfg.model.bounds,
                    n,
                    candidates_ratio=cfg.data.candidates_ratio,
                    num_draws=r,
                    seed=geometry.resample_seed(cfg.data.seed, a + i),
                )
                xyz_l.append(xyz_i.numpy())
                pix_l.append(pix_i.numpy().astype(np.int16))
                rgb_l.append(rgb_i.numpy())
            xyz = np.stack(xyz_l)
            flat = torch.from_numpy(xyz).reshape(-1, n, 3)
            plan = build_plan((flat - centre) / scale, pn)
            dst["xyz"][a:e] = xyz
            dst["rgb"][a:e] = np.stack(rgb_l)
            dst["pix"][a:e] = np.stack(pix_l)
            for s in downs:
                for key in (keys.fps_key(s), keys.nbr_key(s)):
                    v = plan[key].numpy()
                    dst[key][a:e] = v.reshape(e - a, r, *v.shape[1:]).astype(dst[key].dtype)
        dst.attrs["complete"] = True
    interrupt.commit(tmp, out)
    return out


def build_feature_cache(
    ds: Path,
    cfg: RunConfig,
    out: Path,
    encoder: Any,
    progress: bool = False,
    chunk: int = 4,
    dense: bool = True,
) -> Path:
    """Dense maps of every camera image (float16) and instruction embeddings of ``ds`` into ``out``
    (``dense=False``: the instruction embeddings only)."""
    from tqdm import tqdm

    lang = cfg.model.language or not dense
    cams = cfg.data.cameras
    tmp = interrupt.scratch(out.with_name(f".{out.name}.tmp-{os.getpid()}"))
    dev = encoder.mean.device
    with h5py.File(ds / keys.SAMPLES_FILE, "r") as src, h5py.File(tmp, "w") as dst:
        s_total = int(src[keys.ACTION_POS].shape[0])
        c = encoder.dense_dim(lang)
        fh, fw = encoder.feature_hw(encoder.image_size)
        if dense:
            maps = dst.create_dataset(
                "dense", (s_total, len(cams), c, fh, fw), np.float16, chunks=(1, len(cams), c, fh, fw)
            )
        for a in tqdm(
            range(0, s_total if dense else 0, chunk),
            desc=f"features {ds.name}",
            disable=not progress,
            leave=False,
        ):
            e = min(a + chunk, s_total)
            rgb = np.stack([src[keys.obs_key(cam, keys.RGB)][a:e] for cam in cams], 1)  # (b, K, H, W, 3)
            imgs = torch.from_numpy(rgb.reshape(-1, *rgb.shape[2:])).to(dev)
            d = encoder.dense(imgs, grounded=lang).cpu()
            if d.shape[-2:] != (fh, fw):
                raise RuntimeError(f"encoder {encoder.name} gave a {tuple(d.shape[-2:])} map, expected {(fh, fw)}")
            maps[a:e] = d.view(e - a, len(cams), c, fh, fw).numpy().astype(np.float16)
        instr = _str_list(src[keys.INSTRUCTION]) if keys.INSTRUCTION in src else [""] * s_total
        uniq = sorted(set(instr))
        lookup = {t: i for i, t in enumerate(uniq)}
        dst.create_dataset("text_index", data=np.asarray([lookup[t] for t in instr], np.int32))
        dst.create_dataset("texts", data=np.asarray(uniq, dtype=object), dtype=h5py.string_dtype("utf-8"))
        if lang:
            dst.create_dataset("text", data=encoder.encode_text(uniq).cpu().numpy().astype(np.float32))
        dst.attrs["fingerprint"] = encoder.fingerprint()
        dst.attrs["encoder"] = encoder.name
        dst.attrs["complete"] = True
    interrupt.commit(tmp, out)
    return out


def ensure_caches(
    datasets: Sequence[str | os.PathLike],
    cfg: RunConfig,
    spec: MethodSpec,
    encoder_factory: Callable[[], Any],
    *,
    build: bool = True,
    progress: bool = False,
) -> list[dict[str, Path | None]]:
    """The cache paths of every dataset, building missing caches when ``build``.

    ``encoder_factory`` is called (once) only when a feature cache is missing. With
    ``build=False`` (non-zero DDP ranks after the barrier) missing caches are an error.
    """
    encoder = None
    out = []
    for d in datasets:
        ds = check_dataset_dir(d)
        entry: dict[str, Path | None] = {"points": None, "features": None, "text": None}
        if spec.points:
            pc = point_cache_path(ds, cfg)
            if not pc.exists():
                if not build:
                    raise DatasetError(f"point cache {pc} is missing")
                build_point_cache(ds, cfg, pc, progress=progress)
            entry["points"] = pc
        if spec.image_features:
            fc = feature_cache_path(ds, cfg)
            if not fc.exists():
                if not build:
                    raise DatasetError(f"feature cache {fc} is missing")
                if encoder is None:
                    encoder = encoder_factory()
                build_feature_cache(ds, cfg, fc, encoder, progress=progress)
            entry["features"] = fc
        elif cfg.model.language:  # the instruction without image features: sentence embeddings only
            tc = feature_cache_path(ds, cfg, dense=False)
            if not tc.exists():
                if not build:
                    raise DatasetError(f"text cache {tc} is missing")
                if encoder is None:
                    encoder = encoder_factory()
                build_feature_cache(ds, cfg, tc, encoder, progress=progress, dense=False)
            entry["text"] = tc
        out.append(entry)
    return out


def cache_fingerprint(caches: Sequence[dict[str, Path | None]]) -> str:
    """The encoder fingerprint shared by the feature caches ('' if none); differing ones are an error."""
    prints = set()
    for c in caches:
        for kind in ("features", "text"):
            if c.get(kind) is not None:
                with h5py.File(c[kind], "r") as f:
                    prints.add(str(f.attrs["fingerprint"]))
    if len(prints) > 1:
        raise DatasetError(f"feature caches were made with different encoder weights: {sorted(prints)}")
    return prints.pop() if prints else ""


# =========================================================================== augmentation
def se3_perturbation(
    rng: np.random.Generator, translation: float, yaw_deg: float, yaw_step_deg: float = 0.0
) -> tuple[np.ndarray, float]:
    """Random (shift (3,), yaw radians): shift uniform in +-translation per axis, yaw uniform in
    +-yaw_deg, rounded to a multiple of ``yaw_step_deg`` when that is > 0 (official SGR: 5 degrees,
    the rotation bins' resolution, so the rotated label stays on the bin grid)."""
    shift = rng.uniform(-translation, translation, 3) if translation > 0 else np.zeros(3)
    yaw = float(rng.uniform(-yaw_deg, yaw_deg)) if yaw_deg > 0 else 0.0
    if yaw_step_deg > 0:
        yaw = round(yaw / yaw_step_deg) * yaw_step_deg
    return shift, math.radians(yaw)


def apply_se3(
    points: np.ndarray, pos: np.ndarray, quat: np.ndarray, shift: np.ndarray, yaw: float, centre: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotate by ``yaw`` about the vertical axis through ``centre``, then shift: points (N, 3), pos (3,), quat (4,)."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p2 = (points - centre) @ rot.T + centre + shift
    pos2 = (pos - centre) @ rot.T + centre + shift
    qz = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    quat2 = act.quat_normalize(act.quat_multiply(qz, np.asarray(quat, np.float64)))
    return p2.astype(np.float32), pos2.astype(np.float32), np.asarray(quat2, np.float32)


# =========================================================================== dataset
class SGRDataset(Dataset):
    """Keyframe samples of one or more datasets, with cached points/features and augmentation.

    Items are addressed as ``(global_index, seed)`` (see :class:`StepSampler`); the seed
    drives that item's augmentation, so a run's data stream is a pure function of the
    run seed and the step, which makes resuming exact.

    Args:
        datasets: dataset directories (task id = position).
        caches: :func:`ensure_caches` output for them.
        cfg: run configuration. spec: the method's data needs. training: augment.
    """

    def __init__(
        self,
        datasets: Sequence[str | os.PathLike],
        caches: Sequence[dict[str, Path | None]],
        cfg: RunConfig,
        spec: MethodSpec,
        training: bool = True,
    ) -> None:
        self.cfg, self.spec, self.training = cfg, spec, training
        self.paths = [check_dataset_dir(d) for d in datasets]
        self.caches = list(caches)
        self.sizes: list[int] = []
        self.meta: list[dict[str, np.ndarray]] = []
        self.instructions: list[list[str]] = []
        for p in self.paths:
            with h5py.File(p / keys.SAMPLES_FILE, "r") as f:
                m = {
                    k: f[k][()]
                    for k in (
                        keys.PROPRIO,
                        keys.ACTION_POS,
                        keys.ACTION_QUAT,
                        keys.ACTION_OPEN,
                        keys.ACTION_IGNORE_COLLISIONS,
                    )
                }
                self.instructions.append(
                    _str_list(f[keys.INSTRUCTION]) if keys.INSTRUCTION in f else [""] * len(m[keys.ACTION_POS])
                )
            self.meta.append(m)
            self.sizes.append(len(m[keys.ACTION_POS]))
        self.offsets = np.cumsum([0] + self.sizes)
        self._files: dict[tuple[int, str], h5py.File] = {}
        self._pid = -1
        self.image_hw = (0, 0)
        for c in self.caches:
            if c.get("points") is not None:
                with h5py.File(c["points"], "r") as f:
                    self.image_hw = tuple(int(v) for v in f.attrs["image_hw"])
                break
        if self.image_hw == (0, 0):
            with h5py.File(self.paths[0] / keys.SAMPLES_FILE, "r") as f:
                self.image_hw = tuple(f[keys.obs_key(cfg.data.cameras[0], keys.RGB)].shape[1:3])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def locate(self, gidx: int) -> tuple[int, int]:
        d = int(np.searchsorted(self.offsets, gidx, side="right") - 1)
        return d, int(gidx - self.offsets[d])

    def _file(self, d: int, kind: str) -> h5py.File:
        if self._pid != os.getpid():  # fresh handles in every worker process
            self._files, self._pid = {}, os.getpid()
        key = (d, kind)
        if key not in self._files:
            path = self.paths[d] / keys.SAMPLES_FILE if kind == "samples" else self.caches[d][kind]
            self._files[key] = h5py.File(path, "r")
        return self._files[key]

    def proprio_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std (4,) of the proprioception over all datasets."""
        z = np.concatenate([m[keys.PROPRIO] for m in self.meta]).astype(np.float64)
        return z.mean(0).astype(np.float32), z.std(0).astype(np.float32)

    def __getitem__(self, item: tuple[int, int] | int) -> dict[str, Any]:
        gidx, seed = item if isinstance(item, tuple) else (int(item), int(item))
        d, i = self.locate(gidx)
        rng = np.random.default_rng(seed)
        aug = self.cfg.augment
        meta = self.meta[d]
        pos = meta[keys.ACTION_POS][i].astype(np.float32)
        quat = meta[keys.ACTION_QUAT][i].astype(np.float32)
        out: dict[str, Any] = {
            keys.B_PROPRIO: torch.from_numpy(meta[keys.PROPRIO][i].astype(np.float32)),
            keys.B_ACT_OPEN: int(meta[keys.ACTION_OPEN][i]),
            keys.B_ACT_COLLIDE: int(meta[keys.ACTION_IGNORE_COLLISIONS][i]),
            keys.B_INSTRUCTION: self.instructions[d][i],
            keys.B_TASK_ID: d,
        }
        if self.spec.points:
            pc = self._file(d, "points")
            r = int(rng.integers(self.cfg.data.resamples)) if (self.training and aug.resample) else 0
            xyz = pc["xyz"][i, r]
            colors = geometry.colors_to_unit(torch.from_numpy(pc["rgb"][i, r])).numpy()
            out[keys.B_PIXELS] = torch.from_numpy(pc["pix"][i, r].astype(np.int64))
            for s in self.cfg.model.point_net().down_stages():
                out[keys.fps_key(s)] = torch.from_numpy(pc[keys.fps_key(s)][i, r].astype(np.int64))
                nbr = torch.from_numpy(pc[keys.nbr_key(s)][i, r].astype(np.int64))
                out[keys.nbr_key(s)] = nbr
                out[keys.order_key(s)] = transpose_order(nbr[None])[0]
            if self.training and aug.se3:
                bounds = np.asarray(self.cfg.model.bounds)
                pivot = pos.astype(np.float64)  # official SGR: rotate about the keyframe position
                for _ in range(10):  # PerAct: keep the perturbed action inside the workspace
                    shift, yaw = se3_perturbation(rng, aug.translation, aug.yaw_deg, aug.yaw_step_deg)
                    xyz2, pos2, quat2 = apply_se3(xyz, pos, quat, shift, yaw, pivot)
                    if np.all(pos2 >= bounds[:3]) and np.all(pos2 <= bounds[3:]):
                        xyz, pos, quat = xyz2, pos2, quat2
                        break
            if self.training and aug.color_drop > 0 and rng.random() < aug.color_drop:
                colors = np.zeros_like(colors)
            out[keys.B_POINTS] = torch.from_numpy(np.ascontiguousarray(xyz, dtype=np.float32))
            out[keys.B_COLORS] = torch.from_numpy(np.ascontiguousarray(colors, dtype=np.float32))
        if self.spec.image_features:
            fc = self._file(d, "features")
            out[keys.B_IMAGE_FEATS] = torch.from_numpy(fc["dense"][i].astype(np.float32))
        if self.cfg.model.language and (self.spec.image_features or self.caches[d].get("text") is not None):
            fc = self._file(d, "features" if self.spec.image_features else "text")
            out[keys.B_TEXT_EMB] = torch.from_numpy(fc["text"][int(fc["text_index"][i])])
        if self.spec.images:
            f = self._file(d, "samples")
            cams = self.cfg.data.cameras
            out[keys.B_RGB] = torch.from_numpy(np.stack([f[keys.obs_key(c, keys.RGB)][i] for c in cams]))
            out["depth"] = torch.from_numpy(np.stack([f[keys.obs_key(c, keys.DEPTH)][i] for c in cams]))
            out["intrinsic_cv"] = torch.from_numpy(np.stack([f[keys.obs_key(c, keys.INTRINSIC)][i] for c in cams]))
            out["extrinsic_cv"] = torch.from_numpy(np.stack([f[keys.obs_key(c, keys.EXTRINSIC)][i] for c in cams]))
        out[keys.B_ACT_POS] = torch.from_numpy(np.asarray(pos, np.float32))
        out[keys.B_ACT_ROT_BINS] = torch.from_numpy(
            np.asarray(act.quat_to_bins(np.asarray(quat, np.float64)), np.int64)
        )
        out[keys.B_IMAGE_HW] = self.image_hw
        return out


def collate(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack a list of :class:`SGRDataset` items into a batch (strings stay lists)."""
    batch: dict[str, Any] = {}
    for k in items[0]:
        vals = [it[k] for it in items]
        if k == keys.B_IMAGE_HW:
            batch[k] = vals[0]
        elif isinstance(vals[0], torch.Tensor):
            batch[k] = torch.stack(vals)
        elif isinstance(vals[0], str):
            batch[k] = vals
        else:
            batch[k] = torch.as_tensor(vals)
    return batch


# =========================================================================== sampling
class StepSampler:
    """Batch sampler whose batch at step t is a pure function of (seed, t, rank).

    Multi-task runs sample task-balanced (a uniform task, then a uniform sample of
    it); single-task runs sample uniformly. Yields ``batch_size`` ``(global_index,
    item_seed)`` pairs per step, from ``start_step`` to ``total_steps``.
    """

    def __init__(
        self,
        sizes: Sequence[int],
        batch_size: int,
        seed: int,
        start_step: int,
        total_steps: int,
        rank: int = 0,
        world_size: int = 1,
        balanced: bool | None = None,
    ) -> None:
        if any(s <= 0 for s in sizes):
            raise DatasetError(f"every dataset needs samples, sizes are {list(sizes)}")
        self.sizes = list(sizes)
        self.offsets = np.cumsum([0] + self.sizes)
        self.batch_size, self.seed = batch_size, seed
        self.start, self.total = start_step, total_steps
        self.rank, self.world = rank, world_size
        self.balanced = len(self.sizes) > 1 if balanced is None else balanced

    def batch(self, step: int) -> list[tuple[int, int]]:
        rng = np.random.default_rng([self.seed, step, self.rank, 7])
        if self.balanced:
            tasks = rng.integers(len(self.sizes), size=self.batch_size)
            local = (rng.random(self.batch_size) * np.asarray(self.sizes)[tasks]).astype(np.int64)
            gidx = self.offsets[tasks] + local
        else:
            gidx = rng.integers(int(self.offsets[-1]), size=self.batch_size)
        seeds = rng.integers(0, 2**62, size=self.batch_size)
        return [(int(g), int(s)) for g, s in zip(gidx, seeds)]

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        for t in range(self.start, self.total):
            yield self.batch(t)

    def __len__(self) -> int:
        return max(0, self.total - self.start)


# =========================================================================== synthetic batches (bench)
def synthetic_batch(
    cfg: RunConfig,
    spec: MethodSpec,
    batch_size: int,
    *,
    seed: int = 0,
    image_hw: tuple[int, int] = (128, 128),
) -> dict[str, Any]:
    """A batch of the dataset's shapes with random content and a real FPS / ball-query plan.

    Points lie on random planes and spheres inside the workspace (so ball queries see
    realistic neighbourhoods); dense maps have the encoder's channels and map size.
    """
    from sgr.encoders import encoder_class

    g = torch.Generator().manual_seed(seed)
    n, k = cfg.data.num_points, len(cfg.data.cameras)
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
        keys.B_ACT_ROT_BINS: torch.randint(0, keys.ROT_BINS, (batch_size, 3), generator=g),
        keys.B_ACT_OPEN: torch.randint(0, 2, (batch_size,), generator=g),
        keys.B_ACT_COLLIDE: torch.randint(0, 2, (batch_size,), generator=g),
        keys.B_INSTRUCTION: ["reach the red ball"] * batch_size,
        keys.B_TASK_ID: torch.zeros(batch_size, dtype=torch.long),
        keys.B_IMAGE_HW: image_hw,
    }
    if spec.image_features:
        enc = encoder_class(cfg.model.encoder.name)
        fh, fw = enc.feature_hw(cfg.model.encoder.image_size)
        batch[keys.B_IMAGE_FEATS] = torch.randn(
            batch_size, k, enc.dense_dim(cfg.model.language), fh, fw, generator=g
        ).abs()
        if cfg.model.language:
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
        centre, scale = geometry.bounds_centre_scale(cfg.model.bounds)
        batch.update(build_plan((points - centre) / scale, cfg.model.point_net()))
    return batch


__all__ = [
    "DatasetError",
    "SGRDataset",
    "StepSampler",
    "apply_se3",
    "build_feature_cache",
    "build_point_cache",
    "check_dataset_dir",
    "collate",
    "dataset_info",
    "ensure_caches",
    "feature_cache_path",
    "point_cache_path",
    "se3_perturbation",
    "synthetic_batch",
    "write_synthetic_dataset",
]
