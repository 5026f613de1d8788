"""Merge protocol runs into one leaderboard.

    python -m eval.leaderboard RUN [RUN ...] [--out leaderboard.md] [--plot success.png]

One row per method, one column per task (seen and unseen for generalization tasks):
our success rate, mean +- std over training seeds (the note says how many), with the paper's figure for the
RLBench counterpart in brackets; with several tasks, each method's mean seen success over
them; then the episodes lost to errors (the simulator, the observation path: counted in no
rate). A multi-task run (``eval.protocol --tasks``) gives one column per task.

Runs of one protocol on other training seeds pool: where two runs score a method on a task with
the same protocol (``protocol.json`` alike but for the seeds: demos, budget, selection and final
scenes) and disjoint training seeds, the cell is the mean +- std over all their seeds
(:func:`pool_seeds`; seed 0 in one run and ``--seeds 1 2`` in another make a three-seed cell).
Otherwise the later run's figures are shown, and the note names both runs.

``--out`` writes the table under a first line that names the command which wrote it
(:data:`HEADER`), so a committed table can be checked against the committed results it was
made from (:func:`regenerate`; ``tests/eval/test_leaderboard.py`` does it for ``docs/tables/``).
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
from pathlib import Path

from eval.paper import paper_figure
from sgr.utils.interrupt import command

HEADER = "<!-- written by: python -m eval.leaderboard {runs} --out {out} -->"
"""the first line of a table ``--out`` writes: the command that writes it again"""


def load_results(runs: list[str]) -> list[dict]:
    """Every run's ``results.json``; ``ValueError`` (one line) for a missing or unreadable one."""
    return [r for _, r in load_runs(runs)]


def load_runs(runs: list[str]) -> list[tuple[str, dict]]:
    """(run, results) for every task of every run, in order (a multi-task run gives one per task)."""
    results = []
    for run in runs:
        path = Path(run) / "results.json"
        if not path.is_file():
            raise ValueError(f"{path}: missing (run `python -m eval.protocol` first)")
        try:
            loaded = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from e
        tasks = loaded.get("tasks", [loaded]) if isinstance(loaded, dict) else None
        if not isinstance(tasks, list):
            raise ValueError(f"{path}: not an eval.protocol results file (a JSON {type(loaded).__name__})")
        for r in tasks:  # multi-task: each
            check_results(r, path)
        results += [(run, r) for r in tasks]
    return results


def check_results(r: object, path: Path) -> None:
    """One task's results, as :func:`load_runs` reads them: every figure a finite number in [0, 100]
    (a std >= 0), every split of every method present; ``ValueError`` in one line naming the figure."""
    import math

    if not isinstance(r, dict) or not isinstance(r.get("env_id"), str) or not isinstance(r.get("methods"), dict):
        raise ValueError(f"{path}: not an eval.protocol results file (no env_id and methods)")
    for m, v in r["methods"].items():
        splits = v.get("splits") if isinstance(v, dict) else None
        if not isinstance(splits, dict) or not splits:
            raise ValueError(f"{path}: {m} has no splits")
        for split, cell in splits.items():
            for key, lo in (("mean", 0.0), ("std", 0.0)):
                x = cell.get(key) if isinstance(cell, dict) else None
                ok = isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and lo <= x
                if not ok or (key == "mean" and x > 100.0):
                    raise ValueError(
                        f"{path}: {m} {split} {key} is {x!r}, not a success rate in [0, 100]; "
                        "rerun eval.protocol on that run (or fix the file)"
                    )


def _protocol_without_seeds(run: str) -> dict | None:
    """``run``'s ``protocol.json`` less what differs between runs of one protocol on other training
    seeds (the seeds, the methods, the run an ``eval.rescore`` re-scored) and the preset's fields
    left at None (a field added since an earlier run wrote its file: absent there, the same
    setting); None without one (such a run pools with none)."""
    path = Path(run) / "protocol.json"
    try:
        p = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(p, dict):
        return None
    p.pop("methods", None)
    p.pop("tasks_methods", None)
    p.pop("rescore_of", None)  # where a re-score's checkpoints came from: two seeds' re-scores pool
    if isinstance(p.get("preset"), dict):
        p["preset"] = {k: v for k, v in p["preset"].items() if k != "seeds" and v is not None}
    return p


