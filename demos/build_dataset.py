"""Turn recorded demonstrations into a keyframe dataset.

    python -m demos.build_dataset --demos DIR/ReachShape-v1 --out DS [--every-n 10] [--workers 2]
        [--cameras CAM [CAM ...]] [--camera-size 128]

Replays each episode's recorded env states and renders observations only at sample
steps: the first step, every keyframe step, and every ``--every-n``-th step between them
(the paper's demo augmentation). Each sample is labelled with the next keyframe action
after it, taken from the planner's log (``keyframes.json``). The schema of
``DS/samples.h5`` is in ``sgr/data/keys.py`` and ``docs/datasets.md``; ``DS/meta.json``
records counts, seeds, split, the sampling rule and timings.

Episodes are rendered into ``DS/.parts/`` one file each (so ``--workers`` can share them
and an interrupted build resumes where it stopped), then assembled into
``samples.h5.partial`` and renamed to ``samples.h5`` once ``meta.json`` is written. One process
writes a dataset (``DS/.lock``; a second build into it is refused, exit status 2); the same command
after a finished build does nothing and exits 0, other input into it is refused.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from demos.keyframes import ROBOT_UID, next_keyframe, sample_steps, trajectory_arrays
from demos.solutions import keyframe_source
from maniskill_tasks.base import CAMERAS
from sgr.data import keys
from sgr.utils import interrupt
from sgr.utils import workers as worker_procs
from sgr.utils.identity import differences
from sgr.utils.threads import limit_blas

TRAJ_H5 = "trajectories.h5"
TRAJ_JSON = "trajectories.json"
KEYFRAMES_JSON = "keyframes.json"
PARTS_DIR = ".parts"
COMPRESSION = "lzf"


class DemoError(ValueError):
    """Input demonstrations that cannot be used; the message names the file and the problem."""


MAX_CAMERA_SIZE = 1024
"""pixels per side at most (four 1024 x 1024 RGB-D views are 40 MB a sample; a side of 100,000
asked the renderer for 40 GB an image)"""


@dataclass(frozen=True)
class BuildConfig:
    demos: str
    """directory with trajectories.h5, trajectories.json and keyframes.json (demos.generate output)"""
    out: str
    """dataset directory to write"""
    every_n: int = 10
    """render every n-th step between keyframes (demo_augmentation_every_n); 0: only the decision
    states (step 0 and every keyframe: the arm at rest, as closed-loop evaluation decides)"""
    cameras: tuple[str, ...] = CAMERAS
    camera_size: int = 128
    workers: int = 1
    max_episodes: int | None = None
    """use only the first episodes (all by default)"""

    def __post_init__(self):
        if self.every_n < 0:
            raise ValueError(f"--every-n {self.every_n}: must be >= 0 (0 = decision states only)")
        if self.workers < 1:
            raise ValueError(f"--workers {self.workers}: must be >= 1")
        if not 16 <= self.camera_size <= MAX_CAMERA_SIZE:
            raise ValueError(f"--camera-size {self.camera_size}: must be in [16, {MAX_CAMERA_SIZE}]")
        if self.max_episodes is not None and self.max_episodes < 1:
            raise ValueError(f"--max-episodes {self.max_episodes}: must be >= 1 (omit it for all episodes)")
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown or not self.cameras:
            raise ValueError(f"--cameras {list(self.cameras)}: choose from {list(CAMERAS)}")


@dataclass
class DemoSet:
    """Validated input: the trajectory metadata and the planner's keyframe log."""

    env_id: str
    env_kwargs: dict
    episodes: list[dict]
    keyframes: dict[str, list[dict]]
    h5_path: Path
    max_decisions: int = field(default=0)
    workspace_bounds: tuple[float, ...] = ()
    """the task's ``WORKSPACE_BOUNDS`` (written to ``meta.json``; training crops to it)"""
    relational: bool = False
    """the task's ``RELATIONAL`` (written to ``meta.json``; ``sgr.train --grounding auto`` reads it)"""


