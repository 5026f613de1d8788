"""``RUN/episodes.jsonl``: reading the records, which count, and the rates and reasons they give."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping


def load_episodes(path: Path) -> list[dict]:
    """Records of ``episodes.jsonl``; a line cut short by a kill is ignored (and set aside, so its
    episode runs again, when the protocol next appends: ``sgr.utils.paths.open_jsonl_for_append``)."""
    from sgr.utils.paths import read_jsonl

    return read_jsonl(path)


def seconds_before(path: Path) -> float:
    """The ``seconds`` a run's summary (``results.json``, ``curve.json``) recorded, 0.0 without one: what
    the run's earlier invocations spent, so that a rerun, which may only read what was recorded or add
    a method, writes the run's whole cost rather than its own."""
    import json

    try:
        return float(json.loads(Path(path).read_text()).get("seconds", 0.0))
    except (OSError, ValueError, AttributeError):
        return 0.0


class RunClock:
    """The seconds a run has cost over all its invocations, a killed one's included.

    ``seconds_before`` reads what a finished invocation wrote into the run's summary; an invocation
    killed before it wrote one (a session ended, Ctrl-C, the machine went away) would lose its
    seconds. While the clock runs it writes the run's total so far beside the summary (``.NAME.clock``,
    every ``every_s`` seconds from a daemon thread, and on leaving by an exception), and a later
    invocation starts from the larger of the two: a kill loses at most ``every_s`` seconds. Leaving the
    ``with`` block normally, after the summary holds :meth:`seconds`, removes the clock file.
    """

    def __init__(self, summary: Path, every_s: float = 30.0):
        self.summary = Path(summary)
        self.path = self.summary.with_name(f".{self.summary.name}.clock")
        self.every_s = every_s

    def __enter__(self) -> RunClock:
        import threading
        import time

        self.before = max(seconds_before(self.summary), seconds_before(self.path))
        self._t0 = time.perf_counter()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._tick, name="run-clock", daemon=True)
        self._thread.start()
        return self

    def seconds(self) -> float:
        """The run's total: earlier invocations' and this one's so far, rounded to 0.1 s."""
        import time

        return round(self.before + time.perf_counter() - self._t0, 1)

    def _write(self) -> None:
        import json

        from sgr.utils.interrupt import commit, scratch

        tmp = scratch(self.path.with_name(self.path.name + ".tmp"))
        tmp.write_text(json.dumps({"seconds": self.seconds()}))
        commit(tmp, self.path)

    def _tick(self) -> None:
        while not self._stop.wait(self.every_s):
            try:
                self._write()
            except OSError:  # a full disk or a removed run: the summary still gets the seconds
                pass

    def __exit__(self, exc_type, exc, tb) -> bool:
        self._stop.set()
        self._thread.join()
        if exc_type is None:
            self.path.unlink(missing_ok=True)
        else:
            try:
                self._write()
            except OSError:
                pass
        return False


def _key(rec: dict) -> tuple:
    return (rec["method"], rec["seed"], rec["checkpoint"], rec["split"], rec["episode_seed"], rec["phase"])


def latest_episodes(records: list[dict]) -> list[dict]:
    """One record per episode, the last one written (an episode that ended in an ``error`` and
    ran again is counted by its rerun)."""
    return list({(r.get("task"), *_key(r)): r for r in records}.values())  # records of several runs too


def _scored(records: list[dict]) -> list[dict]:
    """The records that count in a success rate: finished episodes, not errors."""
    return [r for r in records if not r.get("error")]


def _rate(records: list[dict]) -> float:
    records = _scored(records)
    return 100.0 * sum(r["success"] for r in records) / len(records) if records else float("nan")


