"""ManiSkill's own ``replay_trajectory`` tool, with this project's tasks registered.

    python -m demos.replay --traj-path demos_out/ReachShape-v1/trajectories.h5 [--use-env-states] [...]

Takes exactly the arguments of ``python -m mani_skill.trajectory.replay_trajectory``
(``--help`` lists them), e.g. ``-o rgb+depth --save-traj`` to add observations.
"""

import sys

from mani_skill.trajectory import replay_trajectory

import maniskill_tasks  # noqa: F401  (registers the tasks before ManiSkill looks them up)


def main(argv=None) -> int:
    replay_trajectory.main(replay_trajectory.parse_args(argv))
    return 0


if __name__ == "__main__":
    from sgr.interrupt import run_main

    sys.exit(run_main(main, "demos.replay"))
