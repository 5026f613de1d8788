"""Contact sheet of the four camera views of tasks.

    python -m maniskill_tasks.contact_sheet [--tasks ReachShape ReachTarget ...] [--seeds 0 1]
        [--camera-size 128] [--out tasks.png]

One row per (task, seed), one column per camera, the instruction in the row title.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np


def render_views(env_id: str, seed: int, camera_size: int = 128, split: str = "seen") -> tuple[dict, str]:
    """``{camera: (H, W, 3) uint8}`` at reset with ``seed``, and the instruction."""
    import maniskill_tasks  # noqa: F401  (registers the tasks)

    env = gym.make(env_id, obs_mode="rgb", camera_size=camera_size, split=split)
    try:
        obs, _ = env.reset(seed=seed)
        views = {cam: data["rgb"][0].cpu().numpy() for cam, data in obs["sensor_data"].items()}
        return views, env.unwrapped.instructions[0]
    finally:
        env.close()


def main(argv=None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import maniskill_tasks

    parser = argparse.ArgumentParser(
        prog="python -m maniskill_tasks.contact_sheet", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--tasks", nargs="+", default=list(maniskill_tasks.TASKS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--camera-size", type=int, default=128)
    parser.add_argument("--split", default="seen", choices=["seen", "unseen", "all"])
    parser.add_argument("--out", default="tasks.png")
    args = parser.parse_args(argv)
    try:
        env_ids = [maniskill_tasks.resolve_task(t) for t in args.tasks]
        out = Path(args.out)
        if out.is_dir() or out.suffix.lower() != ".png":
            raise ValueError(f"--out {out}: the contact sheet is a PNG file; pass a path ending in .png")
        if not out.parent.is_dir():
            raise ValueError(f"--out {out}: directory {out.parent} does not exist; create it or pass another path")
    except ValueError as e:
        print(f"contact_sheet: {e}", file=sys.stderr)
        return 2
    rows = [(e, s, *render_views(e, s, args.camera_size, args.split)) for e in env_ids for s in args.seeds]
    cams = list(rows[0][2])
    fig, axes = plt.subplots(len(rows), len(cams), figsize=(2.6 * len(cams), 2.8 * len(rows)), squeeze=False)
    for r, (env_id, seed, views, instruction) in enumerate(rows):
        for c, cam in enumerate(cams):
            ax = axes[r, c]
            ax.imshow(np.asarray(views[cam]))
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(cam, fontsize=9)
        axes[r, 0].set_ylabel(f'{env_id}\nseed {seed}\n"{instruction}"', fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}: {len(rows)} rows x {len(cams)} cameras")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # one line and the shell's status for SIGINT (as sgr.utils.interrupt.run_main)
        print("maniskill_tasks.contact_sheet: interrupted", file=sys.stderr)
        sys.exit(130)
