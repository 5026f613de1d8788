"""One protocol run: identity, training, checkpoint selection, final episodes, results."""

from __future__ import annotations

import json
import os
import statistics
from dataclasses import asdict, replace
from pathlib import Path

from tqdm import tqdm

from eval.protocol.executor import Runner
from eval.protocol.pipeline import ORACLE, ensure_all_trained, ensure_dataset, train_dir
from eval.protocol.presets import DEMO_SEED_START, FINAL_SEED_START, SELECT_SEED_START, ProtocolPreset, Unit
from eval.protocol.records import (
    RunClock,
    _key,
    _rate,
    _recorded_options,
    _top_reasons,
    latest_episodes,
    load_episodes,
)
from sgr.utils.identity import differences
from sgr.utils.phases import merged, phase, recording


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
        train_root: Path | None = None,
        compile: bool = False,
        final_start: int = FINAL_SEED_START,
        train_jobs: int = 1,
    ):
        from maniskill_tasks import GENERALIZATION_TASKS
        from maniskill_tasks.base import CAMERAS

        if device == "auto":
            import torch

            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.env_id, self.methods, self.preset, self.run = env_id, methods, preset, Path(run)
        self.runner, self.device, self.progress, self.videos = runner, device, progress, videos
        self.cameras = tuple(cameras or CAMERAS)
        self.splits = ("seen", "unseen") if env_id in GENERALIZATION_TASKS and preset.scenes == "new" else ("seen",)
        """the training scenes (``scenes="demos"``) are all of the seen split"""
        self.episodes_path = self.run / "episodes.jsonl"
        self.train_root = Path(train_root) if train_root is not None else self.run
        """where ``train/<method>/seed<s>`` lies: the run itself, or a multi-task run's root"""
        self.oracle = oracle
        self.compile = compile
        if train_jobs < 1:
            raise ValueError(f"train_jobs={train_jobs}: must be >= 1")
        self.train_jobs = train_jobs
        """how many of the run's trainings go at once (``ensure_all_trained``; not part of its identity)"""
        if final_start < 0:
            raise ValueError(f"final_start={final_start}: an episode seed is >= 0")
        self.final_start = final_start
        """the first final episode seed (``FINAL_SEED_START``; another for a run re-scored on scenes of its
        own, ``eval.rescore``)"""
        """``sgr.train --compile`` for every training (not part of the run's identity: the same computation)"""
        given = {k: v for k, v in (train_options or {}).items() if v is not None}
        self.train_options = {"grounding": "auto", **given}
        """``sgr.train`` options beyond the preset: ``encoder``, ``clip_weights``, ``weights``,
        ``rotation_pool``, ``grounding`` (recorded even at its default, ``auto``)"""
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
        from sgr.utils.paths import open_jsonl_for_append

        with open_jsonl_for_append(self.episodes_path, "eval.protocol") as f:
            for rec in self.runner.map(todo, self.env_id, self.train_root, self.cameras, self.device, self.obstacles):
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

    def trainer_options(self) -> dict:
        """What every training of the run gets beyond the preset: the recorded options, and ``compile``."""
        return {**self.train_options, **({"compile": True} if self.compile else {})}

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
                    final_start=self.final_start,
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
        options = dict(old.get("train_options", {}))
        old_id = dict(
            env_id=old.get("env_id"),
            preset={  # fields added since: their defaults (the rotation weight was a training option)
                "scenes": "new",
                "color_drop": None,
                "loss_rot": options.pop("loss_rot", None),
                **{k: v for k, v in (old.get("preset") or {}).items() if k != "seeds"},
            },
            cameras=old.get("cameras"),
            splits=old.get("splits"),
            train_options=_recorded_options(options, old.get("env_id")),
            obstacles=old.get("obstacles", "robot"),  # runs before the option planned around the robot only
            final_start=recorded_final_start(old),
        )
        new_id = self.identity()
        return (
            differences(old_id, new_id, ["env_id"])
            + differences(old_id["preset"], new_id["preset"])
            + differences(old_id, new_id, ["cameras", "splits", "train_options", "obstacles", "final_start"])
        )

    def execute(self, overwrite: bool = False) -> dict:
        """Run (or resume) the protocol, the one writer of ``self.run`` while it runs (``RUN/.lock``:
        another process on it meets :class:`sgr.utils.paths.RunInUse`); ``overwrite`` first discards what
        the run directory holds."""
        from sgr.utils.paths import clear_dir, run_lock

        with run_lock(self.run):
            if overwrite:
                clear_dir(self.run)
            return self._execute()

    def _execute(self) -> dict:
        p = self.preset
        self.write_identity()
        with RunClock(self.run / "results.json") as clock, recording() as timed:
            ds = (
                None
                if not self.methods
                else ensure_dataset(  # the oracle alone needs no demos
                    self.env_id,
                    self.run,
                    p.demos,
                    self.runner.workers,
                    self.cameras,
                    self.progress,
                    every_n=p.every_n,
                )
            )
            ckpts = ensure_all_trained(
                self.run,
                [ds],
                [(m, s) for m in self.methods for s in p.seeds],
                p,
                self.device,
                self.cameras,
                self.trainer_options(),
                self.progress,
                jobs=self.train_jobs,
            )
            with phase("selection episodes"):
                recs = self.select(ckpts)
            chosen = {key: choose(self.select_rates(recs, key, cs), p) for key, cs in ckpts.items()}
            with phase("final episodes"):
                results = self.finish(recs, chosen)
            self.runner.close()
            results["seconds"] = clock.seconds()
            results["phases"] = merged(self.earlier_phases(), timed.seconds)
            self.write_results(results, recs, chosen)
        return results

    def earlier_phases(self) -> dict:
        """The phase seconds an earlier invocation of this run recorded in ``results.json`` (a resumed
        run's breakdown covers every invocation that finished)."""
        try:
            old = json.loads((self.run / "results.json").read_text())
        except (OSError, ValueError):
            return {}
        return old.get("phases") if isinstance(old, dict) and isinstance(old.get("phases"), dict) else {}

    def write_identity(self, **extra) -> None:
        """Refuse a run directory of another protocol; record this one's ``protocol.json``. A run that
        already holds methods or seeds keeps them: ``self.methods`` and ``self.preset.seeds`` become
        the union, so the rest of the run scores every one of them."""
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
            # and score them all: what the run already holds (trained, episodes recorded) is read, not
            # repeated, so results.json covers every method and seed of the run
            self.methods, self.preset = methods, recorded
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
                    **self.recorded_episode_seeds(),
                    **extra,
                ),
                indent=2,
            )
        )

    def episode_seeds(self, phase: str) -> list[int]:
        """The episode seeds of ``phase`` (``select``, ``final``): seeds of their own from
        ``SELECT_SEED_START`` / ``FINAL_SEED_START``, or with ``scenes="demos"`` the first of the
        training demos' seeds (the scenes the method was fitted on)."""
        p = self.preset
        n = p.select_episodes if phase == "select" else p.final_episodes
        if p.scenes == "demos":
            summary = self.train_root / "demos" / self.env_id / "summary.json"
            return json.loads(summary.read_text())["seeds"][:n] if summary.exists() else []
        start = SELECT_SEED_START if phase == "select" else self.final_start
        return [start + i for i in range(n)]

    def recorded_episode_seeds(self) -> dict:
        """What ``protocol.json`` says of the episode seeds (before any demo exists)."""
        p = self.preset
        if p.scenes == "demos":
            where = f"the first of the demo seeds in demos/{self.env_id}/summary.json"
            return dict(select_episode_seeds=where, final_episode_seeds=where)
        return dict(
            select_episode_seeds=[SELECT_SEED_START, SELECT_SEED_START + p.select_episodes],
            final_episode_seeds=[self.final_start, self.final_start + p.final_episodes],
        )

    def select(self, ckpts: dict) -> list[dict]:
        """Run the selection episodes of the last ``last_k`` checkpoints of every (method, seed);
        returns every record of the run so far (one per episode)."""
        p = self.preset
        recs = latest_episodes(load_episodes(self.episodes_path))
        units = [
            Unit(m, s, step, "seen", seed, "select")
            for (m, s), cs in ckpts.items()
            for step, _ in cs[-p.last_k :]
            for seed in self.episode_seeds("select")
        ]
        self._record(recs, units, f"{self.env_id} select")
        return recs

    def select_rates(self, recs: list[dict], key: tuple, ckpts: list) -> dict[int, float]:
        """Selection success (%) of each of the last ``last_k`` checkpoints of ``key`` = (method, seed)."""
        m, s = key
        return {
            step: _rate(
                [
                    r
                    for r in recs
                    if r["method"] == m and r["seed"] == s and r["checkpoint"] == step and r["phase"] == "select"
                ]
            )
            for step, _ in ckpts[-self.preset.last_k :]
        }

    def finish(self, recs: list[dict], chosen: dict) -> dict:
        """Run the final episodes of the chosen checkpoints (and the oracle's); the results."""
        final = [
            Unit(m, s, st, split, seed, "final")
            for (m, s), sts in chosen.items()
            for st in sts
            for split in self.splits
            for seed in self.episode_seeds("final")
        ]
        if self.oracle:  # the same final episodes, keyframes from the planner
            final += [
                Unit(ORACLE, 0, 0, split, seed, "final")
                for split in self.splits
                for seed in self.episode_seeds("final")
            ]
        self._record(recs, final, f"{self.env_id} final")
        # an oracle recorded by an earlier invocation (``--methods oracle``) stays in the results
        oracle = self.oracle or any(r["method"] == ORACLE and r["phase"] == "final" for r in recs)
        return self.aggregate(latest_episodes(recs), chosen, oracle)

    def write_results(self, results: dict, recs: list[dict], chosen: dict) -> None:
        """``results.json``, ``leaderboard.md``, the plots (and the videos)."""
        (self.run / "results.json").write_text(json.dumps(results, indent=2))
        from eval.leaderboard import plot_checkpoints, plot_success, render_markdown

        (self.run / "leaderboard.md").write_text(render_markdown([results]))
        plot_success([results], self.run / "success.png")
        plot_checkpoints(latest_episodes(recs), self.run / "checkpoints.png")
        if self.videos:
            self.record_videos(chosen)

    def aggregate(self, recs: list[dict], chosen: dict, oracle: bool) -> dict:
        out = {
            "env_id": self.env_id,
            "preset": asdict(self.preset),
            "splits": list(self.splits),
            "methods": {},
        }
        if oracle:
            chosen = {**chosen, **{(ORACLE, s): [0] for s in self.preset.seeds[:1]}}
        for m in self.methods + ([ORACLE] if oracle else []):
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
            path = dict(checkpoint_paths(train_dir(self.train_root, m, s)))[step]
            policy = load_policy(path, device=self.device)
            for split in self.splits:
                ev = Evaluator(
                    self.env_id,
                    split=split,
                    cameras=self.cameras,
                    video_dir=str(self.run / "videos" / m),
                    obstacles=self.obstacles,
                )
                for seed in self.episode_seeds("final")[: self.videos]:
                    ev.run(policy, seed, video_name=f"{split}_seed{seed}")
                ev.close()


