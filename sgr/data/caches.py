"""The caches written once beside a dataset: cropped and resampled points with their sampling plan,
and the frozen encoder's features (see :mod:`sgr.data`)."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Callable, Sequence

import h5py
import numpy as np
import torch

from sgr.config import RunConfig
from sgr.data import keys, pointcloud
from sgr.data.files import DatasetError, check_dataset_dir, read_strings
from sgr.data.needs import BatchNeeds
from sgr.nn.pointnext import build_plan
from sgr.utils import interrupt
from sgr.utils.phases import phase

CACHE_VERSION = 1


def _file_identity(path: Path) -> str:
    st = path.stat()
    return f"{st.st_size}:{int(st.st_mtime_ns)}"


def _digest(obj: Any) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def point_cache_path(ds: Path, cfg: RunConfig) -> Path:
    """The cropped, resampled points and the neighbourhood plan of ``ds`` under ``cfg``. The key names
    what the file holds: the plan of the subsampling stages only (their index, size and radius), so
    networks that differ elsewhere (``pointnext-lfs``'s global stage, which ``sgrv2`` has not) share it."""
    pn = cfg.model.point_net()
    sizes, radii = pn.stage_sizes(cfg.data.num_points), pn.radii()
    key = {
        "v": CACHE_VERSION,
        "samples": _file_identity(ds / keys.SAMPLES_FILE),
        "cams": list(cfg.data.cameras),
        "n": cfg.data.num_points,
        "ratio": cfg.data.candidates_ratio,
        "r": cfg.data.resamples,
        "seed": cfg.data.seed,
        "bounds": list(cfg.model.bounds),
        "plan": [[s, sizes[s], radii[s]] for s in pn.down_stages()],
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
    if cfg.train.precision != "fp32":  # features as the policy computes them when it acts (fp32 keys unchanged)
        key["precision"] = cfg.train.precision
    prefix = keys.FEATURE_CACHE_PREFIX if dense else keys.TEXT_CACHE_PREFIX
    return ds / f"{prefix}-{e.name}-{_digest(key)}.h5"


def _index_dtype(n: int) -> type:
    return np.int16 if n <= np.iinfo(np.int16).max else np.int32


def build_point_cache(ds: Path, cfg: RunConfig, out: Path, progress: bool = False, chunk: int = 8) -> Path:
    """Crop, FPS-resample (R draws) and plan every sample of ``ds`` into ``out``."""
    from tqdm import tqdm

    n, r = cfg.data.num_points, cfg.data.resamples
    pn = cfg.model.point_net()
    centre, scale = pointcloud.bounds_centre_scale(cfg.model.bounds)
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
            views = keys.stack_cameras(lambda k, a=a, e=e: src[k][a:e], cfg.data.cameras, axis=1)  # (b, K, ...)
            depth, rgb = views[keys.DEPTH], views[keys.RGB]
            intr, extr = views[keys.INTRINSIC], views[keys.EXTRINSIC]
            xyz_l, rgb_l, pix_l = [], [], []
            for i in range(e - a):
                xyz_i, rgb_i, pix_i = pointcloud.observation_points(
                    torch.from_numpy(depth[i]),
                    torch.from_numpy(intr[i]),
                    torch.from_numpy(extr[i]),
                    torch.from_numpy(rgb[i]),
                    cfg.model.bounds,
                    n,
                    candidates_ratio=cfg.data.candidates_ratio,
                    num_draws=r,
                    seed=pointcloud.resample_seed(cfg.data.seed, a + i),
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

    from sgr.nn.precision import autocast

    lang = cfg.model.language or not dense
    cams = cfg.data.cameras
    tmp = interrupt.scratch(out.with_name(f".{out.name}.tmp-{os.getpid()}"))
    dev = encoder.mean.device
    # in the run's precision: the features a policy computes itself when it acts come from its
    # encoder under the same autocast (KeyframePolicy.encode_amp); bf16 also builds it faster
    amp = autocast(dev.type, cfg.train.precision)
    with h5py.File(ds / keys.SAMPLES_FILE, "r") as src, h5py.File(tmp, "w") as dst, amp:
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
            disable=not progress or not dense,  # the instructions alone: no bar of nothing
            leave=False,
        ):
            e = min(a + chunk, s_total)
            rgb = keys.stack_cameras(lambda k, a=a, e=e: src[k][a:e], cams, (keys.RGB,), axis=1)[
                keys.RGB
            ]  # (b, K, H, W, 3)
            imgs = torch.from_numpy(rgb.reshape(-1, *rgb.shape[2:])).to(dev)
            d = encoder.dense(imgs, grounded=lang).cpu()
            if d.shape[-2:] != (fh, fw):
                raise RuntimeError(f"encoder {encoder.name} gave a {tuple(d.shape[-2:])} map, expected {(fh, fw)}")
            maps[a:e] = d.view(e - a, len(cams), c, fh, fw).numpy().astype(np.float16)
        instr = read_strings(src[keys.INSTRUCTION]) if keys.INSTRUCTION in src else [""] * s_total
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
    spec: BatchNeeds,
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
            if build:
                _drop_if_unreadable(pc, "point")
            if not pc.exists():
                if not build:
                    raise DatasetError(f"point cache {pc} is missing")
                with phase("point cache"):
                    build_point_cache(ds, cfg, pc, progress=progress)
            entry["points"] = pc
        if spec.image_features:
            fc = feature_cache_path(ds, cfg)
            if build:
                _drop_if_unreadable(fc, "feature")
            if not fc.exists():
                if not build:
                    raise DatasetError(f"feature cache {fc} is missing")
                with phase("feature cache"):
                    if encoder is None:
                        encoder = encoder_factory()
                    build_feature_cache(ds, cfg, fc, encoder, progress=progress)
            entry["features"] = fc
        elif cfg.model.language:  # the instruction without image features: sentence embeddings only
            tc = feature_cache_path(ds, cfg, dense=False)
            if build:
                _drop_if_unreadable(tc, "text")
            if not tc.exists():
                if not build:
                    raise DatasetError(f"text cache {tc} is missing")
                with phase("feature cache"):
                    if encoder is None:
                        encoder = encoder_factory()
                    build_feature_cache(ds, cfg, tc, encoder, progress=progress, dense=False)
            entry["text"] = tc
        out.append(entry)
    return out


def _drop_if_unreadable(path: Path, kind: str) -> None:
    """Delete a cache file that does not read as a finished cache (truncated by a full disk, garbage,
    an interrupted copy), with one line on stderr, so that it is built again once."""
    import sys

    if not path.exists():
        return
    try:
        with h5py.File(path, "r") as f:
            ok = bool(f.attrs.get("complete", False)) and len(f.keys()) > 0
            for name in f:  # touch the last row of every array: a truncated file fails here
                if isinstance(f[name], h5py.Dataset) and f[name].shape and f[name].shape[0]:
                    f[name][-1]
    except (OSError, ValueError, KeyError):
        ok = False
    if not ok:
        print(
            f"sgr.train: the {kind} cache {path} is unreadable or unfinished (truncated or overwritten); "
            "building it again",
            file=sys.stderr,
        )
        path.unlink()


def cached_sentences(caches: Sequence[dict[str, Path | None]]) -> dict[str, np.ndarray]:
    """Every instruction of the datasets with the frozen text encoder's embedding that training
    reads (``(D,)`` float32 each), from the feature or text caches; {} where none holds embeddings."""
    out: dict[str, np.ndarray] = {}
    for c in caches:
        for kind in ("features", "text"):
            if c.get(kind) is None:
                continue
            with h5py.File(c[kind], "r") as f:
                if "text" in f and "texts" in f:
                    out.update(zip(read_strings(f["texts"]), np.asarray(f["text"], np.float32)))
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
