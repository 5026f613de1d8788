"""What the protocol makes before it evaluates: demos, the dataset, trained checkpoints."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

from eval.protocol.presets import DEMO_SEED_START, ProtocolPreset

ORACLE = "oracle"
"""the planner's own keyframes through the same rollout loop: the upper bound of a keyframe policy"""


def ensure_dataset(
    env_id: str,
    root: Path,
    num_demos: int,
    workers: int,
    cameras,
    progress: bool,
    every_n: int = 10,
    seed_start: int = DEMO_SEED_START,
) -> Path:
    """Demos under ``root/demos``, the dataset under ``root/data/<env_id>``; made when missing.
    ``seed_start``: the first scene seed tried (the training demos': :data:`DEMO_SEED_START`)."""
    from demos.build_dataset import BuildConfig, build
    from demos.generate import GenerateConfig, generate
    from sgr.utils.phases import phase

    demo_dir = root / "demos" / env_id
    summary = demo_dir / "summary.json"
    if not summary.exists() or json.loads(summary.read_text())["succeeded"] < num_demos:
        with phase("demos"):
            generate(
                GenerateConfig(
                    env_id,
                    num=num_demos,
                    seed_start=seed_start,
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
        with phase("dataset rendering"):
            build(
                BuildConfig(str(demo_dir), str(ds), every_n=every_n, cameras=tuple(cameras), workers=workers),
                progress=progress,
            )
    return ds


class TrainingFailed(RuntimeError):
    """A method's training stopped on bad input or a non-finite loss; the message names the run."""


def train_dir(run: Path, method: str, seed: int) -> Path:
    return run / "train" / method / f"seed{seed}"


def ensure_trained(
    run: Path,
    datasets: list[Path],
    method: str,
    seed: int,
    preset: ProtocolPreset,
    device: str,
    cameras,
    options: Mapping[str, Any] | None = None,
    progress: bool = True,
) -> list[tuple[int, Path]]:
    """Train (or resume) one method/seed on ``datasets`` (several: one multi-task agent); returns its
    checkpoints ``[(step, path)]`` by step.
    ``options``: more :class:`sgr.train.TrainArgs` fields (encoder, weights, grounding);
    ``progress``: the trainer's progress bars (its caches' and its steps')."""
    from sgr import train as trainer
    from sgr.checkpoint import checkpoint_paths
    from sgr.utils.phases import phase

    out = train_dir(run, method, seed)
    ckpts = checkpoint_paths(out)
    if not ckpts or ckpts[-1][0] < preset.iters:
        args = trainer.TrainArgs(
            dataset=tuple(str(d) for d in datasets),
            out=str(out),
            method=method,
            preset=preset.train_preset,
            iters=preset.iters,
            save_every=preset.save_every,
            device=device,
            seed=seed,
            cameras=tuple(cameras),
            yaw=preset.yaw_deg,
            color_drop=preset.color_drop,
            loss_rot=preset.loss_rot,
            no_progress=not progress,
            **dict(options or {}),
        )
        try:
            with phase(f"training {method} seed {seed}"):  # its caches are phases of their own
                trainer.run(args)
        except trainer.USER_ERRORS as e:
            raise TrainingFailed(f"training {method} seed {seed} failed: {e} (run directory {out})") from e
        ckpts = checkpoint_paths(out)
    return ckpts
