"""A sweep folder's report: per task, variant and learner, tables over seeds and learning-curve plots.

Read from the cells' ``result.json`` and ``metrics.csv`` that `brl_mujoco.sweep` writes; the
sweep calls `aggregate` when its cells are done, and `reproduce` turns the table into a results
file (`brl_mujoco.results`).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from brl_mujoco.data.atomic import atomic_path, atomic_write_text
from brl_mujoco.metrics_file import read_metrics_csv
from brl_mujoco.summary import finite_or_none, quartiles
from brl_mujoco.sweep import Cell, Sweep, read_cell_result

__all__ = ["SUMMARY_METRICS", "TABLE_LEGEND", "aggregate", "curve_band", "curves_source_hash", "env_id_of", "group_curves",
           "markdown_table", "plot_curves", "plot_source", "quartile_cell", "relapse", "table_rows"]

# Per-run numbers aggregated over seeds, shown as the table's columns: result key -> column label.
SUMMARY_METRICS: dict[str, str] = {
    "episodes_to_solve": "episodes to solve",
    "seconds_to_solve": "interaction s to solve",
    "best_mean_test_cost": "best mean test cost",
    "best_success_rate": "success rate",
    "relapse": "late relapse",
    "wall_seconds": "wall s per run",
}
# Aggregated like them but not shown: a run's total simulated interaction (what a peer's budget is sized from).
EXTRA_METRICS = ("interaction_seconds",)
_SOLVE_TIMES = ("episodes_to_solve", "seconds_to_solve")  # None: never solved (+inf), not "not measured"


def _groups(cells: Iterable[Cell]) -> dict[tuple[str, str, str], list[Cell]]:
    groups: dict[tuple[str, str, str], list[Cell]] = {}
    for c in cells:
        groups.setdefault((c.task, c.variant, c.learner), []).append(c)
    return groups


def _fmt(x: float, digits: int) -> str:
    if math.isnan(x):
        return "n/a"
    if math.isinf(x):
        return "unsolved"
    return f"{x:.{digits}f}"


def relapse(metrics: Sequence[Mapping[str, float]]) -> float:
    """How far a run's evaluated policies fall back late in learning; 0 for a run that keeps its best.

    The mean, over the second half of the run's greedy evaluations, of ``cost / best - 1``, where
    ``best`` is the lowest mean test cost the run had reached by that evaluation. NaN for a run
    with no evaluation.
    """
    costs = np.array([m["mean_test_cost"] for m in metrics if not math.isnan(m["mean_test_cost"])], dtype=float)
    if len(costs) == 0:
        return math.nan
    best = np.maximum(np.minimum.accumulate(costs), 1e-12)
    return float(np.mean((costs / best - 1.0)[len(costs) // 2:]))


def _run_figures(result: Mapping[str, Any], metrics: Sequence[Mapping[str, float]]) -> dict[str, Any]:
    """One finished cell's per-run figures: its result.json summary plus what its learning curve gives."""
    figures = {key: result.get(key) for key in (*SUMMARY_METRICS, *EXTRA_METRICS)}
    figures["relapse"] = relapse(metrics)
    figures["interaction_seconds"] = metrics[-1]["interaction_seconds"] if metrics else math.nan
    return figures


