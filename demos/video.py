"""Record an mp4 of the motion-planning solution solving a task (ManiSkill's RecordEpisode).

    python -m demos.video --task OpenDoor [--seed 0] [--out videos]

Writes ``OUT/<env_id>/seed<seed>.mp4`` from the task's human render camera.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sgr.utils.interrupt import command


def record(env_id: str, seed: int, out: str | Path) -> Path:
    import gymnasium as gym
    from mani_skill.utils.wrappers.record import RecordEpisode

    import maniskill_tasks  # noqa: F401
    from demos.solutions import SOLUTIONS
    from maniskill_tasks.planner import Solver

    folder = Path(out) / env_id
    env = gym.make(env_id, obs_mode="none", control_mode="pd_joint_pos", render_mode="rgb_array")
    env = RecordEpisode(
        env, output_dir=str(folder), save_trajectory=False, save_video=True, save_on_reset=False, video_fps=30
    )
    try:
        env.reset(seed=seed)
        solver = Solver(env)
        solver.begin()
        SOLUTIONS[env_id](env, solver)
        name = f"seed{seed}"
        env.flush_video(name=name)
        if not solver.success():
            print(f"demos.video: note: seed {seed} was not solved", file=sys.stderr)
    finally:
        env.close()
    return folder / f"{name}.mp4"


def main(argv=None) -> int:
    import maniskill_tasks
    from maniskill_tasks.planner import PlanningFailed

    parser = argparse.ArgumentParser(prog="python -m demos.video", description=__doc__.splitlines()[0])
    parser.add_argument("--task", nargs="+", required=True, help="one or more tasks, or 'all'")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="videos")
    args = parser.parse_args(argv)
    from sgr.utils.paths import check_out_dir

    try:
        env_ids = (
            list(maniskill_tasks.TASKS)
            if args.task == ["all"]
            else [maniskill_tasks.resolve_task(t) for t in args.task]
        )
        check_out_dir(args.out)
        for env_id in env_ids:
            check_out_dir(Path(args.out) / env_id, "--out")
        for env_id in env_ids:
            print(f"wrote {record(env_id, args.seed, args.out)}")
    except (ValueError, PlanningFailed) as e:
        print(f"demos.video: {e}", file=sys.stderr)
        return 2
    return 0


cli = command(main, "demos.video")

if __name__ == "__main__":
    cli()