def load_demos(path: str | Path, max_episodes: int | None = None) -> DemoSet:
    """Check that ``path`` holds usable demonstrations; ``DemoError`` with one line otherwise."""
    import maniskill_tasks

    path = Path(path)
    h5_path, json_path, kf_path = path / TRAJ_H5, path / TRAJ_JSON, path / KEYFRAMES_JSON
    if not path.is_dir():
        raise DemoError(f"{path}: no such directory (expected demos.generate output, e.g. DIR/ReachShape-v1)")
    for p in (h5_path, json_path, kf_path):
        if not p.is_file():
            raise DemoError(f"{p}: missing (run `python -m demos.generate` to record demos)")
    try:
        with h5py.File(h5_path, "r") as f:
            names = list(f.keys())
            if not names or not all(n.startswith("traj_") for n in names):
                raise DemoError(f"{h5_path}: not a ManiSkill trajectory file (groups {names[:3]}, expected traj_0 ...)")
            for n in names:
                if "env_states" not in f[n] or "actions" not in f[n]:
                    raise DemoError(f"{h5_path}: {n} has no env_states/actions; record demos with demos.generate")
                robots = list(f[n]["env_states"].get("articulations", {}))
                if ROBOT_UID not in robots:
                    raise DemoError(
                        f"{h5_path}: {n} records robot(s) {robots}, not {ROBOT_UID}; "
                        f"re-record the demos with this version's demos.generate"
                    )
                f[n]["actions"][-1]  # touches the data: truncated files fail here
    except OSError as e:
        raise DemoError(f"{h5_path}: unreadable HDF5 file, truncated or corrupt ({e.__class__.__name__})") from None
    try:
        meta = json.loads(json_path.read_text())
        log = json.loads(kf_path.read_text())
    except json.JSONDecodeError as e:
        raise DemoError(f"{path}: invalid JSON ({e})") from None
    env_id = meta.get("env_info", {}).get("env_id")
    if env_id not in maniskill_tasks.TASKS:
        raise DemoError(f"{json_path}: env {env_id!r} is not one of this project's tasks")
    episodes = meta.get("episodes", [])
    if max_episodes is not None:
        episodes = episodes[:max_episodes]
    with h5py.File(h5_path, "r") as f:
        missing = [ep["episode_id"] for ep in episodes if f"traj_{ep['episode_id']}" not in f]
    if missing:
        raise DemoError(f"{h5_path}: episodes {missing[:5]} listed in {json_path.name} are missing")
    unlogged = [ep["episode_seed"] for ep in episodes if str(ep["episode_seed"]) not in log]
    if unlogged:
        raise DemoError(f"{kf_path}: no planner keyframes for seeds {unlogged[:5]}")
    from mani_skill.utils.registration import REGISTERED_ENVS

    cls = REGISTERED_ENVS[env_id].cls
    return DemoSet(
        env_id,
        meta["env_info"].get("env_kwargs", {}),
        episodes,
        log,
        h5_path,
        cls.MAX_DECISIONS,
        tuple(float(v) for v in cls.WORKSPACE_BOUNDS),
        bool(cls.RELATIONAL),
    )


# ----------------------------------------------------------------------------- rendering
def _make_render_env(demo: DemoSet, cfg: BuildConfig):
    import gymnasium as gym

    import maniskill_tasks  # noqa: F401
    from maniskill_tasks.wrappers import RenderOnDemand

    kwargs = {
        k: v
        for k, v in demo.env_kwargs.items()
        if k not in ("obs_mode", "render_mode", "cameras", "camera_size", "sensor_configs")
    }
    # reset must not render: every observation comes from a recorded state (``observe``)
    return RenderOnDemand(
        gym.make(
            demo.env_id,
            obs_mode="rgb+depth",
            render_mode=None,
            cameras=cfg.cameras,
            camera_size=cfg.camera_size,
            **kwargs,
        )
    )


