"""The paper's reported success rates (%), mean over 3 seeds, for the leaderboard's
reference column. RLBench tasks; ours are ManiSkill3 ports, so the numbers are a
reference, not a target to match.

Table 1 (single task) and the generalization table (Fig. 4, right). Method ids are
this project's ``--method`` ids.
"""

SINGLE_TASK = {  # Table 1
    "OpenMicrowave-v1": {
        "r3m": 7.0,
        "clip-2d": 9.1,
        "pointnext-ulip": 9.4,
        "pointnext-lfs": 17.0,
        "peract": 26.9,
        "sgr": 52.6,
    },
    "OpenDoor-v1": {
        "r3m": 24.2,
        "clip-2d": 68.4,
        "pointnext-ulip": 60.0,
        "pointnext-lfs": 63.8,
        "peract": 47.8,
        "sgr": 80.2,
    },
    "WaterPlants-v1": {
        "r3m": 1.2,
        "clip-2d": 4.1,
        "pointnext-ulip": 10.4,
        "pointnext-lfs": 28.2,
        "peract": 41.7,
        "sgr": 40.2,
    },
    "ToiletSeatUp-v1": {
        "r3m": 59.7,
        "clip-2d": 40.1,
        "pointnext-ulip": 63.0,
        "pointnext-lfs": 52.7,
        "peract": 67.1,
        "sgr": 80.1,
    },
    "PhoneOnBase-v1": {
        "r3m": 0.0,
        "clip-2d": 7.3,
        "pointnext-ulip": 35.6,
        "pointnext-lfs": 65.9,
        "peract": 0.0,
        "sgr": 81.1,
    },
    "PutBooksOnBookshelf-v1": {
        "r3m": 15.3,
        "clip-2d": 38.0,
        "pointnext-ulip": 41.8,
        "pointnext-lfs": 53.1,
        "peract": 63.7,
        "sgr": 84.8,
    },
    "TakeUmbrellaOutOfStand-v1": {
        "r3m": 28.3,
        "clip-2d": 66.7,
        "pointnext-ulip": 49.8,
        "pointnext-lfs": 95.1,
        "peract": 94.4,
        "sgr": 94.7,
    },
    "OpenFridge-v1": {
        "r3m": 4.7,
        "clip-2d": 7.4,
        "pointnext-ulip": 15.3,
        "pointnext-lfs": 7.3,
        "peract": 10.1,
        "sgr": 34.8,
    },
}

GENERALIZATION = {  # Fig. 4 (right): (seen, unseen)
    "ReachTarget-v1": {
        "r3m": (20.2, 5.5),
        "clip-2d": (42.0, 17.7),
        "pointnext-lfs": (99.7, 4.0),
        "densefusion": (71.8, 9.5),
        "sgr": (94.0, 36.8),
    },
    "SlideBlockToColorTarget-v1": {
        "r3m": (11.0, 3.0),
        "clip-2d": (49.0, 16.3),
        "pointnext-lfs": (96.5, 6.2),
        "densefusion": (26.5, 16.5),
        "sgr": (97.7, 43.0),
    },
    "ReachShape-v1": {
        "r3m": (78.1, 6.7),
        "clip-2d": (95.5, 0.2),
        "pointnext-ulip": (45.9, 6.7),
        "pointnext-lfs": (99.8, 1.8),
        "densefusion": (99.3, 3.8),
        "sgr": (99.9, 27.7),
    },
}


def paper_figure(env_id: str, method: str, split: str = "seen") -> float | None:
    """The paper's success rate (%) for ``method`` on the RLBench counterpart, or None."""
    if env_id in GENERALIZATION:
        pair = GENERALIZATION[env_id].get(method)
        return None if pair is None else pair[0 if split == "seen" else 1]
    return SINGLE_TASK.get(env_id, {}).get(method)


def paper_methods() -> list[str]:
    """Every method the paper gives a figure for (``eval.leaderboard --paper`` takes these), sorted."""
    names = {m for row in SINGLE_TASK.values() for m in row} | {m for row in GENERALIZATION.values() for m in row}
    return sorted(names)