def recorded_final_start(protocol: dict) -> int:
    """The first final episode seed a ``protocol.json`` records (``FINAL_SEED_START`` for a run that scores
    its demos' scenes, and for one recorded before the field)."""
    seeds = protocol.get("final_episode_seeds")
    return int(seeds[0]) if isinstance(seeds, list) and seeds else FINAL_SEED_START


def choose(rates: dict[int, float], preset: ProtocolPreset) -> list[int]:
    """The ``top_k`` checkpoints by selection success (the later one on a tie)."""
    return sorted(rates, key=lambda st: (-rates[st], -st))[: preset.top_k]


def check_train_options(
    methods: list[str],
    encoder: str | None,
    clip_weights: str | None,
    weights: str | None,
    feat_drop: float | None = None,
) -> None:
    """Load what the methods will need (encoder, CLIP weights, backbone weights) and check a feature
    drop (a probability, for methods with a semantic branch) before any demo is recorded; ``ValueError``
    with one line otherwise."""
    from maniskill_tasks.base import CAMERAS
    from sgr.config import RunConfig, preset
    from sgr.nn.encoders import EncoderUnavailable, build_encoder, encoder_names
    from sgr.policies import WeightsUnavailable, build_policy, get_method

    if feat_drop is not None:
        if not 0 <= feat_drop <= 1:
            raise ValueError(f"--feat-drop {feat_drop}: must be a probability in [0, 1]")
        plain = [m for m in methods if feat_drop > 0 and not get_method(m).semantic_branch]
        if plain:
            has, them = ("has", "it") if len(plain) == 1 else ("have", "them")
            raise ValueError(
                f"--feat-drop: {', '.join(plain)} {has} no semantic branch to drop; run {them} without the flag"
            )
    if encoder is not None and encoder not in encoder_names():
        raise ValueError(f"--encoder {encoder!r}: choose from {', '.join(encoder_names())}")
    if clip_weights is not None and encoder != "clip-rn50":
        raise ValueError("--clip-weights is for --encoder clip-rn50; pass both")
    try:
        if encoder is not None:
            build_encoder(encoder, clip_weights=clip_weights)
        for m in methods:
            if get_method(m).weights:
                cfg = preset("smoke", m)
                cfg.model.pretrained_weights = weights
                cfg.data.cameras = CAMERAS
                build_policy(RunConfig.from_dict(cfg.to_dict()))
    except (EncoderUnavailable, WeightsUnavailable) as e:
        raise ValueError(str(e)) from e