def render_episode(env, demo: DemoSet, episode: dict, cfg: BuildConfig) -> dict[str, np.ndarray]:
    """All samples of one episode as arrays with leading dim = samples (schema of ``sgr.data.keys``)."""
    from mani_skill.trajectory.utils import dict_to_list_of_dicts

    from demos.observations import camera_arrays, camera_far, proprio_vector
    from sgr.data.action import encode_action

    base = env.unwrapped
    log = demo.keyframes[str(episode["episode_seed"])]
    kf_steps = [k["step"] for k in log]
    with h5py.File(demo.h5_path, "r") as f:
        traj = f[f"traj_{episode['episode_id']}"]
        arr = trajectory_arrays(traj)
        states = dict_to_list_of_dicts(_read_group(traj["env_states"]))
    env.reset(**(episode.get("reset_kwargs") or {"seed": episode["episode_seed"]}))
    instruction, attribute = base.instructions[0], base.target_attributes[0]
    steps = sample_steps(kf_steps, cfg.every_n)
    far = camera_far(base, cfg.cameras)
    rows: dict[str, list] = {}
    for t in steps:
        base.set_state_dict(states[t])
        cams = camera_arrays(env.observe(), cfg.cameras, far=far)
        k = next_keyframe(kf_steps, t)
        target = log[k]
        act = encode_action(
            np.asarray(target["pos"], np.float32),
            np.asarray(target["quat"], np.float32),
            np.int64(target["gripper_open"]),
            np.int64(target["ignore_collisions"]),
        )
        row = {keys.obs_key(c, fld): v for c, d in cams.items() for fld, v in d.items()}
        named = base.instructed_position()
        if named is not None:
            row[keys.GROUND_POS] = named[0].detach().cpu().numpy().astype(np.float32)
        row[keys.PROPRIO] = proprio_vector(arr.qpos[t], bool(arr.gripper_open[t]), k, demo.max_decisions)
        row.update(act)
        row.update(
            {
                keys.EPISODE_ID: episode["episode_id"],
                keys.SEED: episode["episode_seed"],
                keys.STEP: t,
                keys.INSTRUCTION: instruction,
                keys.TARGET_ATTRIBUTE: attribute,
            }
        )
        for name, v in row.items():
            rows.setdefault(name, []).append(v)
    return {
        name: np.stack([np.asarray(x) for x in v]) if not isinstance(v[0], str) else np.array(v, dtype=object)
        for name, v in rows.items()
    }


def _read_group(g) -> dict:
    return {k: _read_group(v) if isinstance(v, h5py.Group) else v[:] for k, v in g.items()}


# ----------------------------------------------------------------------------- writing
STR_DTYPE = h5py.string_dtype("utf-8")


def _write_part(path: Path, data: dict[str, np.ndarray]) -> None:
    tmp = interrupt.scratch(path.with_suffix(".tmp"))
    with h5py.File(tmp, "w") as f:
        for name, v in data.items():
            if v.dtype == object:
                f.create_dataset(name, data=v.astype(STR_DTYPE), dtype=STR_DTYPE)
            else:
                f.create_dataset(name, data=v)
    interrupt.commit(tmp, path)


def _part_path(parts: Path, episode: dict) -> Path:
    return parts / f"ep{episode['episode_id']:06d}.h5"


def _render_worker(args, on_episode=None) -> tuple[int, int, float]:
    """Render ``episodes`` into part files; returns (episodes, samples, rendering seconds).

    ``on_episode(samples, seconds)`` is called after each episode (in-process use)."""
    demo, cfg, episodes = args
    env = _make_render_env(demo, cfg)
    parts = Path(cfg.out) / PARTS_DIR
    total, seconds = 0, 0.0
    try:
        for ep in episodes:
            t0 = time.perf_counter()
            data = render_episode(env, demo, ep, cfg)
            _write_part(_part_path(parts, ep), data)
            total += len(data[keys.STEP])
            seconds += time.perf_counter() - t0
            if on_episode is not None:
                on_episode(total, seconds)
    finally:
        env.close()
    return len(episodes), total, seconds