def aggregate(out: str | os.PathLike[str], sweep: Sweep, *, plots: bool = True) -> tuple[Path, Path, list[Path]]:
    """Tables (CSV and Markdown), learning-curve bands and their plots from a sweep folder's cell results.

    Per task, variant and learner over its seeds: median and interquartile range of the
    episodes and interaction seconds until the first evaluation that reached X+ from every
    start (an unsolved run counts as infinitely slow, so a median is "unsolved" unless more
    than half the seeds solved), of the best policy's mean test cost and success rate, of the
    run's late `relapse`, wall seconds and total interaction seconds. The best policy is each
    cell's ``result.json`` ``best_*``: the episode `brl_mujoco.experiment.best_episode` chose
    (on the run's validation starts), scored on the fixed evaluation starts; nothing here ranks
    episodes again. Failed and missing cells (no result, or one of another config) are counted, not
    aggregated. ``curves.json`` holds
    each group's learning-curve band (`curve_band`), which the plots draw.

    Returns:
        ``(table.csv, table.md, [curve PNGs])``.
    """
    out = Path(out)
    runs = out / "runs"
    header = ["task", "variant", "learner", "seeds", "ok", "failed", "solved"]
    for key in (*SUMMARY_METRICS, *EXTRA_METRICS):
        header += [f"{key}_median", f"{key}_q25", f"{key}_q75"]
    rows, bands = [], []
    for (task, variant, learner), cells in _groups(sweep.cells).items():
        # A result of another config (the cell's learner or budget changed since, or a shard that did not rerun it)
        # is not this cell's: missing.
        results = [r if r is not None and r.get("config_hash") == c.hash else None
                   for c, r in ((c, read_cell_result(runs / c.path / "result.json")) for c in cells)]  # fmt: skip
        finished = [(c, r) for c, r in zip(cells, results) if r is not None and r.get("status") == "ok"]
        failed = sum(r is not None and r.get("status") != "ok" for r in results)
        curves = [read_metrics_csv(runs / c.path / "metrics.csv") if (runs / c.path / "metrics.csv").is_file() else []
                  for c, _ in finished]  # fmt: skip
        per_run = [_run_figures(r, m) for (_, r), m in zip(finished, curves)]
        solved = sum(f["episodes_to_solve"] is not None for f in per_run)
        row: list[Any] = [task, variant, learner, len(cells), len(finished), failed, solved]
        for key in (*SUMMARY_METRICS, *EXTRA_METRICS):
            vals = [f[key] for f in per_run]
            if key not in _SOLVE_TIMES:
                vals = [math.nan if v is None else v for v in vals]
            q = quartiles(vals)  # brl_mujoco.summary: None (unsolved) as +inf; no runs: NaN
            row += [q.median, q.q25, q.q75]
        rows.append(row)
        bands.append({"task": task, "variant": variant, "learner": learner, **curve_band([m for m in curves if m])})
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows([[repr(v) if isinstance(v, float) else v for v in row] for row in rows])
    csv_path, md_path = out / "table.csv", out / "table.md"
    atomic_write_text(csv_path, buf.getvalue())
    atomic_write_text(
        md_path,
        markdown_table(
            [{h: finite_or_none(v) if isinstance(v, float) else v for h, v in zip(header, row)} for row in rows]
        )
        + "\n",
    )
    atomic_write_text(out / "curves.json", json.dumps(bands, indent=1, allow_nan=False) + "\n")
    pngs = [plot_curves(out / "curves" / f"{task}-{variant}.png", task, variant, group)
            for (task, variant), group in group_curves(bands).items()] if plots else []  # fmt: skip
    return csv_path, md_path, pngs


def quartile_cell(row: Mapping[str, Any], key: str, digits: int, *, unreached: str | None = None) -> str:
    """``median [q25, q75]`` of `key`. None is "unsolved" for the solve times (`unreached`: another word, for a
    figure that a run may never reach), not available otherwise."""
    med, q25, q75 = (row.get(f"{key}_{q}") for q in ("median", "q25", "q75"))
    word = unreached or ("unsolved" if key in _SOLVE_TIMES else None)
    if not row["ok"] or (word is None and med is None):
        return "n/a"

    def show(v: float | None) -> str:
        return str(word) if v is None else _fmt(v, digits)

    if med is None and q25 is None:
        return str(word)
    return f"{show(med)} [{show(q25)}, {show(q75)}]"


#: The legend of `markdown_table`: what each column means.
TABLE_LEGEND = (
    "Median [interquartile range] over seeds. *Solved*: the first greedy evaluation reaching X+ from every "
    "evaluation start; *best mean test cost*: the mean test cost (steps outside X+, failures at the task's "
    "penalty) of the policy the run reports, chosen on the run's validation starts, never on the evaluation "
    "starts; *success rate*: that policy's; *best / oracle*: the median best mean test cost over the task's "
    "limit (1 is the limit); *late relapse*: over the second half of a run's evaluations, the mean of how far "
    "the evaluated policy's cost lies above the best the run had reached by then (0: it keeps its best); "
    "*wall s per run*: one run's wall time on one core.")


