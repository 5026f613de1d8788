"""ManiSkill's own ``replay_trajectory`` tool, with this project's tasks registered.

    python -m demos.replay --traj-path demos_out/ReachShape-v1/trajectories.h5 [--use-env-states] [...]

Takes exactly the arguments of ``python -m mani_skill.trajectory.replay_trajectory``
(``--help`` lists them), e.g. ``-o rgb+depth --save-traj`` to add observations.
"""

import sys
from pathlib import Path

from mani_skill.trajectory import replay_trajectory

import maniskill_tasks  # noqa: F401  (registers the tasks before ManiSkill looks them up)
from sgr.utils.interrupt import command


def check_trajectory(path: str) -> None:
    """``ValueError`` (one line) unless ``path`` is a readable trajectory file with its ``.json`` beside it."""
    import h5py

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"--traj-path {p}: no such file")
    try:
        with h5py.File(p, "r"):
            pass
    except OSError as e:
        raise ValueError(f"--traj-path {p}: not a readable HDF5 file ({e}); record it again (demos.generate)") from None
    if not p.with_suffix(".json").is_file():
        raise ValueError(f"--traj-path {p}: no {p.with_suffix('.json').name} beside it (demos.generate writes both)")


def main(argv=None) -> int:
    args = replay_trajectory.parse_args(argv)
    try:
        check_trajectory(args.traj_path)
    except ValueError as e:
        print(f"demos.replay: {e}", file=sys.stderr)
        return 2
    replay_trajectory.main(args)
    return 0


cli = command(main, "demos.replay")

if __name__ == "__main__":
    cli()