def _assemble(out: Path, demo: DemoSet, cfg: BuildConfig, episodes: list[dict]) -> tuple[Path, int]:
    """Concatenate the per-episode parts into ``samples.h5.partial`` (chunked, compressed); returns it
    and its sample count. The caller commits it to ``samples.h5`` once ``meta.json`` is written: a
    ``samples.h5`` is always a finished dataset's."""
    parts = [_part_path(out / PARTS_DIR, ep) for ep in episodes]
    with h5py.File(parts[0], "r") as f0:
        names = []
        f0.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        specs = {n: (f0[n].shape[1:], f0[n].dtype) for n in names}
    counts = []
    for p in parts:
        with h5py.File(p, "r") as f:
            counts.append(len(f[keys.STEP]))
    total = int(sum(counts))
    partial = interrupt.scratch(out / (keys.SAMPLES_FILE + ".partial"))
    with h5py.File(partial, "w") as dst:
        for n, (shape, dtype) in specs.items():
            chunk = (1, *shape) if len(shape) >= 2 else (min(total, 1024), *shape)
            kw = dict(compression=COMPRESSION) if dtype != STR_DTYPE and dtype.kind != "O" else {}
            dst.create_dataset(
                n, shape=(total, *shape), dtype=STR_DTYPE if dtype.kind == "O" else dtype, chunks=chunk, **kw
            )
        at = 0
        for p, c in zip(parts, counts):
            with h5py.File(p, "r") as src:
                for n in specs:
                    dst[n][at : at + c] = src[n][:]
            at += c
        dst.attrs[keys.ATTR_ENV_ID] = demo.env_id
        dst.attrs[keys.ATTR_CAMERAS] = list(cfg.cameras)
        dst.attrs[keys.ATTR_CAMERA_SIZE] = (cfg.camera_size, cfg.camera_size)
    return partial, total


PARTS_IDENTITY = "identity.json"


def build_identity(cfg: BuildConfig) -> dict:
    """What the rendered parts depend on: the input demos (a fingerprint of their metadata and keyframe
    log) and the rendering settings. Parts of another identity are never mixed into a dataset."""
    h = hashlib.sha256()
    for name in (TRAJ_JSON, KEYFRAMES_JSON):
        h.update((Path(cfg.demos) / name).read_bytes())
    return dict(
        demos=str(Path(cfg.demos).resolve()),
        demos_fingerprint=h.hexdigest()[:16],
        every_n=cfg.every_n,
        cameras=list(cfg.cameras),
        camera_size=cfg.camera_size,
        grounding=True,  # parts carry grounding/pos where the task defines it (not in older parts)
    )


def dataset_identity(cfg: BuildConfig) -> dict:
    """What a finished dataset depends on: its parts' identity and the episodes it keeps."""
    return dict(build_identity(cfg), max_episodes=cfg.max_episodes)


def _saved_identity(meta: dict) -> dict:
    """The identity a finished dataset's ``meta.json`` records; for a dataset of an earlier version
    (no ``identity``), the part of it its config and source tell."""
    if isinstance(meta.get("identity"), dict):
        return meta["identity"]
    conf = meta.get("config") if isinstance(meta.get("config"), dict) else {}
    return dict(
        demos=meta.get("source"),
        every_n=conf.get("every_n"),
        cameras=list(conf.get("cameras") or []),
        camera_size=conf.get("camera_size"),
        max_episodes=conf.get("max_episodes"),
    )


class FinishedDataset(dict):
    """The ``meta.json`` of a dataset found finished under ``--out`` with the same input: nothing was done."""


