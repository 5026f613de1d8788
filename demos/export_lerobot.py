"""Demos as a LeRobotDataset v3.0: ``python -m demos.export_lerobot``.

    python -m demos.export_lerobot --demos demos_out/ReachShape-v1 --out lerobot/ReachShape \\
        [--camera-size 128] [--cameras front hand_camera] [--fps 20] [--overwrite]

ManiSkill does most of it, and is used for it:

1. its ``replay_trajectory`` (``--use-env-states -o rgb``) re-renders every step of the
   demos with the task's cameras at ``--camera-size``;
2. its LeRobot converter (``mani_skill.trajectory.convert_to_lerobot``) writes the v3.0
   layout: ``meta/info.json``, ``meta/stats.json``, ``meta/tasks.parquet``,
   ``meta/episodes/chunk-000/file-000.parquet``, ``data/chunk-000/file-000.parquet``
   (``action``, ``observation.state`` = the joint positions, ``timestamp``, indices) and one
   mp4 per episode and camera under ``videos/observation.images.<camera>/``.

What the converter lacks is added here: each episode's **language instruction** is its
task (the converter names one task for the whole dataset; ReachShape, ReachTarget and
SlideBlock have one instruction per scene), with ``task_index``, ``tasks.parquet``,
``total_tasks`` and the ``task_index`` statistics to match; and the **keyframes**: a
``keyframe`` column (True on a frame whose observation is the state at the end of a
planner move) and, per episode, ``keyframes`` (every keyframe's env step, the last one,
after the final action, included).

Requires ``pandas`` and ``pyarrow`` (installed by ``make setup``); ``lerobot`` itself does not
install beside this torch and Python, and is not needed to write the files.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any, Sequence

from sgr.utils import interrupt

TRAJ = "trajectories"


class ExportError(ValueError):
    """Input or output the export cannot use; the message names it and the fix."""


def _check_demos(demos: Path) -> dict:
    for name in (f"{TRAJ}.h5", f"{TRAJ}.json", "keyframes.json"):
        if not (demos / name).is_file():
            raise ExportError(f"--demos {demos}: no {name} (pass a directory demos.generate wrote, e.g. OUT/<Task>-v1)")
    meta = json.loads((demos / f"{TRAJ}.json").read_text())
    if not meta.get("episodes"):
        raise ExportError(f"--demos {demos}: {TRAJ}.json lists no episodes")
    return meta


def _instructions(env_id: str, split: str, seeds: list[int]) -> list[str]:
    """Each seed's language instruction, from a state-only reset (as the dataset builder has it)."""
    from demos.generate import make_env

    env = make_env(env_id, split)
    try:
        out = []
        for s in seeds:
            env.reset(seed=int(s))
            out.append(str(env.unwrapped.instructions[0]))
        return out
    finally:
        env.close()


def _replay(demos: Path, work: Path, meta: dict, camera_size: int, cameras: Sequence[str] | None) -> Path:
    """ManiSkill's replay of the demos' env states with RGB observations; the replayed .h5."""
    from mani_skill.trajectory import replay_trajectory

    import maniskill_tasks  # noqa: F401  (registers the tasks)

    work.mkdir(parents=True, exist_ok=True)
    shutil.copy2(demos / f"{TRAJ}.h5", work / f"{TRAJ}.h5")
    kwargs = dict(meta["env_info"]["env_kwargs"], camera_size=int(camera_size))
    if cameras:
        kwargs["cameras"] = list(cameras)
    meta = dict(meta, env_info=dict(meta["env_info"], env_kwargs=kwargs))
    (work / f"{TRAJ}.json").write_text(json.dumps(meta))
    argv = ["--traj-path", str(work / f"{TRAJ}.h5"), "-o", "rgb", "--save-traj", "--use-env-states"]
    replay_trajectory.main(replay_trajectory.parse_args(argv))
    found = sorted(work.glob(f"{TRAJ}.rgb.*.h5"))
    if not found:
        raise ExportError(f"ManiSkill's replay wrote no RGB trajectories in {work}")
    return found[0]


