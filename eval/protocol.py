"""The paper's evaluation protocol, end to end, resumable, with a leaderboard.

    python -m eval.protocol --task ReachShape [--methods sgrv2 pointnext-lfs] [--preset cpu]
        [--seeds 0 1 2] [--out runs/ReachShape] [--workers 2] [--executor local|ray]
        [--ray-address auto] [--videos 2] [--device auto]
        [--demos N] [--iters N] [--save-every N] [--last-k K] [--select-episodes E1] [--top-k K]
        [--final-episodes E2]    (override the preset's values)

For each method and training seed: train (checkpoints every ``save_every``); score the
last ``last_k`` checkpoints on ``select_episodes`` episodes each; take the best ``top_k``
and score them on ``final_episodes`` episodes each; the seed's result is their mean.
Across seeds: mean and standard deviation. Generalization tasks train on the seen split,
select checkpoints on seen episodes, and report seen and unseen success separately.

Missing demos and datasets are generated first (demo seeds from 0, evaluation seeds from
1,000,000 and 2,000,000: disjoint, and recorded in ``RUN/protocol.json``). Every evaluated
episode is appended to ``RUN/episodes.jsonl``; a rerun with the same ``--out`` skips
finished training and finished episodes. An episode recorded with an ``error`` (lost to the
simulator or the observation path, not the policy: ``eval.rollout``) is not finished: it
counts in no success rate, is counted apart (``errors``), and runs again on the next rerun.
Results: ``RUN/results.json``, ``RUN/leaderboard.md``, ``RUN/success.png``, ``RUN/checkpoints.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Mapping

from tqdm import tqdm

from sgr.identity import differences
from sgr.interrupt import command

DEMO_SEED_START = 0
SELECT_SEED_START = 1_000_000
"""episodes that choose checkpoints"""
FINAL_SEED_START = 2_000_000
"""episodes that score the chosen checkpoints (disjoint from the selection episodes)"""


@dataclass(frozen=True)
class ProtocolPreset:
    demos: int
    """demonstrations recorded for training"""
    train_preset: str
    """``sgr.train --preset`` (model and batch sizes)"""
    iters: int
    save_every: int
    last_k: int
    """checkpoints scored for selection (the last ones)"""
    select_episodes: int
    top_k: int
    final_episodes: int
    seeds: tuple[int, ...]
    every_n: int = 10
    """dataset sampling (``demos.build_dataset --every-n``): 10 = the paper's demo augmentation
    (mid-motion states too); 0 = only the decision states, the arm at rest as evaluation decides"""
    yaw_deg: float | None = None
    """yaw augmentation, +- degrees (``sgr.train --yaw``); None = the trainer's choice (off for
    generalization tasks, 45 otherwise)"""

    def __post_init__(self):
        if self.every_n < 0:
            raise ValueError(f"every_n={self.every_n}: must be >= 0")
        if self.yaw_deg is not None and not 0 <= self.yaw_deg <= 180:
            raise ValueError(f"yaw_deg={self.yaw_deg}: must be in [0, 180]")
        for name in ("demos", "iters", "save_every", "last_k", "select_episodes", "top_k", "final_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)}: must be >= 1")
        if self.top_k > self.last_k:
            raise ValueError(f"top_k={self.top_k} exceeds last_k={self.last_k}")
        if self.iters // self.save_every < self.last_k:
            raise ValueError(
                f"iters={self.iters} with save_every={self.save_every} gives fewer than last_k="
                f"{self.last_k} checkpoints"
            )
        if not self.seeds:
            raise ValueError("seeds: need at least one")


PRESETS = {
    # the paper: 100 demos, 40k iterations, a checkpoint every 1k, last 20 x 25 episodes, top 3 x 100, 3 seeds
    "paper": ProtocolPreset(
        demos=100,
        train_preset="paper",
        iters=40_000,
        save_every=1_000,
        last_k=20,
        select_episodes=25,
        top_k=3,
        final_episodes=100,
        seeds=(0, 1, 2),
    ),
    # make demo (SGRv2 and one baseline) within half an hour on 2 CPU cores; figures in docs/results.md.
    # Demos are cheap and rendered decision states are what evaluation sees, so: many demos, one
    # sample per decision (every_n=0), rather than the paper's mid-motion augmentation.
    "cpu": ProtocolPreset(
        demos=480,
        train_preset="cpu",
        iters=1000,
        save_every=250,
        last_k=2,
        select_episodes=8,
        top_k=1,
        final_episodes=24,
        seeds=(0,),
        every_n=0,
    ),
    # end to end in a few minutes, for tests
    "smoke": ProtocolPreset(
        demos=2,
        train_preset="smoke",
        iters=4,
        save_every=2,
        last_k=2,
        select_episodes=1,
        top_k=1,
        final_episodes=1,
        seeds=(0,),
    ),
}


PRESET_OVERRIDES = (
    "demos",
    "iters",
    "save_every",
    "last_k",
    "select_episodes",
    "top_k",
    "final_episodes",
    "every_n",
)
"""Preset fields the command line can override (``--iters 1000`` etc.)."""


@dataclass(frozen=True)
class Unit:
    """One evaluated episode."""

    method: str
    seed: int
    checkpoint: int
    split: str
    episode_seed: int
    phase: str  # "select" or "final"

    @property
    def key(self) -> tuple:
        return (self.method, self.seed, self.checkpoint, self.split, self.episode_seed)


# ----------------------------------------------------------------------------- data and training
ORACLE = "oracle"
"""the planner's own keyframes through the same rollout loop: the upper bound of a keyframe policy"""