def build(cfg: BuildConfig, progress: bool = True, overwrite: bool = False) -> dict:
    """Build (or resume, or find finished) the dataset; returns the meta dict also written to ``meta.json``.

    The input is checked first; then the process holds ``DS/.lock`` (an OS lock,
    :func:`sgr.utils.paths.run_lock`) while it writes: a second build into the same ``--out`` meets
    :class:`sgr.utils.paths.RunInUse`. An interrupted build resumes from its parts when the input
    and settings are the same (``DS/.parts/identity.json``); a finished one with the same input is
    returned as it is (a :class:`FinishedDataset`, nothing rendered); other input is refused, naming
    what differs (``overwrite`` discards the parts, or the finished dataset and its caches)."""
    from sgr.utils.paths import clear_dir, run_lock

    out = Path(cfg.out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} is a file; pass a directory")
    demo = load_demos(cfg.demos, cfg.max_episodes)
    with run_lock(out):
        if overwrite and (out / keys.SAMPLES_FILE).exists():
            clear_dir(out)
        return _build(cfg, demo, out, progress, overwrite)


def _build(cfg: BuildConfig, demo: DemoSet, out: Path, progress: bool, overwrite: bool) -> dict:
    """:func:`build` once this process holds ``out``'s lock."""
    samples, meta_path = out / keys.SAMPLES_FILE, out / keys.META_FILE
    if samples.exists():
        try:
            old = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            old = None
        if not isinstance(old, dict):
            raise FileExistsError(
                f"{samples} exists without a readable {keys.META_FILE} (not demos.build_dataset output, or "
                "damaged); pass a new --out, or --overwrite to replace it"
            )
        saved = _saved_identity(old)
        diff = differences(saved, dataset_identity(cfg), keys=list(saved))
        if diff:
            raise FileExistsError(
                f"{out} holds a dataset of other input ({'; '.join(diff[:2])}); "
                "pass a new --out, or --overwrite to replace it"
            )
        return FinishedDataset(old)
    parts = out / PARTS_DIR
    identity = build_identity(cfg)
    if parts.is_dir() and overwrite:
        shutil.rmtree(parts)
    if parts.is_dir():
        try:
            old = json.loads((parts / PARTS_IDENTITY).read_text())
        except (OSError, ValueError):
            old = {}
        diff = differences(old if isinstance(old, dict) else {}, identity)
        if diff:
            raise FileExistsError(
                f"{parts} holds an interrupted build of other input ({'; '.join(diff[:2])}); "
                "pass a new --out, or --overwrite to discard it"
            )
    parts.mkdir(parents=True, exist_ok=True)
    (parts / PARTS_IDENTITY).write_text(json.dumps(identity, indent=2))
    todo = [ep for ep in demo.episodes if not _part_path(parts, ep).exists()]
    resumed = len(demo.episodes) - len(todo)
    t0 = time.perf_counter()
    bar = tqdm(
        total=len(demo.episodes),
        initial=resumed,
        desc=f"dataset {demo.env_id}",
        unit="episode",
        disable=not progress,
    )
    rendered, render_s = 0, 0.0
    if todo:
        workers = min(cfg.workers, len(todo))
        chunks = [todo[w::workers] for w in range(workers)]
        if workers == 1:

            def on_episode(n, s):
                bar.update(1)
                bar.set_postfix(samples=n, s_per_sample=f"{s / max(n, 1):.3f}")

            with limit_blas(1):
                _, rendered, render_s = _render_worker((demo, cfg, todo), on_episode)
        else:
            try:
                with worker_procs.pool(workers) as pool:  # Ctrl-C terminates it from here
                    results = pool.map_async(_render_worker, [(demo, cfg, c) for c in chunks])
                    while not results.ready():
                        done = sum(1 for ep in todo if _part_path(parts, ep).exists())
                        bar.n = resumed + done
                        bar.refresh()
                        results.wait(0.5)
                    for _, n, s in results.get():
                        rendered += n
                        render_s += s
            finally:  # a worker stopped while writing leaves a half-written part; finished ones stay
                for half in parts.glob("*.tmp"):
                    half.unlink(missing_ok=True)
            bar.n = len(demo.episodes)
            bar.refresh()
    bar.close()
    partial, total = _assemble(out, demo, cfg, demo.episodes)
    seconds = time.perf_counter() - t0
    meta = dict(
        env_id=demo.env_id,
        split=demo.env_kwargs.get("split", "seen"),
        samples=total,
        episodes=len(demo.episodes),
        seeds=[ep["episode_seed"] for ep in demo.episodes],
        sampling=dict(
            rule="step 0, every keyframe step, every n-th step between keyframes; label = next keyframe after the step",
            every_n=cfg.every_n,
            keyframes=keyframe_source(demo.env_id),
        ),
        cameras=list(cfg.cameras),
        camera_size=cfg.camera_size,
        max_decisions=demo.max_decisions,
        workspace_bounds=list(demo.workspace_bounds),
        relational=demo.relational,
        source=str(Path(cfg.demos).resolve()),
        resumed_episodes=resumed,
        rendered_samples=rendered,
        seconds=round(seconds, 2),
        seconds_per_sample=round(render_s / rendered, 4) if rendered else None,
        wall_seconds_per_sample=round(seconds / rendered, 4) if rendered else None,
        workers=cfg.workers,
        config=asdict(cfg),
        identity=dataset_identity(cfg),
    )
    meta_tmp = interrupt.scratch(out / (keys.META_FILE + ".partial"))
    meta_tmp.write_text(json.dumps(meta, indent=2))
    interrupt.commit(meta_tmp, out / keys.META_FILE)
    interrupt.commit(partial, out / keys.SAMPLES_FILE)  # the one step that makes the dataset finished
    shutil.rmtree(parts)
    return meta


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m demos.build_dataset", description=__doc__.splitlines()[0])
    parser.add_argument("--demos", required=True, help="demos.generate output for one task, e.g. DIR/ReachShape-v1")
    parser.add_argument("--out", required=True, help="dataset directory")
    parser.add_argument(
        "--every-n",
        type=int,
        default=10,
        help="render every n-th step between keyframes; 0 = only the decision states (arm at rest)",
    )
    parser.add_argument("--cameras", nargs="+", default=list(CAMERAS))
    parser.add_argument("--camera-size", type=int, default=128)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--max-episodes", type=int, default=None)
    parser.add_argument(
        "--overwrite", action="store_true", help="discard the parts of an interrupted build of other input"
    )
    args = parser.parse_args(argv)
    try:
        cfg = BuildConfig(
            args.demos,
            args.out,
            args.every_n,
            tuple(args.cameras),
            args.camera_size,
            args.workers,
            args.max_episodes,
        )
        from sgr.utils.paths import check_out_dir

        if not args.out.strip():
            raise ValueError("--out is empty; pass a dataset directory (e.g. --out data/ReachShape-v1)")
        if not Path(args.out).exists():  # its parent must be writable; the directory itself is made by build()
            check_out_dir(Path(args.out).parent, "--out's parent")
        elif Path(args.out).is_dir() and not os.access(args.out, os.W_OK | os.X_OK):
            raise ValueError(f"--out {args.out}: the directory is not writable; pass another path")
        meta = build(cfg, overwrite=args.overwrite)
    except (DemoError, ValueError, FileExistsError) as e:
        print(f"demos.build_dataset: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # the directory cannot be made there (a read-only or virtual file system)
        print(f"demos.build_dataset: --out {args.out}: {e.strerror or e}; pass another path", file=sys.stderr)
        return 2
    if isinstance(meta, FinishedDataset):
        print(
            f"{meta['env_id']}: already built from this input ({meta['samples']} samples from "
            f"{meta['episodes']} episodes) in {cfg.out}; nothing to do"
        )
        return 0
    sps, wall = meta["seconds_per_sample"], meta["wall_seconds_per_sample"]
    rate = (
        "nothing rendered (resumed)"
        if sps is None
        else (f"{wall} s per sample wall clock, {sps} s per sample in each of {cfg.workers} worker(s)")
    )
    print(
        f"{meta['env_id']}: {meta['samples']} samples from {meta['episodes']} episodes in {meta['seconds']} s "
        f"({rate}) -> {cfg.out}"
    )
    return 0


cli = interrupt.command(main, "demos.build_dataset")

if __name__ == "__main__":
    cli()
