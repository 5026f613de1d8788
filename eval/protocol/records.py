"""``RUN/episodes.jsonl``: reading the records, which count, and the rates and reasons they give."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping


def load_episodes(path: Path) -> list[dict]:
    """Records of ``episodes.jsonl``; a line cut short by a kill is ignored (and set aside, so its
    episode runs again, when the protocol next appends: ``sgr.utils.paths.open_jsonl_for_append``)."""
    from sgr.utils.paths import read_jsonl

    return read_jsonl(path)


def _key(rec: dict) -> tuple:
    return (rec["method"], rec["seed"], rec["checkpoint"], rec["split"], rec["episode_seed"], rec["phase"])


def latest_episodes(records: list[dict]) -> list[dict]:
    """One record per episode, the last one written (an episode that ended in an ``error`` and
    ran again is counted by its rerun)."""
    return list({_key(r): r for r in records}.values())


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