def ensure_dataset(
    env_id: str, root: Path, num_demos: int, workers: int, cameras, progress: bool, every_n: int = 10
) -> Path:
    """Demos under ``root/demos``, the dataset under ``root/data/<env_id>``; made when missing."""
    from demos.build_dataset import BuildConfig, build
    from demos.generate import GenerateConfig, generate

    demo_dir = root / "demos" / env_id
    summary = demo_dir / "summary.json"
    if not summary.exists() or json.loads(summary.read_text())["succeeded"] < num_demos:
        generate(
            GenerateConfig(
                env_id,
                num=num_demos,
                seed_start=DEMO_SEED_START,
                max_attempts=3 * num_demos,
                workers=workers,
                split="seen",
            ),
            root / "demos",
            overwrite=True,
            progress=progress,
        )
    ds = root / "data" / env_id
    if not (ds / "samples.h5").exists():
        build(
            BuildConfig(str(demo_dir), str(ds), every_n=every_n, cameras=tuple(cameras), workers=workers),
            progress=progress,
        )
    return ds


def train_dir(run: Path, method: str, seed: int) -> Path:
    return run / "train" / method / f"seed{seed}"


def ensure_trained(
    run: Path,
    ds: Path,
    method: str,
    seed: int,
    preset: ProtocolPreset,
    device: str,
    cameras,
    options: Mapping[str, Any] | None = None,
) -> list[tuple[int, Path]]:
    """Train (or resume) one method/seed; returns its checkpoints ``[(step, path)]`` by step.
    ``options``: more :class:`sgr.train.TrainArgs` fields (encoder, weights, grounding)."""
    from sgr import train as trainer
    from sgr.checkpoint import checkpoint_paths

    out = train_dir(run, method, seed)
    ckpts = checkpoint_paths(out)
    if not ckpts or ckpts[-1][0] < preset.iters:
        args = trainer.TrainArgs(
            dataset=(str(ds),),
            out=str(out),
            method=method,
            preset=preset.train_preset,
            iters=preset.iters,
            save_every=preset.save_every,
            device=device,
            seed=seed,
            cameras=tuple(cameras),
            yaw=preset.yaw_deg,
            **dict(options or {}),
        )
        try:
            trainer.run(args)
        except trainer.USER_ERRORS as e:
            raise RuntimeError(f"training {method} seed {seed} failed: {e} (run directory {out})") from e
        ckpts = checkpoint_paths(out)
    return ckpts


# ----------------------------------------------------------------------------- evaluation workers
_CACHE: dict = {}