def _add_tasks_and_keyframes(root: Path, instructions: list[str], keyframes: list[list[int]], fps: int) -> None:
    """Per-episode tasks and the keyframe column/list on top of the converter's output."""
    import numpy as np
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    tasks = list(dict.fromkeys(instructions))  # first-seen order
    task_of = [tasks.index(t) for t in instructions]
    tdf = pd.DataFrame({"task_index": list(range(len(tasks)))}, index=tasks)
    tdf.index.name = None
    tdf.to_parquet(root / "meta" / "tasks.parquet", index=True)

    key_steps = [set(k) for k in keyframes]
    all_task_index = []
    for path in sorted((root / "data").rglob("*.parquet")):
        table = pq.read_table(path)
        ep = table.column("episode_index").to_numpy()
        frame = table.column("frame_index").to_numpy()
        ti = np.array([task_of[e] for e in ep], np.int64)
        is_key = np.array([int(f) in key_steps[e] for e, f in zip(ep, frame)], bool)
        table = table.set_column(table.schema.get_field_index("task_index"), "task_index", pa.array(ti, pa.int64()))
        table = table.set_column(
            table.schema.get_field_index("task"), "task", pa.array([instructions[e] for e in ep], pa.string())
        )
        table = table.append_column(pa.field("keyframe", pa.bool_()), pa.array(is_key, pa.bool_()))
        pq.write_table(table, path)
        all_task_index.append(ti)

    episodes = sorted((root / "meta" / "episodes").rglob("*.parquet"))
    for path in episodes:
        df = pd.read_parquet(path)
        idx = df["episode_index"].astype(int)
        df["tasks"] = [[instructions[i]] for i in idx]
        df["keyframes"] = [list(map(int, keyframes[i])) for i in idx]
        for stat in ("min", "max", "mean"):
            df[f"stats/task_index/{stat}"] = [[float(task_of[i]) if stat == "mean" else task_of[i]] for i in idx]
        df["stats/task_index/std"] = [[0.0] for _ in idx]
        df.to_parquet(path, index=False)

    ti = np.concatenate(all_task_index)
    stats_path = root / "meta" / "stats.json"
    stats = json.loads(stats_path.read_text())
    stats["task_index"] = {
        "mean": [float(ti.mean())],
        "std": [float(ti.std())],
        "max": [int(ti.max())],
        "min": [int(ti.min())],
        "count": [int(ti.size)],
    }
    stats_path.write_text(json.dumps(stats, indent=2))
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["total_tasks"] = len(tasks)
    info["features"]["keyframe"] = {"dtype": "bool", "shape": [1], "names": None, "fps": float(fps)}
    info_path.write_text(json.dumps(info, indent=2))


def export(
    demos: str | Path,
    out: str | Path,
    camera_size: int = 128,
    cameras: Sequence[str] | None = None,
    fps: int = 20,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Write the LeRobotDataset v3.0 of ``demos`` into ``out`` (built beside it, moved in when
    complete); returns ``meta/info.json``."""
    from mani_skill.trajectory import convert_to_lerobot as conv

    demos, out = Path(demos), Path(out)
    if camera_size < 16:
        raise ExportError(f"--camera-size {camera_size}: must be at least 16")
    if fps < 1:
        raise ExportError(f"--fps {fps}: must be at least 1")
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {out} is a file; pass a directory")
    if out.exists() and not overwrite:
        raise ExportError(f"--out {out} exists; pass --overwrite to replace it, or another --out")
    if not out.parent.is_dir():
        what = "is not a directory" if out.parent.exists() else "does not exist"
        raise ExportError(f"--out {out}: {out.parent} {what}; create it or pass another path")
    meta = _check_demos(demos)
    env_id = meta["env_info"]["env_id"]
    tmp = interrupt.scratch(out.with_name(f".{out.name}.partial"))
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        replayed = _replay(demos, tmp / "replay", meta, camera_size, cameras)
        rmeta = json.loads(replayed.with_suffix(".json").read_text())
        seeds = [int(e["episode_seed"]) for e in rmeta["episodes"]]
        if len(seeds) != len(meta["episodes"]):
            raise ExportError(f"ManiSkill's replay kept {len(seeds)} of {len(meta['episodes'])} demos of {demos}")
        split = meta["env_info"]["env_kwargs"].get("split", "seen")
        instructions = _instructions(env_id, split, seeds)
        logged = json.loads((demos / "keyframes.json").read_text())
        keyframes = [[int(k["step"]) for k in logged[str(s)]] for s in seeds]
        dataset = tmp / "dataset"
        args = conv.Args(
            traj_path=str(replayed),
            output_dir=str(dataset),
            fps=fps,
            task_name=env_id,
            image_size=f"{camera_size}x{camera_size}",
            robot_type="panda",
        )
        if conv.main(args) != 0:
            raise ExportError(f"ManiSkill's LeRobot converter failed on {replayed} (its log above says why)")
        _add_tasks_and_keyframes(dataset, instructions, keyframes, fps)
        if out.exists():
            shutil.rmtree(out)
        interrupt.commit(dataset, out)
    finally:
        interrupt.discard(tmp)
    return json.loads((out / "meta" / "info.json").read_text())


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m demos.export_lerobot", description=__doc__.splitlines()[0])
    ap.add_argument("--demos", required=True, help="a demos.generate directory (OUT/<Task>-v1)")
    ap.add_argument("--out", required=True, help="the LeRobot dataset directory to write")
    ap.add_argument("--camera-size", type=int, default=128, help="image side in pixels (default 128)")
    ap.add_argument("--cameras", nargs="+", default=None, help="cameras to render (default: the task's)")
    ap.add_argument("--fps", type=int, default=20, help="frames per second of the videos and timestamps")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    a = ap.parse_args(argv)
    try:
        info = export(a.demos, a.out, a.camera_size, a.cameras, a.fps, a.overwrite)
    except ExportError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(
        f"{a.out}: LeRobotDataset {info['codebase_version']}, {info['total_episodes']} episodes, "
        f"{info['total_frames']} frames, {info['total_tasks']} tasks"
    )
    return 0


cli = interrupt.command(main, "demos.export_lerobot")

if __name__ == "__main__":
    cli()