def _recorded_options(options: Mapping[str, Any], env_id: str) -> dict:
    """A run's recorded training options in today's terms. Runs recorded before ``--grounding
    auto`` became the default wrote no grounding unless it was on, and then none meant off:
    what ``auto`` is too, but for a relational task (``RELATIONAL``), where auto is on."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    out = dict(options or {})
    if "grounding" not in out:
        spec = REGISTERED_ENVS.get(env_id)  # every task of this package has RELATIONAL (SGRViews)
        out["grounding"] = "off" if spec is not None and spec.cls.RELATIONAL else "auto"
    return out


def _top_reasons(eps: list[dict], k: int = 3) -> dict:
    from collections import Counter

    reasons = Counter((r["failure_reason"] or "").split(":")[0] for r in _scored(eps) if not r["success"])
    return dict(reasons.most_common(k))


POSITION_TOLERANCE_M = 0.03
"""a decision's position this far (metres) from the oracle's keyframe counts as off"""
ROTATION_TOLERANCE_DEG = 15.0
"""a decision's orientation this far (degrees) from the oracle's keyframe counts as off"""
WRONG_OBJECT_TOLERANCE_M = 0.05
"""a decision's position this close (metres) to another object's (``distractors``) went for that
object; the reach tasks keep their objects at least 0.11 m apart"""
FAILURE_CATEGORIES = (
    "wrong object",
    "grasp missed",
    "position off",
    "rotation off",
    "half turn",
    "gripper off",
    "no plan",
    "ran out of decisions",
    "time limit",
    "policy error",
)
"""what :func:`failure_category` calls a failed episode, in the order the tables list them"""


def _angle_deg(q1, q2) -> float:
    import math

    dot = abs(sum(a * b for a, b in zip(q1, q2)))
    return math.degrees(2 * math.acos(min(1.0, dot)))


def _half_turned(q) -> list[float]:
    """``q`` (w, x, y, z) turned 180 degrees about its own z axis, the Panda hand's approach axis:
    ``q * (0, 0, 0, 1)``. The two fingers are alike, so it is the same grasp. The twin of
    ``maniskill_tasks.keyframe.half_turned``, kept here in plain Python so that reading records
    never imports the simulator (``maniskill_tasks`` brings in ManiSkill and SAPIEN)."""
    w, x, y, z = q
    return [-z, y, -x, w]


def failure_category(rec: dict, oracle: dict | None = None) -> str | None:
    """Why a failed episode failed: None for a success or an error (counted apart).

    A keyframe within :data:`WRONG_OBJECT_TOLERANCE_M` of one of the task's other objects (the
    episode's ``distractors``, where the task records them) is a ``wrong object``: the policy
    found an object but not the instructed one, a failure of grounding, not of localisation.

    With the oracle's record of the same episode (``actions`` of both: the planner's keyframes
    in the same scene), the first decision where the policy's keyframe leaves the oracle's
    names the failure: ``grasp missed`` (the position is off where the oracle closes the
    gripper), ``position off`` (more than :data:`POSITION_TOLERANCE_M`), ``rotation off``
    (more than :data:`ROTATION_TOLERANCE_DEG`), ``half turn`` (off, but within that of the oracle's
    orientation turned 180 degrees about the approach axis: the same grasp with the fingers
    swapped, which the wrist reaches only by turning half round and the planner often cannot),
    ``gripper off``. Otherwise (no oracle record, no
    actions recorded, or every decision matched) the rollout's reason: ``no plan``, ``ran out of
    decisions``, ``time limit`` or ``policy error``."""
    import math

    if rec.get("success") or rec.get("error"):
        return None
    mine, ref = rec.get("actions") or [], (oracle or {}).get("actions") or []
    others = rec.get("distractors") or []
    for i, a in enumerate(mine):
        if None in a:  # a non-finite keyframe: the rollout's reason says it
            break
        if any(math.dist(a[:3], o) <= WRONG_OBJECT_TOLERANCE_M for o in others):
            return "wrong object"
        if i >= len(ref):
            continue
        b = ref[i]
        if None in b:
            break
        if math.dist(a[:3], b[:3]) > POSITION_TOLERANCE_M:
            return "grasp missed" if b[7] < 0.5 else "position off"
        if _angle_deg(a[3:7], b[3:7]) > ROTATION_TOLERANCE_DEG:
            return "half turn" if _angle_deg(a[3:7], _half_turned(b[3:7])) <= ROTATION_TOLERANCE_DEG else "rotation off"
        if (a[7] >= 0.5) != (b[7] >= 0.5):
            return "gripper off"
    reason = rec.get("failure_reason") or ""
    if reason.startswith("no success within"):
        return "ran out of decisions"
    if reason.startswith("time limit"):
        return "time limit"
    if "plan" in reason.split(":")[0] or "path" in reason:
        return "no plan"
    return "policy error"


def failure_counts(records: list[dict]) -> dict[tuple[str, str], dict[str, int]]:
    """``{(task, method): {category: count}}`` over the final episodes of ``records`` (the last
    record of each episode), each compared with the oracle's record of the same episode."""
    from collections import Counter

    final = [r for r in latest_episodes(records) if r.get("phase") == "final"]
    oracle = {(r.get("task"), r["split"], r["episode_seed"]): r for r in final if r["method"] == "oracle"}
    out: dict[tuple[str, str], Counter] = {}
    for r in final:
        if r["method"] == "oracle":
            continue
        cat = failure_category(r, oracle.get((r.get("task"), r["split"], r["episode_seed"])))
        counts = out.setdefault((r.get("task"), r["method"]), Counter())
        if cat:
            counts[cat] += 1
    return {k: dict(v) for k, v in out.items()}