def _evaluate_unit(args) -> dict:
    """Run one episode (in a worker process; evaluators and policies are cached per process)."""
    unit, env_id, run, cameras, device, obstacles = args
    from eval.rollout import Evaluator
    from sgr.checkpoint import load_policy

    ev_key = ("ev", env_id, unit.split, obstacles)
    if ev_key not in _CACHE:
        _CACHE[ev_key] = Evaluator(env_id, split=unit.split, cameras=cameras, obstacles=obstacles)
    if unit.method == ORACLE:
        from eval.rollout import PlannerKeyframePolicy

        key = ("oracle", env_id, unit.split)
        if key not in _CACHE:
            _CACHE[key] = PlannerKeyframePolicy(env_id, split=unit.split)
        res = _CACHE[ev_key].run(_CACHE[key], unit.episode_seed)
        return {**asdict(unit), **res.to_dict()}
    pol_key = ("pol", unit.method, unit.seed, unit.checkpoint)
    if pol_key not in _CACHE:
        for k in [k for k in _CACHE if k[0] == "pol"]:
            del _CACHE[k]  # keep one policy in memory
        from sgr.checkpoint import checkpoint_paths

        path = dict(checkpoint_paths(train_dir(Path(run), unit.method, unit.seed)))[unit.checkpoint]
        _CACHE[pol_key] = load_policy(path, device=device)
    res = _CACHE[ev_key].run(_CACHE[pol_key], unit.episode_seed)
    return {**asdict(unit), **res.to_dict()}


def _ray_evaluate(units, env_id, run, cameras, device, obstacles):
    return [_evaluate_unit((u, env_id, run, cameras, device, obstacles)) for u in units]


class Runner:
    """Runs units locally (in-process or a process pool) or on Ray; yields episode records.

    threads: threads per worker process. ``None`` (the protocol): one worker runs in this
    process with all its threads, several share the cores (``threads_per_worker``). A
    number runs every count, 1 included, in a pool with that many threads per worker
    (``eval.bench --threads 1``: how the pool scales when every worker has one core).
    """

    def __init__(self, executor: str, workers: int, ray_address: str | None, threads: int | None = None):
        if threads is not None and threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads!r}")
        self.executor, self.workers, self.ray_address, self.threads = executor, workers, ray_address, threads
        self._pool = None

    def map(self, units: list[Unit], env_id: str, run: Path, cameras, device: str, obstacles: str = "robot"):
        """obstacles: what the rollout's RRTConnect avoids (``KeyframeActionWrapper(obstacles=)``)."""
        args = [(u, env_id, str(run), tuple(cameras), device, obstacles) for u in units]
        if not args:
            return
        if self.executor == "ray":
            yield from self._ray(units, env_id, run, cameras, device, obstacles)
        elif self.workers <= 1 and self.threads is None:
            from sgr.threads import limit_blas

            for a in args:
                with limit_blas(1):
                    rec = _evaluate_unit(a)
                yield rec
        else:
            if self._pool is None:  # kept from the selection phase to the final one
                from sgr.workers import start_pool

                self._pool = start_pool(max(1, self.workers), self.threads)
            try:
                yield from self._pool.imap_unordered(_evaluate_unit, args)
            except BaseException:  # Ctrl-C, an error, or the caller stopped early: no one waits for the rest
                self.terminate()
                raise

    def _ray(self, units, env_id, run, cameras, device, obstacles):
        import ray

        if not ray.is_initialized():
            ray.init(
                address=self.ray_address,
                num_cpus=None if self.ray_address else max(self.workers, 1),
                include_dashboard=False,
                log_to_driver=False,
            )
        remote = ray.remote(num_cpus=1)(_ray_evaluate)
        n = max(self.workers, 1)
        chunks = [units[i::n] for i in range(n)]
        pending = [remote.remote(c, env_id, str(run), tuple(cameras), device, obstacles) for c in chunks if c]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for rec in ray.get(done[0]):
                yield rec

    def close(self):
        if self._pool is not None:
            self._pool.close()
            self._pool.join()
            self._pool = None

    def terminate(self):
        """Stop the worker processes now (their unfinished episodes are not recorded)."""
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None


# ----------------------------------------------------------------------------- the protocol
def load_episodes(path: Path) -> list[dict]:
    """Records of ``episodes.jsonl``; a line cut short by a kill is ignored (and set aside, so its
    episode runs again, when the protocol next appends: ``sgr.paths.open_jsonl_for_append``)."""
    from sgr.paths import read_jsonl

    return read_jsonl(path)


def _key(rec: dict) -> tuple:
    return (rec["method"], rec["seed"], rec["checkpoint"], rec["split"], rec["episode_seed"])


def latest_episodes(records: list[dict]) -> list[dict]:
    """One record per episode, the last one written (an episode that ended in an ``error`` and
    ran again is counted by its rerun)."""
    return list({_key(r): r for r in records}.values())