def env_id_of(row: Mapping[str, Any]) -> str:
    """The Gymnasium id of a table row's task and variant (``brl/PendulumSwingupStochastic-v0``)."""
    from brl_mujoco.envs.registry import env_id

    return env_id(row["task"] + ("Stochastic" if row["variant"] == "stochastic" else ""))


def markdown_table(rows: Sequence[Mapping[str, Any]], *, legend: bool = True) -> str:
    """The sweep's Markdown table (`aggregate`'s table.md) from its rows (`table_rows`, a results file's ``rows``).

    Beside the summary columns: the median best cost over the task's oracle (1 is the limit;
    `brl_mujoco.oracles`), where the oracle is computed. A row without a column's figures
    (a file written before the column existed) shows n/a there.
    """
    from brl_mujoco.oracles import learned_over_oracle

    labels = list(SUMMARY_METRICS.values())
    columns = ["task", "variant", "learner", "runs", "solved", *labels[:4], "best / oracle", *labels[4:]]
    lines = [TABLE_LEGEND, ""] if legend else []
    lines += ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        best = row.get("best_mean_test_cost_median")
        ratio = learned_over_oracle(env_id_of(row), best) if isinstance(best, int | float) else None
        missing = row["seeds"] - row["ok"] - row["failed"]
        runs = (f"{row['ok']}/{row['seeds']}" + (f" ({row['failed']} failed)" if row["failed"] else "")
                + (f" ({missing} missing)" if missing > 0 else ""))  # fmt: skip
        cells = [quartile_cell(row, key, digits) for key, digits in zip(SUMMARY_METRICS, (1, 1, 1, 2, 2, 0))]
        lines.append(f"| {row['task']} | {row['variant']} | {row['learner']} | {runs} | {row['solved']}/{row['ok']} | "
                     + " | ".join(cells[:4]) + f" | {'n/a' if ratio is None else f'{ratio:.2f}'} | "
                     + " | ".join(cells[4:]) + " |")  # fmt: skip
    return "\n".join(lines)


