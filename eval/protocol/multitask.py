"""One agent for several tasks: ``python -m eval.protocol --tasks household``.

Each method and training seed is trained once on every task's dataset together (the trainer
samples the datasets task-balanced, with language on), then scored by the protocol on each
task: the selection episodes of every task choose the checkpoints by their mean success over
the tasks (one agent, one choice), and the final episodes of each task score them. The run::

    RUN/demos/<Task>-v1, RUN/data/<Task>-v1    every task's demos and dataset
    RUN/train/<method>/seed<s>                 the one agent of each method and seed
    RUN/tasks/<Task>/                          each task's protocol.json, episodes.jsonl, results.json
    RUN/protocol.json, RUN/results.json        the tasks, and every task's results with their average
    RUN/leaderboard.md                         one row per method, a column per task, the average
"""

from __future__ import annotations

import json
import os
import statistics
from pathlib import Path

from eval.protocol.executor import Runner
from eval.protocol.pipeline import ensure_all_trained, ensure_dataset
from eval.protocol.presets import ProtocolPreset
from eval.protocol.records import RunClock
from eval.protocol.run import Protocol, ProtocolMismatch, choose
from sgr.utils.phases import merged, phase, recording

TASK_GROUPS = ("household", "generalization")
"""names ``--tasks`` takes for a group of tasks (``maniskill_tasks.HOUSEHOLD_TASKS`` ...)"""


def resolve_tasks(names: list[str]) -> list[str]:
    """Task names or group names -> env ids, in order, each once; ``ValueError`` naming the choices."""
    import maniskill_tasks

    groups = {"household": maniskill_tasks.HOUSEHOLD_TASKS, "generalization": maniskill_tasks.GENERALIZATION_TASKS}
    out: list[str] = []
    for n in names:
        out += list(groups[n]) if n in groups else [maniskill_tasks.resolve_task(n)]
    out = list(dict.fromkeys(out))
    if len(out) < 2:
        raise ValueError(f"--tasks {' '.join(names)}: a multi-task run needs two tasks or more (one: --task)")
    return out


class MultiTaskProtocol:
    """The protocol for one agent of each method on ``env_ids`` (see the module docstring); the
    per-task protocols share its runner, options and training (``Protocol(train_root=run)``)."""

    def __init__(self, env_ids: list[str], methods: list[str], preset: ProtocolPreset, run: Path, runner: Runner, **kw):
        self.env_ids, self.methods, self.preset, self.run, self.runner = env_ids, methods, preset, Path(run), runner
        self.tasks = [
            Protocol(e, methods, preset, self.run / "tasks" / e.removesuffix("-v1"), runner, train_root=self.run, **kw)
            for e in env_ids
        ]

    def check_identity(self) -> list[str]:
        path = self.run / "protocol.json"
        if path.exists():
            try:
                old = json.loads(path.read_text()).get("env_ids")
            except ValueError as e:
                raise ProtocolMismatch(f"{path} is not readable JSON ({e}); pass a new --out, or --overwrite") from e
            if old != self.env_ids:
                return [f"env_ids: {old} -> {self.env_ids}"]
        return [d for t in self.tasks for d in t.check_identity()]

    def earlier_phases(self) -> dict:
        """The phase seconds an earlier invocation of this agent's run recorded (``results.json``)."""
        try:
            old = json.loads((self.run / "results.json").read_text())
        except (OSError, ValueError):
            return {}
        return old.get("phases") if isinstance(old, dict) and isinstance(old.get("phases"), dict) else {}

    def execute(self, overwrite: bool = False) -> dict:
        from sgr.utils.paths import clear_dir, run_lock

        with run_lock(self.run):
            if overwrite:
                clear_dir(self.run)
            return self._execute()

    def _execute(self) -> dict:
        p, first = self.preset, self.tasks[0]
        diff = self.check_identity()
        if diff:
            raise ProtocolMismatch(
                f"--out {self.run} holds another protocol run ({'; '.join(diff[:3])}); pass a "
                "new --out, or --overwrite to discard it"
            )
        self.run.mkdir(parents=True, exist_ok=True)
        for t in self.tasks:  # each task's record of the methods and seeds: those added and those it held
            # the agent's run, relative to the task's directory (``tasks/<Task>``): true wherever it is copied
            t.write_identity(multi_task_run=os.path.relpath(self.run, t.run))
        self.methods, self.preset = first.methods, first.preset
        p = self.preset
        (self.run / "protocol.json").write_text(
            json.dumps(
                dict(env_ids=self.env_ids, methods=self.methods, tasks=[t.run.name for t in self.tasks]), indent=2
            )
        )
        with RunClock(self.run / "results.json") as clock, recording() as timed:
            datasets = [
                ensure_dataset(
                    e, self.run, p.demos, self.runner.workers, first.cameras, first.progress, every_n=p.every_n
                )
                for e in self.env_ids
            ]
            ckpts = ensure_all_trained(
                self.run,
                datasets,
                [(m, s) for m in self.methods for s in p.seeds],
                p,
                first.device,
                first.cameras,
                first.trainer_options(),
                first.progress,
                jobs=first.train_jobs,
            )
            with phase("selection episodes"):
                recs = {t.env_id: t.select(ckpts) for t in self.tasks}
            chosen = {}
            for key, cs in ckpts.items():
                per_task = [t.select_rates(recs[t.env_id], key, cs) for t in self.tasks]
                chosen[key] = choose({st: statistics.fmean(r[st] for r in per_task) for st in per_task[0]}, p)
            results = []
            for t in self.tasks:
                with phase("final episodes"):
                    r = t.finish(recs[t.env_id], chosen)
                t.write_results(r, recs[t.env_id], chosen)
                results.append(r)
            self.runner.close()  # one pool for every task's episodes
            from eval.leaderboard import average_seen

            out = dict(
                env_ids=self.env_ids,
                tasks=results,
                average=average_seen(results),
                seconds=clock.seconds(),
                phases=merged(self.earlier_phases(), timed.seconds),
            )
            (self.run / "results.json").write_text(json.dumps(out, indent=2))
        from eval.leaderboard import plot_success, render_markdown

        (self.run / "leaderboard.md").write_text(render_markdown(results))
        plot_success(results, self.run / "success.png")
        return out