def _seeds(v: dict) -> list[str]:
    return list(v.get("chosen_checkpoints", {}))


def pool_seeds(runs: list[tuple[str, dict]]) -> tuple[list[tuple[str, dict]], dict[tuple[str, str], list[str]]]:
    """(runs, pools): ``runs`` (:func:`load_runs`) with every (method, task) that several runs of one
    protocol score on disjoint training seeds pooled into the last of them (per-seed rates joined,
    mean and population std over all of them, errors and episodes summed) and dropped from the
    others; ``pools``: ``{(method, task): [runs pooled, in order]}``. The input is not modified."""
    out = [(run, copy.deepcopy(r)) for run, r in runs]
    protocols: dict[str, dict | None] = {}
    last: dict[tuple[str, str], int] = {}
    pools: dict[tuple[str, str], list[str]] = {}
    for i, (run, r) in enumerate(out):
        for m, v in r["methods"].items():
            key = (m, r["env_id"])
            j = last.get(key)
            last[key] = i
            if j is None or out[j][0] == run:
                continue
            prev = out[j][1]["methods"][m]
            for x in (run, out[j][0]):
                if x not in protocols:
                    protocols[x] = _protocol_without_seeds(x)
            same = protocols[run] is not None and protocols[run] == protocols[out[j][0]]
            seeds_a, seeds_b = _seeds(prev), _seeds(v)
            poolable = (
                same
                and seeds_a
                and seeds_b
                and not set(seeds_a) & set(seeds_b)
                and set(prev["splits"]) == set(v["splits"])
                and all("per_seed" in c for c in [*prev["splits"].values(), *v["splits"].values()])
            )
            if not poolable:  # the later run replaces the earlier (replaced_cells says so)
                pools.pop(key, None)
                continue
            for split, c in v["splits"].items():
                rates = [*prev["splits"][split]["per_seed"], *c["per_seed"]]
                c["per_seed"] = rates
                c["mean"] = round(statistics.fmean(rates), 2)
                c["std"] = round(statistics.pstdev(rates), 2)
            v["chosen_checkpoints"] = {**prev["chosen_checkpoints"], **v["chosen_checkpoints"]}
            for n in ("episodes", "errors"):
                if n in prev and n in v:
                    v[n] = prev[n] + v[n]
            del out[j][1]["methods"][m]
            pools[key] = [*pools.get(key, [out[j][0]]), run]
    return out, pools


def replaced_cells(runs: list[tuple[str, dict]]) -> list[tuple[str, str, str, str]]:
    """(method, task, run shown, run hidden) wherever two runs score one method on one task with
    other figures: the table shows the later run's, and says so (:func:`render_markdown`)."""

    def figures(v: dict) -> dict:
        return {s: (c["mean"], c["std"]) for s, c in v["splits"].items()}

    last: dict[tuple[str, str], tuple[str, dict]] = {}
    out = []
    for run, r in runs:
        for m, v in r["methods"].items():
            key = (m, r["env_id"])
            if key in last and last[key][0] != run and last[key][1] != figures(v):
                out.append((m, r["env_id"], run, last[key][0]))
            last[key] = (run, figures(v))
    return out


def load_episode_records(runs: list[str], shown: dict[tuple[str, str], list[str]] | None = None) -> list[dict]:
    """Every episode record of the runs (a multi-task run's ``tasks/*/episodes.jsonl`` too);
    ``shown`` (:func:`shown_runs`): only a (method, task)'s records from the runs its cells show,
    but the oracle's from every run: they are the reference each failed episode is compared with
    in its own scene, and a re-score's oracle (on other final scenes) must not hide the scenes
    of the runs before it."""
    from eval.protocol.pipeline import ORACLE
    from eval.protocol.records import load_episodes

    recs = []
    for run in runs:
        paths = [Path(run) / "episodes.jsonl", *sorted(Path(run).glob("tasks/*/episodes.jsonl"))]
        for path in paths:
            if path.is_file():
                recs += [
                    r
                    for r in load_episodes(path)
                    if shown is None or r["method"] == ORACLE or run in shown.get((r["method"], r.get("task")), [run])
                ]
    return recs


