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
    meta_path = p.with_suffix(".json")
    if not meta_path.is_file():
        raise ValueError(f"--traj-path {p}: no {meta_path.name} beside it (demos.generate writes both)")
    import json

    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{meta_path}: not valid JSON ({e}); record the demos again (demos.generate)") from None
    env_id = meta.get("env_info", {}).get("env_id") if isinstance(meta, dict) else None
    episodes = meta.get("episodes") if isinstance(meta, dict) else None
    if not isinstance(env_id, str) or not isinstance(episodes, list):
        raise ValueError(
            f"{meta_path}: not ManiSkill trajectory metadata (no env_info.env_id and episodes); "
            "record the demos again (demos.generate)"
        )
    if env_id not in maniskill_tasks.TASKS and env_id not in _registered():
        raise ValueError(f"{meta_path}: env {env_id!r} is not registered; choose a file of one of this project's tasks")
    bad = [i for i, ep in enumerate(episodes) if not isinstance(ep, dict) or "episode_id" not in ep]
    if bad:
        raise ValueError(f"{meta_path}: episode entries {bad[:3]} have no episode_id; record the demos again")


def _registered() -> set[str]:
    from mani_skill.utils.registration import REGISTERED_ENVS

    return set(REGISTERED_ENVS)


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