def table_rows(path: Path) -> list[dict[str, Any]]:
    """table.csv's rows as dicts, numbers as numbers (infinities as None: strict JSON)."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    out = []
    for row in rows:
        parsed: dict[str, Any] = {}
        for key, value in row.items():
            try:
                number = float(value)
            except ValueError:
                parsed[key] = value
                continue
            parsed[key] = int(number) if number.is_integer() and "." not in value else finite_or_none(number)
        out.append(parsed)
    return out


# -- learning curves ------------------------------------------------------------------------------
def _quantile_band(runs: Sequence[Sequence[Mapping[str, float]]], value: str) -> tuple[list[int], np.ndarray]:
    """Evaluated episodes (union over runs) and, per run, `value` at its last evaluation at or before each."""
    evals = [[(int(r["episode"]), r[value]) for r in run if not math.isnan(r["mean_test_cost"])] for run in runs]
    evals = [e for e in evals if e]
    grid = sorted({x for e in evals for x, _ in e})
    ys = np.full((len(evals), len(grid)), np.nan)
    for i, e in enumerate(evals):
        xs, vs = np.array([x for x, _ in e]), np.array([v for _, v in e], dtype=float)
        idx = np.searchsorted(xs, grid, side="right") - 1
        ys[i] = np.where(idx >= 0, vs[np.clip(idx, 0, None)], np.nan)
    return grid, ys


def curve_band(runs: Sequence[Sequence[Mapping[str, float]]]) -> dict[str, Any]:
    """The median and interquartile band over runs of the mean test cost and success rate per evaluated episode.

    Args:
        runs: each run's metrics rows (`brl_mujoco.metrics_file.read_metrics_csv`); rows with a
            NaN mean test cost were not evaluated. A run holds its last evaluation until its next.

    Returns:
        ``{"runs": n, "episode": [...], "cost": {"median", "q25", "q75"}, "success": {...}}``,
        lists over the episodes (rounded to 5 significant figures; None before any run's first evaluation).
    """
    band: dict[str, Any] = {"runs": len(runs)}
    for value, name in (("mean_test_cost", "cost"), ("success_rate", "success")):
        grid, ys = _quantile_band(runs, value)
        band["episode"] = grid
        if not grid:
            band[name] = {"median": [], "q25": [], "q75": []}
            continue
        with np.errstate(all="ignore"):
            q = np.nanpercentile(ys, [50, 25, 75], axis=0) if len(ys) else np.full((3, len(grid)), np.nan)
        band[name] = {k: [finite_or_none(float(f"{v:.5g}")) for v in q[i]] for i, k in enumerate(("median", "q25", "q75"))}
    return band


def group_curves(bands: Iterable[Mapping[str, Any]]) -> dict[tuple[str, str], list[Mapping[str, Any]]]:
    """`curve_band` entries (with task, variant, learner) grouped per plot: one per task and variant."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for b in bands:
        groups.setdefault((b["task"], b["variant"]), []).append(b)
    return groups


def _oracle(task: str, variant: str) -> float | None:
    from brl_mujoco.oracles import oracle_cost

    return oracle_cost(env_id_of({"task": task, "variant": variant}))


def curves_source_hash(task: str, variant: str, bands: Sequence[Mapping[str, Any]]) -> str:
    """What a curve plot is drawn from (the bands and the task's oracle), hashed: stored in the PNG's metadata."""
    return _source_hash(task, variant, bands, _oracle(task, variant))


def _source_hash(task: str, variant: str, bands: Sequence[Mapping[str, Any]], oracle: float | None) -> str:
    source = json.dumps({"plot": PLOT_VERSION, "task": task, "variant": variant, "oracle": oracle, "bands": bands},
                        sort_keys=True, allow_nan=False)  # fmt: skip
    return hashlib.sha256(source.encode()).hexdigest()


#: Bumped when `plot_curves` draws differently, so that committed plots are redrawn.
PLOT_VERSION = 1


def plot_source(path: Path) -> str | None:
    """The source hash a plot was drawn from (`curves_source_hash`), or None for a missing or foreign file."""
    from PIL import Image

    try:
        with Image.open(path) as image:
            return image.text.get("Source")  # type: ignore[attr-defined]
    except (OSError, ValueError):
        return None


def plot_curves(path: Path, task: str, variant: str, bands: Sequence[Mapping[str, Any]]) -> Path:
    """Draw one task and variant's learning curves: cost (log axis) and success beside it, per learner.

    Each learner is a line (the median over its runs) with its interquartile band; the task's
    oracle (`brl_mujoco.oracles`) is a dashed line on the cost panel. The PNG records
    `curves_source_hash` in its metadata, so `brl docs --check` can tell a stale plot.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure  # no pyplot: no global backend or figure state

    fig = Figure(figsize=(11, 4.2), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    cost_ax, success_ax = fig.subplots(1, 2)
    for band in bands:
        if not band["episode"]:
            continue
        x = np.array(band["episode"], dtype=float)
        for ax, name in ((cost_ax, "cost"), (success_ax, "success")):
            med, q25, q75 = (np.array([np.nan if v is None else v for v in band[name][k]], dtype=float)
                             for k in ("median", "q25", "q75"))  # fmt: skip
            (line,) = ax.plot(x, med, label=f"{band['learner']} (n={band['runs']})", lw=1.5)
            ax.fill_between(x, q25, q75, color=line.get_color(), alpha=0.2, lw=0)
    oracle = _oracle(task, variant)
    if oracle is not None:
        cost_ax.axhline(oracle, color="black", ls="--", lw=1, label=f"oracle ({oracle:.4g})")
    cost_ax.set_yscale("log")
    cost_ax.set_ylabel("mean test cost (median, IQR band)")
    success_ax.set_ylabel("success rate (median, IQR band)")
    success_ax.set_ylim(-0.02, 1.02)
    for ax in (cost_ax, success_ax):
        ax.set_xlabel("episodes")
        ax.grid(alpha=0.3, which="both")
    cost_ax.legend(fontsize="small")
    fig.suptitle(f"{task} ({variant})")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", metadata={"Software": None, "Source": _source_hash(task, variant, bands, oracle)})
    return path