def shown_runs(
    runs: list[tuple[str, dict]], pools: dict[tuple[str, str], list[str]] | None = None
) -> dict[tuple[str, str], list[str]]:
    """``{(method, task): [run, ...]}``: the runs whose figures the table shows, the last to score
    them or, pooled (:func:`pool_seeds`), every run of the pool."""
    shown = {(m, r["env_id"]): [run] for run, r in runs for m in r["methods"]}
    return {**shown, **(pools or {})}


def render_failures(records: list[dict]) -> str:
    """Why the final episodes failed, per task and method (:func:`eval.protocol.records.failure_category`)."""
    from eval.protocol.records import FAILURE_CATEGORIES, failure_counts

    counts = failure_counts(records)
    used = [c for c in FAILURE_CATEGORIES if any(c in v for v in counts.values())]
    head = ["task", "method", "failed", *used]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (task, method), v in sorted(counts.items(), key=lambda kv: (str(kv[0][0]), kv[0][1])):
        cells = [str(task).removesuffix("-v1"), method, str(sum(v.values())), *[str(v.get(c, 0)) for c in used]]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Failed final episodes by the first decision where the policy's keyframe left the oracle's in the same "
        "scene (grasp missed: the position, where the oracle closes the gripper); where they never parted, "
        "by the rollout's reason.",
    ]
    return "\n".join(lines) + "\n"


def render_selection(runs: list[str], names: list[str] | None = None) -> str:
    """What the selection episodes said of each run, the scenes a design is chosen on (never the final
    ones): per run, method and seed, each scored checkpoint's selection successes, the one chosen,
    and its final success beside. ``names``: how the table names the runs (default: as given)."""
    from eval.protocol.records import load_episodes

    rows = [
        "| run | task | method | seed | selection successes by checkpoint | chosen | final |",
        "|---|---|---|---|---|---|---|",
    ]
    for run, name in zip(runs, names or runs):
        paths = [Path(run) / "episodes.jsonl", *sorted(Path(run).glob("tasks/*/episodes.jsonl"))]
        recs = [r for path in paths if path.is_file() for r in load_episodes(path) if not r.get("error")]
        for task, m, seed in sorted(
            {(r.get("task", ""), r["method"], r["seed"]) for r in recs if r["phase"] == "select"}
        ):
            mine = [r for r in recs if (r.get("task", ""), r["method"], r["seed"]) == (task, m, seed)]
            sel = {}
            for r in (r for r in mine if r["phase"] == "select"):
                won, n = sel.get(r["checkpoint"], (0, 0))
                sel[r["checkpoint"]] = (won + bool(r["success"]), n + 1)
            finals = [r for r in mine if r["phase"] == "final"]
            steps = sorted({r["checkpoint"] for r in finals})
            won = sum(bool(r["success"]) for r in finals)
            final = f"{100 * won / len(finals):.1f} ({won}/{len(finals)})" if finals else "-"
            scored = ", ".join(f"{st}: {w}/{n}" for st, (w, n) in sorted(sel.items()))
            chosen = ", ".join(map(str, steps)) or "-"
            rows.append(f"| {name} | {task.removesuffix('-v1')} | {m} | {seed} | {scored} | {chosen} | {final} |")
    return "\n".join(rows) + "\n"