def _scored(records: list[dict]) -> list[dict]:
    """The records that count in a success rate: finished episodes, not errors."""
    return [r for r in records if not r.get("error")]


def _rate(records: list[dict]) -> float:
    records = _scored(records)
    return 100.0 * sum(r["success"] for r in records) / len(records) if records else float("nan")


def _recorded_options(options: Mapping[str, Any], env_id: str) -> dict:
    """A run's recorded training options in today's terms. Runs recorded before ``--grounding
    auto`` became the default wrote no grounding unless it was on, and then none meant off:
    what ``auto`` is too, but for a relational task (``RELATIONAL``), where auto is on."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    out = dict(options or {})
    if "grounding" not in out:
        spec = REGISTERED_ENVS.get(env_id)  # every task of this package has RELATIONAL (SGRViews)
        out["grounding"] = "off" if spec is not None and spec.cls.RELATIONAL else "auto"
    return out


class ProtocolMismatch(ValueError):
    """``--out`` holds a run of another task or preset; the message is one line."""


class Protocol:
    def __init__(
        self,
        env_id: str,
        methods: list[str],
        preset: ProtocolPreset,
        run: Path,
        runner: Runner,
        device: str = "auto",
        cameras=None,
        progress: bool = True,
        videos: int = 0,
        oracle: bool = True,
        train_options: dict[str, str] | None = None,
        obstacles: str = "robot",
    ):
        from maniskill_tasks import GENERALIZATION_TASKS
        from maniskill_tasks.base import CAMERAS

        if device == "auto":
            import torch

            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.env_id, self.methods, self.preset, self.run = env_id, methods, preset, Path(run)
        self.runner, self.device, self.progress, self.videos = runner, device, progress, videos
        self.cameras = tuple(cameras or CAMERAS)
        self.splits = ("seen", "unseen") if env_id in GENERALIZATION_TASKS else ("seen",)
        self.episodes_path = self.run / "episodes.jsonl"
        self.oracle = oracle
        given = {k: v for k, v in (train_options or {}).items() if v is not None}
        self.train_options = {"grounding": "auto", **given}
        """``sgr.train`` options beyond the preset: ``encoder``, ``clip_weights``, ``weights``,
        ``grounding`` (recorded even at its default, ``auto``)"""
        from maniskill_tasks.keyframe import OBSTACLES

        if obstacles not in OBSTACLES:
            raise ValueError(f"obstacles={obstacles!r}: choose one of {OBSTACLES}")
        self.obstacles = obstacles
        """what the rollout's RRTConnect avoids: ``robot`` (its own links) or ``scene``"""

    def _record(self, recs: list[dict], units: list[Unit], desc: str) -> None:
        done = {_key(r) for r in latest_episodes(recs) if not r.get("error")}
        todo = [u for u in units if u.key not in done]
        if not todo:
            return
        bar = tqdm(
            total=len(units),
            initial=len(units) - len(todo),
            desc=desc,
            unit="episode",
            disable=not self.progress,
        )
        wins = n = 0
        from sgr.paths import open_jsonl_for_append

        with open_jsonl_for_append(self.episodes_path, "eval.protocol") as f:
            for rec in self.runner.map(todo, self.env_id, self.run, self.cameras, self.device, self.obstacles):
                rec = {"task": self.env_id, **rec}
                f.write(json.dumps(rec) + "\n")
                f.flush()
                os.fsync(f.fileno())
                recs.append(rec)
                n += not rec.get("error")
                wins += rec["success"]
                bar.update(1)
                bar.set_postfix(success=f"{100 * wins / max(n, 1):.0f}%")
        bar.close()

    def identity(self) -> dict:
        """What makes this run's records comparable: task, preset (but its seeds), cameras, splits,
        training options, the planner's obstacles. Methods and seeds may be added to a run; anything
        else needs a new ``--out``."""
        preset = {k: v for k, v in asdict(self.preset).items() if k != "seeds"}
        return json.loads(
            json.dumps(
                dict(
                    env_id=self.env_id,
                    preset=preset,
                    cameras=self.cameras,
                    splits=self.splits,
                    train_options=self.train_options,
                    obstacles=self.obstacles,
                )
            )
        )

    def check_identity(self) -> list[str]:
        """``'key: run value -> this value'`` for each difference from the run already in ``self.run``."""
        path = self.run / "protocol.json"
        if not path.exists():
            return []
        try:
            old = json.loads(path.read_text())
        except ValueError as e:
            raise ProtocolMismatch(f"{path} is not readable JSON ({e}); pass a new --out, or --overwrite") from e
        old_id = dict(
            env_id=old.get("env_id"),
            preset={k: v for k, v in (old.get("preset") or {}).items() if k != "seeds"},
            cameras=old.get("cameras"),
            splits=old.get("splits"),
            train_options=_recorded_options(old.get("train_options", {}), old.get("env_id")),
            obstacles=old.get("obstacles", "robot"),  # runs before the option planned around the robot only
        )
        new_id = self.identity()
        return (
            differences(old_id, new_id, ["env_id"])
            + differences(old_id["preset"], new_id["preset"])
            + differences(old_id, new_id, ["cameras", "splits", "train_options", "obstacles"])
        )

    def execute(self, overwrite: bool = False) -> dict:
        """Run (or resume) the protocol, the one writer of ``self.run`` while it runs (``RUN/.lock``:
        another process on it meets :class:`sgr.paths.RunInUse`); ``overwrite`` first discards what
        the run directory holds."""
        from sgr.paths import clear_dir, run_lock

        with run_lock(self.run):
            if overwrite:
                clear_dir(self.run)
            return self._execute()

    def _execute(self) -> dict:
        p = self.preset
        diff = self.check_identity()
        if diff:
            raise ProtocolMismatch(
                f"--out {self.run} holds another protocol run ({'; '.join(diff[:3])}); pass a "
                "new --out, or --overwrite to discard it"
            )
        methods, recorded = self.methods, p
        if (self.run / "protocol.json").exists():  # methods and seeds added to a run: record them all
            old = json.loads((self.run / "protocol.json").read_text())
            methods = list(dict.fromkeys([*old.get("methods", []), *self.methods]))
            recorded = replace(p, seeds=tuple(dict.fromkeys([*old["preset"].get("seeds", []), *p.seeds])))
        self.run.mkdir(parents=True, exist_ok=True)
        (self.run / "protocol.json").write_text(
            json.dumps(
                dict(
                    env_id=self.env_id,
                    methods=methods,
                    preset=asdict(recorded),
                    cameras=self.cameras,
                    splits=self.splits,
                    train_options=self.train_options,
                    obstacles=self.obstacles,
                    demo_seeds=[DEMO_SEED_START, DEMO_SEED_START + 3 * p.demos],
                    select_episode_seeds=[SELECT_SEED_START, SELECT_SEED_START + p.select_episodes],
                    final_episode_seeds=[FINAL_SEED_START, FINAL_SEED_START + p.final_episodes],
                ),
                indent=2,
            )
        )
        t0 = time.perf_counter()
        ds = ensure_dataset(
            self.env_id,
            self.run,
            p.demos,
            self.runner.workers,
            self.cameras,
            self.progress,
            every_n=p.every_n,
        )
        ckpts = {
            (m, s): ensure_trained(self.run, ds, m, s, p, self.device, self.cameras, self.train_options)
            for m in self.methods
            for s in p.seeds
        }
        recs = latest_episodes(load_episodes(self.episodes_path))
        select = [
            Unit(m, s, step, "seen", SELECT_SEED_START + i, "select")
            for (m, s), cs in ckpts.items()
            for step, _ in cs[-p.last_k :]
            for i in range(p.select_episodes)
        ]
        self._record(recs, select, f"{self.env_id} select")
        chosen = {}
        for (m, s), cs in ckpts.items():
            steps = [step for step, _ in cs[-p.last_k :]]
            rate = {
                st: _rate(
                    [
                        r
                        for r in recs
                        if r["method"] == m and r["seed"] == s and r["checkpoint"] == st and r["phase"] == "select"
                    ]
                )
                for st in steps
            }
            chosen[(m, s)] = sorted(steps, key=lambda st: (-rate[st], -st))[: p.top_k]
        final = [
            Unit(m, s, st, split, FINAL_SEED_START + i, "final")
            for (m, s), sts in chosen.items()
            for st in sts
            for split in self.splits
            for i in range(p.final_episodes)
        ]
        if self.oracle:  # the same final episodes, keyframes from the planner
            final += [
                Unit(ORACLE, 0, 0, split, FINAL_SEED_START + i, "final")
                for split in self.splits
                for i in range(p.final_episodes)
            ]
        self._record(recs, final, f"{self.env_id} final")
        self.runner.close()
        recs = latest_episodes(recs)
        results = self.aggregate(recs, chosen)
        results["seconds"] = round(time.perf_counter() - t0, 1)
        (self.run / "results.json").write_text(json.dumps(results, indent=2))
        from eval.leaderboard import plot_checkpoints, plot_success, render_markdown

        (self.run / "leaderboard.md").write_text(render_markdown([results]))
        plot_success([results], self.run / "success.png")
        plot_checkpoints(recs, self.run / "checkpoints.png")
        if self.videos:
            self.record_videos(chosen)
        return results

    def aggregate(self, recs: list[dict], chosen: dict) -> dict:
        out = {
            "env_id": self.env_id,
            "preset": asdict(self.preset),
            "splits": list(self.splits),
            "methods": {},
        }
        if self.oracle:
            chosen = {**chosen, **{(ORACLE, s): [0] for s in self.preset.seeds[:1]}}
        for m in self.methods + ([ORACLE] if self.oracle else []):
            seeds = self.preset.seeds[:1] if m == ORACLE else self.preset.seeds
            per_split = {}
            for split in self.splits:
                seed_rates = []
                for s in seeds:
                    s_rec = 0 if m == ORACLE else s
                    rates = [
                        _rate(
                            [
                                r
                                for r in recs
                                if r["method"] == m
                                and r["seed"] == s_rec
                                and r["checkpoint"] == st
                                and r["split"] == split
                                and r["phase"] == "final"
                            ]
                        )
                        for st in chosen[(m, s)]
                    ]
                    seed_rates.append(statistics.fmean(rates))
                per_split[split] = dict(
                    mean=round(statistics.fmean(seed_rates), 2),
                    std=round(statistics.pstdev(seed_rates), 2) if len(seed_rates) > 1 else 0.0,
                    per_seed=[round(x, 2) for x in seed_rates],
                )
            eps = [r for r in recs if r["method"] == m]
            out["methods"][m] = dict(
                splits=per_split,
                chosen_checkpoints={str(s): chosen[(m, s)] for s in seeds},
                episodes=len(eps),
                errors=sum(bool(r.get("error")) for r in eps),
                episodes_per_minute=round(60 * len(eps) / max(sum(r["seconds"] for r in eps), 1e-9), 1),
                failure_reasons=_top_reasons(eps),
            )
        return out

    def record_videos(self, chosen: dict) -> None:
        from eval.rollout import Evaluator
        from sgr.checkpoint import checkpoint_paths, load_policy

        for m in self.methods:
            s = self.preset.seeds[0]
            step = chosen[(m, s)][0]
            path = dict(checkpoint_paths(train_dir(self.run, m, s)))[step]
            policy = load_policy(path, device=self.device)
            for split in self.splits:
                ev = Evaluator(
                    self.env_id,
                    split=split,
                    cameras=self.cameras,
                    video_dir=str(self.run / "videos" / m),
                    obstacles=self.obstacles,
                )
                for i in range(self.videos):
                    ev.run(policy, FINAL_SEED_START + i, video_name=f"{split}_seed{FINAL_SEED_START + i}")
                ev.close()


