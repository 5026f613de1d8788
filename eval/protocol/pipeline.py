"""What the protocol makes before it evaluates: demos, the dataset, trained checkpoints."""

from __future__ import annotations

import json
from dataclasses import replace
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


def _train_args(run, datasets, method, seed, preset, device, cameras, options, progress):
    from sgr import train as trainer

    return trainer.TrainArgs(
        dataset=tuple(str(d) for d in datasets),
        out=str(train_dir(run, method, seed)),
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


def _pending(run: Path, method: str, seed: int, preset: ProtocolPreset) -> bool:
    from sgr.checkpoint import checkpoint_paths

    ckpts = checkpoint_paths(train_dir(run, method, seed))
    return not ckpts or ckpts[-1][0] < preset.iters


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

    if _pending(run, method, seed, preset):
        args = _train_args(run, datasets, method, seed, preset, device, cameras, options, progress)
        try:
            with phase(f"training {method} seed {seed}"):  # its caches are phases of their own
                trainer.run(args)
        except trainer.USER_ERRORS as e:
            raise TrainingFailed(f"training {method} seed {seed} failed: {e} (run directory {args.out})") from e
    return checkpoint_paths(train_dir(run, method, seed))


def ensure_all_trained(
    run: Path,
    datasets: list[Path],
    keys: list[tuple[str, int]],
    preset: ProtocolPreset,
    device: str,
    cameras,
    options: Mapping[str, Any] | None = None,
    progress: bool = True,
    jobs: int = 1,
) -> dict[tuple[str, int], list[tuple[int, Path]]]:
    """:func:`ensure_trained` for every ``(method, seed)`` of ``keys``. ``jobs`` > 1: the unfinished
    ones train ``jobs`` at a time, each in a process of its own with ``cores // jobs`` torch threads
    (at least one), after this process has built the caches they read, one after another. On a CPU
    whose cores a single training leaves half idle (two threads speed a small step up far less than
    twice) that is the same work in less time; the weights are those of a run with that many
    threads, not bit for bit those of a two-thread run."""
    from sgr import train as trainer
    from sgr.checkpoint import checkpoint_paths
    from sgr.utils.phases import phase
    from sgr.utils.threads import threads_per_worker

    todo = [k for k in keys if _pending(run, *k, preset)]
    n = min(jobs, len(todo))
    if n < 2:
        return {k: ensure_trained(run, datasets, *k, preset, device, cameras, options, progress) for k in keys}
    args = {k: _train_args(run, datasets, *k, preset, device, cameras, options, progress=False) for k in todo}
    for (method, seed), a in args.items():  # the caches first: the trainings then only read them
        try:
            trainer.build_caches(a, progress=progress)
        except trainer.USER_ERRORS as e:
            raise TrainingFailed(f"training {method} seed {seed} failed: {e} (run directory {a.out})") from e
    threads = threads_per_worker(n)
    with phase(f"training, {n} at once"):
        _train_together({k: replace(a, threads=threads) for k, a in args.items()}, n, progress)
    return {k: checkpoint_paths(train_dir(run, *k)) for k in keys}


def _train_job(a, conn) -> None:
    """One training of :func:`ensure_all_trained`, in a worker process started with SIGINT ignored:
    Ctrl-C (sent to the whole process group) or SIGTERM stops it once it has imported, leaving no temporary
    file; its outcome goes back through ``conn``: None, a user error's message, ``"interrupted"`` or
    ``"terminated"``."""
    import signal

    from sgr import train as trainer
    from sgr.utils.interrupt import Terminated, answer_stop_signals, remove_scratch

    answer_stop_signals()  # imported: from here Ctrl-C (or SIGTERM) stops it cleanly
    try:
        trainer.run(a)
        conn.send(None)
    except trainer.USER_ERRORS as e:
        conn.send(str(e))
    except KeyboardInterrupt as e:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second SIGINT (the parent's) stays quiet
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        remove_scratch()
        conn.send("terminated" if isinstance(e, Terminated) else "interrupted")
    finally:
        conn.close()


def _logged_step(out: Path) -> int:
    """The last step ``out/metrics.jsonl`` logged (0 before the first)."""
    try:
        lines = (out / "metrics.jsonl").read_text().splitlines()
    except OSError:
        return 0
    for line in reversed(lines):
        try:
            return int(json.loads(line)["step"])
        except (ValueError, KeyError, TypeError):
            continue  # a line being written
    return 0


def _train_together(args: dict, n: int, progress: bool) -> None:
    """Run the trainings ``args`` (``(method, seed) -> TrainArgs``) ``n`` at a time
    (:mod:`sgr.utils.workers`' processes); one progress bar over all their steps; the first failure
    (bad input) stops the others and raises :class:`TrainingFailed`; Ctrl-C stops them all and raises
    ``KeyboardInterrupt`` (SIGTERM: its ``Terminated``)."""
    import time

    from tqdm import tqdm

    from sgr.utils import workers
    from sgr.utils.interrupt import Terminated

    waiting, running = list(args.items()), {}  # key -> (process, connection, start)
    total = sum(a.iters for a in args.values())
    desc = f"training {n} at once" if n == len(args) else f"training {len(args)}, {n} at once"
    bar = tqdm(total=total, desc=desc, unit="step", disable=not progress)
    try:
        while waiting or running:
            while waiting and len(running) < n:
                key, a = waiting.pop(0)
                recv, send = workers.context().Pipe(duplex=False)
                (proc,) = workers.start_processes(_train_job, [(a, send)], threads=a.threads)
                send.close()
                running[key] = (proc, recv, time.perf_counter())
            time.sleep(1.0)
            for key in [k for k, (proc, _, _) in running.items() if not proc.is_alive()]:
                proc, recv, start = running.pop(key)
                outcome = recv.recv() if recv.poll() else f"its process ended with status {proc.exitcode}"
                if outcome == "interrupted":
                    raise KeyboardInterrupt
                if outcome == "terminated":  # SIGTERM to the job: the parent says so even if its own comes later
                    raise Terminated
                if outcome is not None:
                    raise TrainingFailed(
                        f"training {key[0]} seed {key[1]} failed: {outcome} (run directory {args[key].out})"
                    )
                bar.write(f"trained {key[0]} seed {key[1]} in {time.perf_counter() - start:.1f} s")
            bar.n = min(total, sum(_logged_step(Path(a.out)) for a in args.values()))
            bar.refresh()
    finally:
        bar.close()
        # stopped by a failure or Ctrl-C: the others too. Ctrl-C reached them with this process (one
        # process group), a SIGINT sent to this process alone did not: wait a little, then forward it
        procs = [proc for proc, _, _ in running.values()]
        for proc in procs:
            proc.join(timeout=10)
        workers.stop_processes(procs, grace_s=120)