def table_file(
    runs: list[str],
    out: str,
    root: Path = Path("."),
    paper: tuple[str, ...] = (),
    failures: bool = False,
    selection: bool = False,
) -> str:
    """What ``--out`` writes: the :data:`HEADER` line, then the markdown of ``runs`` (read under ``root``)."""
    paths = [str(root / r) for r in runs]
    args = " ".join(
        [
            *runs,
            *(["--paper", *paper] if paper else []),
            *(["--failures"] if failures else []),
            *(["--selection"] if selection else []),
        ]
    )
    raw = load_runs(paths)
    loaded, pools = pool_seeds(raw)
    names = dict(zip(paths, runs))  # as the header names them, wherever ``root`` is
    sources = [names[run] for run, _ in loaded]
    named_pools = {k: [names[r] for r in v] for k, v in pools.items()}
    text = HEADER.format(runs=args, out=out) + "\n"
    text += render_markdown([r for _, r in loaded], paper, sources, named_pools, method_order(raw))
    if failures:
        text += "\n" + render_failures(load_episode_records(paths, shown_runs(loaded, pools)))
    if selection:
        text += "\n" + render_selection(paths, runs)
    return text


def header_command(table: Path, header: str = HEADER) -> tuple[str, str, str]:
    """(``table``'s text, the arguments before ``--out``, the ``--out`` path) of the command its first
    line names, a generated table's ``header`` (``{runs}`` and ``{out}`` its fields)."""
    text = table.read_text()
    first = text.splitlines()[0] if text else ""
    prefix, sep = header.split("{runs}")[0], " --out "
    if not first.startswith(prefix) or sep not in first:
        raise ValueError(f"{table}: its first line does not name the command that wrote it")
    args, out = first[len(prefix) :].removesuffix(" -->").split(sep, 1)
    return text, args, out


def regenerate(table: Path, root: Path = Path(".")) -> tuple[str, str]:
    """(what ``table`` holds, what its header's command writes today), the runs read under ``root``."""
    text, args, out = header_command(table)
    selection = args.endswith(" --selection")
    args = args.removesuffix(" --selection")
    failures = args.endswith(" --failures")
    runs, _, paper = args.removesuffix(" --failures").partition(" --paper ")
    return text, table_file(runs.split(), out, root, tuple(paper.split()), failures, selection)


def average_seen(results: list[dict]) -> dict[str, float]:
    """Each method's mean seen success (%) over the tasks of ``results`` (one figure a task: the last
    run's, as the table's cells), for the methods scored on all of them: the leaderboard's
    ``average (seen)`` column and a multi-task run's ``average``."""
    tasks = list(dict.fromkeys(r["env_id"] for r in results))
    seen: dict[str, dict[str, float]] = {}
    for r in results:
        for m, v in r["methods"].items():
            if "seen" in v["splits"]:
                seen.setdefault(m, {})[r["env_id"]] = v["splits"]["seen"]["mean"]
    return {m: round(sum(t.values()) / len(t), 2) for m, t in seen.items() if len(t) == len(tasks)}


def _columns(results: list[dict]) -> list[tuple[str, str]]:
    cols = []
    for r in results:
        for split in r["splits"]:
            if (r["env_id"], split) not in cols:
                cols.append((r["env_id"], split))
    return cols


def _seed_counts(results: list[dict]) -> str:
    """How many training seeds the trained methods' cells average: "3 training seeds", "1 to 3 ..."."""
    from eval.protocol.pipeline import ORACLE

    counts = sorted(
        {
            len(s["per_seed"])
            for r in results
            for m, v in r["methods"].items()
            if m != ORACLE
            for s in v["splits"].values()
            if s.get("per_seed")
        }
    )
    if not counts:
        return "training seeds"
    n = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]} to {counts[-1]}"
    return f"{n} training seed{'s' if counts[-1] > 1 else ''}"


def method_order(runs: list[tuple[str, dict]]) -> list[str]:
    """The methods of ``runs`` (:func:`load_runs`) as they first appear."""
    out: list[str] = []
    for _, r in runs:
        out += [m for m in r["methods"] if m not in out]
    return out