def _top_reasons(eps: list[dict], k: int = 3) -> dict:
    from collections import Counter

    reasons = Counter((r["failure_reason"] or "").split(":")[0] for r in _scored(eps) if not r["success"])
    return dict(reasons.most_common(k))


def check_train_options(methods: list[str], encoder: str | None, clip_weights: str | None, weights: str | None) -> None:
    """Load what the methods will need (encoder, CLIP weights, backbone weights) before any demo is
    recorded; ``ValueError`` with one line otherwise."""
    from maniskill_tasks.base import CAMERAS
    from sgr.config import RunConfig, preset
    from sgr.encoders import EncoderUnavailable, build_encoder, encoder_names
    from sgr.methods import WeightsUnavailable, build_policy, get_method

    if encoder is not None and encoder not in encoder_names():
        raise ValueError(f"--encoder {encoder!r}: choose from {', '.join(encoder_names())}")
    if clip_weights is not None and encoder != "clip-rn50":
        raise ValueError("--clip-weights is for --encoder clip-rn50; pass both")
    try:
        if encoder is not None:
            build_encoder(encoder, clip_weights=clip_weights)
        for m in methods:
            if get_method(m).weights:
                cfg = preset("smoke")
                cfg.model.method, cfg.model.pretrained_weights = m, weights
                cfg.data.cameras = CAMERAS
                build_policy(RunConfig.from_dict(cfg.to_dict()))
    except (EncoderUnavailable, WeightsUnavailable) as e:
        raise ValueError(str(e)) from e


