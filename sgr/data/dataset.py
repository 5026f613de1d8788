"""The training dataset (cached points and features, augmentation), its collate and the step sampler."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterator, Sequence

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from sgr.config import RunConfig
from sgr.data import action as act
from sgr.data import keys, pointcloud
from sgr.data.augment import apply_se3, se3_perturbation
from sgr.data.files import DatasetError, check_dataset_dir, read_strings
from sgr.data.needs import BatchNeeds

IN_MEMORY_BYTES = 1 << 30
"""a cache file (points, features, text) up to this size is read into memory when a dataset first
needs it; a larger one is read sample by sample"""


def neighbour_order(nbr: np.ndarray) -> torch.Tensor:
    """:func:`sgr.nn.grouped_mlp.transpose_order` of one cloud's (M, k) neighbour indices, as numpy's
    stable sort gives it: a radix sort on the cache's 16-bit indices, about 17 times as fast as
    torch's argsort in the loader (0.04 ms against 0.70 for 512 x 32), the same order exactly."""
    return torch.from_numpy(np.argsort(nbr.reshape(-1), kind="stable").astype(np.int64))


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
        spec: BatchNeeds,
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
                if keys.GROUND_POS in f:
                    m[keys.GROUND_POS] = f[keys.GROUND_POS][()].astype(np.float32)
                self.instructions.append(
                    read_strings(f[keys.INSTRUCTION]) if keys.INSTRUCTION in f else [""] * len(m[keys.ACTION_POS])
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
            if kind != "samples" and Path(path).stat().st_size <= IN_MEMORY_BYTES:
                with h5py.File(path, "r") as f:  # read once: an h5py read costs about 50 us, a sample makes 14
                    self._files[key] = {n: f[n][()] for n in f if isinstance(f[n], h5py.Dataset)}
            else:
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
        ground = meta[keys.GROUND_POS][i] if keys.GROUND_POS in meta else np.full(3, np.nan, np.float32)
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
            colors = pointcloud.colors_to_unit(torch.from_numpy(pc["rgb"][i, r])).numpy()
            out[keys.B_PIXELS] = torch.from_numpy(pc["pix"][i, r].astype(np.int64))
            for s in self.cfg.model.point_net().down_stages():
                out[keys.fps_key(s)] = torch.from_numpy(pc[keys.fps_key(s)][i, r].astype(np.int64))
                raw = pc[keys.nbr_key(s)][i, r]  # int16 or int32, as the cache stores it
                out[keys.nbr_key(s)] = torch.from_numpy(raw.astype(np.int64))
                out[keys.order_key(s)] = neighbour_order(raw)
            if self.training and aug.se3:
                bounds = np.asarray(self.cfg.model.bounds)
                pivot = pos.astype(np.float64)  # official SGR: rotate about the keyframe position
                for _ in range(10):  # PerAct: keep the perturbed action inside the workspace
                    shift, yaw = se3_perturbation(rng, aug.translation, aug.yaw_deg, aug.yaw_step_deg)
                    both = np.concatenate([xyz, ground[None]])  # the grounding position moves with the scene
                    both2, pos2, quat2 = apply_se3(both, pos, quat, shift, yaw, pivot)
                    if np.all(pos2 >= bounds[:3]) and np.all(pos2 <= bounds[3:]):
                        xyz, ground, pos, quat = both2[:-1], both2[-1], pos2, quat2
                        break
            if self.training and aug.color_drop > 0 and rng.random() < aug.color_drop:
                colors = np.zeros_like(colors)
            out[keys.B_POINTS] = torch.from_numpy(np.ascontiguousarray(xyz, dtype=np.float32))
            out[keys.B_COLORS] = torch.from_numpy(np.ascontiguousarray(colors, dtype=np.float32))
        if self.spec.image_features:
            fc = self._file(d, "features")
            out[keys.B_IMAGE_FEATS] = torch.from_numpy(fc["dense"][i]).float()  # torch converts float16 23x faster
        if self.cfg.model.language and (self.spec.image_features or self.caches[d].get("text") is not None):
            fc = self._file(d, "features" if self.spec.image_features else "text")
            out[keys.B_TEXT_EMB] = torch.from_numpy(fc["text"][int(fc["text_index"][i])])
        if self.spec.images:
            f = self._file(d, "samples")
            cams = self.cfg.data.cameras
            views = keys.stack_cameras(lambda k: f[k][i], cams)  # (K, ...) each
            for field in (keys.RGB, keys.DEPTH, keys.INTRINSIC, keys.EXTRINSIC):  # B_RGB is keys.RGB
                out[field] = torch.from_numpy(views[field])
        out[keys.B_ACT_POS] = torch.from_numpy(np.asarray(pos, np.float32))
        out[keys.B_GROUND_POS] = torch.from_numpy(np.asarray(ground, np.float32))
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