def render_markdown(
    results: list[dict],
    paper: tuple[str, ...] = (),
    sources: list[str] | None = None,
    pools: dict[tuple[str, str], list[str]] | None = None,
    order: list[str] | None = None,
) -> str:
    """The leaderboard table; ``paper``: methods whose figures in the paper get a row of their own
    (``<method> (paper)``), beside ours, for every column the paper reports. ``sources``: the run of
    each of ``results``; where two runs score one method on one task, the later run's figures are
    shown and the note names both runs. ``pools`` (:func:`pool_seeds`): the cells pooled over
    several runs' seeds, which the note names too. ``order``: the rows' order (:func:`method_order`
    of the runs before pooling, so that a pooled cell's row stays where its first run put it); by
    default, as the methods first appear in ``results``."""
    cols = _columns(results)
    methods = list(order or [])
    for r in results:
        methods += [m for m in r["methods"] if m not in methods]
    cell = {}
    fitted = set()  # tasks scored on their training demos' own scenes (``--preset fit``): no paper figure
    for r in results:
        for m, v in r["methods"].items():
            for split, s in v["splits"].items():
                cell[(m, r["env_id"], split)] = s
        if r["preset"].get("scenes") == "demos":
            fitted.add(r["env_id"])
    head = ["method"] + [
        f"{e[:-3]}" + (f" ({s})" if any(x[0] == e and x[1] != s for x in cols) or s != "seen" else "") for e, s in cols
    ]
    tasks = list(dict.fromkeys(e for e, _ in cols))
    averages = average_seen(results)
    if len(tasks) > 1:
        head.append("average (seen)")
    head.append("errors")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in methods:
        row = [m]
        for e, s in cols:
            c = cell.get((m, e, s))
            ref = None if e in fitted else paper_figure(e, m, s)
            ref_txt = f" [paper {ref:.1f}]" if ref is not None else ""
            row.append(f"{c['mean']:.1f} +- {c['std']:.1f}{ref_txt}" if c else "-")
        if len(tasks) > 1:
            row.append(f"{averages[m]:.1f}" if m in averages else "-")
        shown = {r["env_id"]: r["methods"][m]["errors"] for r in results if "errors" in r["methods"].get(m, {})}
        row.append(str(sum(shown.values())) if shown else "-")  # a cell's errors: the run(s) it shows
        lines.append("| " + " | ".join(row) + " |")
    for m in paper:
        figures = [paper_figure(e, m, s) for e, s in cols]
        row = [f"{m} (paper)"] + [f"{f:.1f}" if f is not None else "-" for f in figures]
        if len(tasks) > 1:
            seen = [paper_figure(e, m, "seen") for e in tasks]
            row.append(f"{sum(seen) / len(seen):.1f}" if None not in seen else "-")
        lines.append("| " + " | ".join([*row, "-"]) + " |")
    presets = sorted({r["preset"]["train_preset"] for r in results})
    lines.append("")
    scenes = (
        f" {', '.join(e[:-3] for e in sorted(fitted))}: scored on the training demos' own scenes (a fit,"
        " `--preset fit`; not generalization, so no paper figure beside it)."
        if fitted
        else ""
    )
    lines.append(
        f"Success rate (%), mean +- std over {_seed_counts(results)} a cell (the population std; 0.0 for one "
        f"seed); training preset(s): {', '.join(presets)}.{scenes} "
        "[paper X]: the paper's figure on the RLBench task (Table 1 / Fig. 4). errors: episodes lost "
        "to the simulator or the observation path, counted in no rate (rerun with the same command)."
    )
    replaced = replaced_cells(list(zip(sources, results))) if sources else []
    if replaced:
        lines.append("")
        lines.append(
            "Scored twice, the later run shown: "
            + "; ".join(
                f"{m} on {e[:-3]} from {_named((pools or {}).get((m, e), [shown]))} (not `{hidden}`)"  # pooled: all
                for m, e, shown, hidden in replaced
            )
            + "."
        )
    if pools:
        lines.append("")
        lines.append(
            "Pooled over the training seeds of runs of one protocol: "
            + "; ".join(f"{m} on {e[:-3]} from {_named(runs)}" for (m, e), runs in pools.items())
            + "."
        )
    return "\n".join(lines) + "\n"


def _named(runs: list[str]) -> str:
    """``runs`` as the table's notes name them: `a` and `b`."""
    return " and ".join(f"`{r}`" for r in runs)