def main(argv=None) -> int:
    import maniskill_tasks

    parser = argparse.ArgumentParser(prog="python -m eval.protocol", description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--methods", nargs="+", default=["sgrv2", "pointnext-lfs"])
    parser.add_argument("--preset", default="cpu", choices=sorted(PRESETS))
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="training seeds (default: the preset's)")
    for name in PRESET_OVERRIDES:
        parser.add_argument(f"--{name.replace('_', '-')}", type=int, default=None, help="default: the preset's")
    from sgr.train_args import add_train_options

    add_train_options(parser, "encoder", "clip-weights", "weights", "yaw", "grounding")  # as sgr.train has them
    parser.add_argument("--out", default=None, help="run directory (default runs/<task>-<preset>)")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="discard what --out holds and start again (default: resume the same run, refuse another task or preset)",
    )
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--executor", default="local", choices=["local", "ray"])
    parser.add_argument("--ray-address", default=None, help="Ray cluster address (default: start a local one)")
    parser.add_argument("--videos", type=int, default=0, help="save this many rollouts per method as mp4")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--cameras", nargs="+", default=None)
    parser.add_argument(
        "--obstacles",
        choices=("robot", "scene"),
        default="robot",
        help="what the rollout's RRTConnect moves avoid: the robot's own links (default) or also the scene's "
        "point cloud (maniskill_tasks.keyframe.KeyframeActionWrapper)",
    )
    parser.add_argument(
        "--oracle",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="score the planner's own keyframes on the final episodes too (the 'oracle' row)",
    )
    args = parser.parse_args(argv)
    try:
        env_id = maniskill_tasks.resolve_task(args.task)
        from sgr.methods import method_names

        if ORACLE in args.methods:
            raise ValueError(f"{ORACLE!r} is not a trained method; its row is on by default (--no-oracle drops it)")
        unknown = [m for m in args.methods if m not in method_names()]
        if unknown:
            raise ValueError(f"unknown method(s) {unknown}; choose from {list(method_names())}")
        preset = PRESETS[args.preset]
        if args.seeds:
            preset = replace(preset, seeds=tuple(args.seeds))
        changes = {k: getattr(args, k) for k in PRESET_OVERRIDES if getattr(args, k) is not None}
        if args.yaw is not None:
            changes["yaw_deg"] = args.yaw
        if changes:
            preset = replace(preset, **changes)  # validated again in ProtocolPreset.__post_init__
        if args.workers < 1:
            raise ValueError(f"--workers {args.workers}: must be >= 1")
        check_train_options(args.methods, args.encoder, args.clip_weights, args.weights)
    except ValueError as e:
        print(f"eval.protocol: {e}", file=sys.stderr)
        return 2
    run = Path(args.out or f"runs/{env_id[:-3]}-{args.preset}")
    from sgr.paths import check_out_dir

    try:
        check_out_dir(run)  # a file, or a path that cannot be made or written: one line
    except ValueError as e:
        print(f"eval.protocol: {e}", file=sys.stderr)
        return 2
    proto = Protocol(
        env_id,
        args.methods,
        preset,
        run,
        Runner(args.executor, args.workers, args.ray_address),
        device=args.device,
        cameras=args.cameras,
        videos=args.videos,
        oracle=args.oracle,
        obstacles=args.obstacles,
        train_options=dict(
            encoder=args.encoder, clip_weights=args.clip_weights, weights=args.weights, grounding=args.grounding
        ),
    )
    from sgr.paths import RunInUse

    try:
        results = proto.execute(overwrite=args.overwrite)  # checks the run's identity before anything else
    except (ProtocolMismatch, RunInUse) as e:
        print(f"eval.protocol: {e}", file=sys.stderr)
        return 2
    print((run / "leaderboard.md").read_text())
    print(
        f"results: {run / 'results.json'}  episodes: {proto.episodes_path}  plots: {run / 'success.png'}, "
        f"{run / 'checkpoints.png'}  ({results['seconds']} s)"
    )
    return 0


cli = command(main, "eval.protocol")

if __name__ == "__main__":
    cli()