def plot_success(results: list[dict], out: Path) -> Path:
    """Bar chart: success per method and task/split, with std error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    cols = _columns(results)
    methods = []
    for r in results:
        methods += [m for m in r["methods"] if m not in methods]
    fig, ax = plt.subplots(figsize=(max(4, 1.6 * len(cols) * max(len(methods), 1) / 2), 3.2))
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(cols))
    for i, m in enumerate(methods):
        means, stds = [], []
        for e, s in cols:
            c = next(
                (r["methods"][m]["splits"].get(s) for r in results if r["env_id"] == e and m in r["methods"]),
                None,
            )
            means.append(c["mean"] if c else np.nan)
            stds.append(c["std"] if c else 0)
        ax.bar(x + i * width - 0.4 + width / 2, means, width, yerr=stds, capsize=3, label=m)
    ax.set_xticks(x)
    ax.set_xticklabels([f"{e[:-3]}\n{s}" for e, s in cols], fontsize=8)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


def plot_checkpoints(records: list[dict], out: Path) -> Path:
    """Selection-phase success against checkpoint step, one line per method (mean over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    for m in sorted({r["method"] for r in records}):
        steps = sorted({r["checkpoint"] for r in records if r["method"] == m and r["phase"] == "select"})
        rates = []
        for st in steps:
            rs = [
                r["success"] for r in records if r["method"] == m and r["checkpoint"] == st and r["phase"] == "select"
            ]
            rates.append(100 * sum(rs) / len(rs))
        ax.plot(steps, rates, marker="o", label=m)
    ax.set_xlabel("checkpoint step")
    ax.set_ylabel("success on selection episodes (%)")
    ax.set_ylim(-5, 105)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.leaderboard", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--out", default=None, help="write the markdown here too")
    parser.add_argument("--plot", default=None, help="write the success bar chart here")
    parser.add_argument(
        "--paper",
        nargs="+",
        default=(),
        metavar="METHOD",
        help="add a row of the paper's figures for each of these methods (e.g. sgr pointnext-lfs peract)",
    )
    parser.add_argument(
        "--failures", action="store_true", help="add why the final episodes failed, per task and method"
    )
    parser.add_argument(
        "--selection",
        action="store_true",
        help="add each run's selection successes by checkpoint (the episodes that choose a design)",
    )
    args = parser.parse_args(argv)
    from sgr.utils.paths import check_out_file

    try:
        for opt, path, suffix in (("--out", args.out, None), ("--plot", args.plot, None)):
            if path:
                check_out_file(path, opt, suffix)
    except ValueError as e:
        print(f"eval.leaderboard: {e}", file=sys.stderr)
        return 2
    try:
        raw = load_runs(args.runs)
        loaded, pools = pool_seeds(raw)
    except ValueError as e:
        print(f"eval.leaderboard: {e}", file=sys.stderr)
        return 2
    paper = tuple(args.paper)
    from eval.paper import paper_methods

    unknown = [m for m in paper if m not in paper_methods()]
    if unknown:
        print(
            f"eval.leaderboard: --paper {' '.join(unknown)}: the paper reports no such method; "
            f"choose from {', '.join(paper_methods())}",
            file=sys.stderr,
        )
        return 2
    for m, e, shown, hidden in replaced_cells(loaded):
        pooled = pools.get((m, e), [shown])
        shows = f"{', '.join(pooled[:-1])} and {pooled[-1]} pooled" if len(pooled) > 1 else shown
        print(f"eval.leaderboard: {m} on {e} is in {hidden} and {shown}; the table shows {shows}", file=sys.stderr)
    results = [r for _, r in loaded]
    md = render_markdown(results, paper, [run for run, _ in loaded], pools, method_order(raw))
    if args.failures:
        md += "\n" + render_failures(load_episode_records(args.runs, shown_runs(loaded, pools)))
    if args.selection:
        md += "\n" + render_selection(args.runs)
    print(md)
    if args.out:
        Path(args.out).write_text(
            table_file(args.runs, args.out, paper=paper, failures=args.failures, selection=args.selection)
        )
    if args.plot:
        plot_success(results, Path(args.plot))
    return 0


cli = command(main, "eval.leaderboard")

if __name__ == "__main__":
    cli()
