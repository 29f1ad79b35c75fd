"""A run's learning curve: the figure of ``learning_curve.png`` and the Rerun recording ``learning_curve.rrd``.

Both show the same rows of ``metrics.csv``: the mean evaluation cost of the greedy policy (on a
log axis in the figure, since the failure penalty dwarfs the costs of working policies), the
task's limit where `brl_mujoco.oracles` has it (the oracle's mean cost, a dashed line), the
success rate, and the first solved episode (the first evaluation that reached X+ from every
evaluation start, as `Experiment.solved_at`).

Recording (application id ``brl_mujoco_learning_curve``, so its blueprint is not a rollout's);
timelines ``episode`` (sequence: the episode number of metrics.csv) and ``interaction_time``
(duration: seconds of real interaction so far); entity paths:

| path | content | when |
|---|---|---|
| ``learning_curve/mean_test_cost`` | ``Scalars``: metrics.csv's ``mean_test_cost`` | evaluated episodes |
| ``learning_curve/success_rate`` | ``Scalars``: ``success_rate`` (0..1) | evaluated episodes |
| ``learning_curve/episode_cost`` | ``Scalars``: ``episode_cost`` (the training episode's cost) | every episode |
| ``learning_curve/limit`` | ``Scalars``: the task's limit | every episode, where known |
| ``learning_curve/events`` | ``TextLog``: "solved" | at the first solved episode |
| ``learning_curve/title`` | ``TextDocument``: learner, task and seed | static |
"""

from __future__ import annotations

import math
import os
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from brl_mujoco.config import ExperimentConfig
from brl_mujoco.experiment import EpisodeMetrics, first_solved

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "APPLICATION_ID",
    "ENTITY",
    "EPISODE_TIMELINE",
    "INTERACTION_TIMELINE",
    "NO_LIMIT_NOTE",
    "first_solved",
    "learning_curve_figure",
    "learning_curve_title",
    "task_limit",
    "write_learning_curve_recording",
]

APPLICATION_ID = "brl_mujoco_learning_curve"
EPISODE_TIMELINE = "episode"
INTERACTION_TIMELINE = "interaction_time"
ENTITY = "learning_curve"
NO_LIMIT_NOTE = "limit not computed"


def learning_curve_title(config: ExperimentConfig) -> str:
    """The curve's title: the learner (its name, the stem of its file), the task and the seed."""
    return f"{config.learner.name or 'unnamed learner'} on {config.task}, seed {config.seed}"


def task_limit(task: str) -> float | None:
    """The task's limit (`brl_mujoco.oracles.oracle_cost`), or None where none is computed or readable."""
    from brl_mujoco.oracles import oracle_cost

    try:
        return oracle_cost(task)
    except ValueError:  # a malformed limits file: the curve is drawn without the line
        return None


def _evaluated(metrics: Sequence[EpisodeMetrics]) -> list[EpisodeMetrics]:
    return [m for m in metrics if not math.isnan(m.mean_test_cost)]


def _label_steps(rows: Sequence[EpisodeMetrics], limit: float | None) -> tuple[float, ...]:
    """Labelled values per decade of the cost axis: 1-2-3-4-5-7 over a decade or so (a curve within 27..63
    still reads off the axis), fewer as the costs span more decades (the labels would crowd)."""
    costs = [m.mean_test_cost for m in rows] + ([limit] if limit is not None else [])
    decades = math.log10(max(costs, default=1.0) + 1) - math.log10(min(costs, default=1.0) + 1)
    return (1.0, 2.0, 3.0, 4.0, 5.0, 7.0) if decades <= 1.3 else (1.0, 2.0, 5.0) if decades <= 2.5 else (1.0,)


def learning_curve_figure(metrics: Sequence[EpisodeMetrics], *, title: str = "", limit: float | None = None) -> Figure:
    """The learning curve as a matplotlib `Figure` (no pyplot state): what ``learning_curve.png`` shows.

    Columns: against episodes and against interaction seconds. Top row: the mean evaluation cost
    (symmetric log axis: logarithmic above 1, linear below, so a cost of 0 still shows) with the
    limit as a dashed line (``gid="limit"``; a small note where `limit` is None); bottom row: the
    success rate in percent. The first solved episode is a star on the cost curve
    (``gid="solved"``) and a dotted vertical line in every panel.

    Args:
        metrics: the run's rows, evaluated or not (those not evaluated are skipped).
        title: the figure's title (`learning_curve_title`).
        limit: the task's limit (`task_limit`), or None.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter, MaxNLocator, SymmetricalLogLocator

    rows, solved = _evaluated(metrics), first_solved(metrics)
    fig = Figure(figsize=(10, 6), dpi=100)
    FigureCanvasAgg(fig)
    # Fixed margins: the figure is redrawn after every evaluated episode, and a constrained
    # layout would cost more than drawing it.
    fig.subplots_adjust(left=0.1, right=0.98, top=0.92, bottom=0.09, hspace=0.08, wspace=0.28)
    axes = fig.subplots(2, 2, sharex="col", height_ratios=[2, 1])
    for column, (key, label) in enumerate((("episode", "episodes"), ("interaction_seconds", "interaction time [s]"))):
        cost_ax, success_ax = axes[0, column], axes[1, column]
        x = [getattr(m, key) for m in rows]
        cost_ax.plot(x, [m.mean_test_cost for m in rows], "o-", ms=3, gid="cost", label="mean evaluation cost")
        cost_ax.set_yscale("symlog", linthresh=1.0)
        cost_ax.yaxis.set_major_locator(SymmetricalLogLocator(base=10, linthresh=1.0, subs=_label_steps(rows, limit)))
        cost_ax.yaxis.set_minor_locator(SymmetricalLogLocator(base=10, linthresh=1.0, subs=range(1, 10)))
        cost_ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        cost_ax.set_ylabel("mean evaluation cost\n(log; lower is better)")
        if limit is not None:
            cost_ax.axhline(limit, ls="--", color="0.35", gid="limit", label=f"limit {limit:.4g} (oracle)")
        else:
            cost_ax.text(0.99, 0.01, NO_LIMIT_NOTE, transform=cost_ax.transAxes, ha="right", va="bottom",
                         fontsize=7, color="0.55", gid="no-limit")  # fmt: skip
        success_ax.plot(x, [100 * m.success_rate for m in rows], "o-", ms=3, color="tab:green", gid="success")
        success_ax.set_ylim(-5, 105)
        success_ax.set_ylabel("success rate [%]")
        success_ax.set_xlabel(label)
        if key == "episode":
            success_ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if solved is not None:
            at = getattr(solved, key)
            cost_ax.plot([at], [solved.mean_test_cost], "*", ms=12, color="tab:red", gid="solved",
                         label=f"solved at episode {solved.episode}")  # fmt: skip
            for ax in (cost_ax, success_ax):
                ax.axvline(at, ls=":", color="tab:red", lw=1)
        for ax in (cost_ax, success_ax):
            ax.grid(alpha=0.3)
        cost_ax.grid(which="minor", axis="y", alpha=0.12)
        if rows:
            cost_ax.legend(loc="upper right", fontsize=8)
        else:
            cost_ax.text(0.5, 0.5, "no evaluation yet", ha="center", va="center", transform=cost_ax.transAxes)
    fig.suptitle(title)
    return fig


def _blueprint() -> Any:
    import rerun.blueprint as rrb

    series = f"{ENTITY}/{{}}"
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.TimeSeriesView(name="mean evaluation cost", origin=ENTITY,
                               contents=[series.format("mean_test_cost"), series.format("limit")]),
            rrb.TimeSeriesView(name="success rate", origin=ENTITY, contents=[series.format("success_rate")]),
            rrb.TimeSeriesView(name="training episode cost", origin=ENTITY, contents=[series.format("episode_cost")]),
            rrb.TextLogView(name="events", origin=series.format("events")),
            row_shares=[3, 2, 2, 1],
        ),
        rrb.TimePanel(timeline=EPISODE_TIMELINE),
    )  # fmt: skip


def write_learning_curve_recording(metrics: Sequence[EpisodeMetrics], path: str | os.PathLike[str], *,
                                   title: str = "", limit: float | None = None) -> None:  # fmt: skip
    """Write the learning curve to `path` as a Rerun recording (the series of the module docstring).

    The recording is made in memory and written in one go, as `brl_mujoco.record` does (no wall
    clock, no viewer); `RunDir` writes it to a temporary name, verifies it and moves it into place.

    Raises:
        OSError: the file could not be written.
    """
    import rerun as rr

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    memory = rec.memory_recording()
    rec.send_blueprint(_blueprint(), make_active=False, make_default=True)
    rec.send_recording_name(title or "learning curve")
    rec.log(f"{ENTITY}/title", rr.TextDocument(title), static=True)
    series = {"mean_test_cost": "mean evaluation cost", "success_rate": "success rate",
              "episode_cost": "training episode cost", **({"limit": "limit (oracle)"} if limit is not None else {})}  # fmt: skip
    for name, label in series.items():
        rec.log(f"{ENTITY}/{name}", rr.SeriesLines(names=[label]), static=True)
    solved = first_solved(metrics)
    for m in metrics:
        rec.set_time(EPISODE_TIMELINE, sequence=m.episode)
        rec.set_time(INTERACTION_TIMELINE, duration=m.interaction_seconds)
        rec.log(f"{ENTITY}/episode_cost", rr.Scalars(m.episode_cost))
        if limit is not None:
            rec.log(f"{ENTITY}/limit", rr.Scalars(limit))
        if not math.isnan(m.mean_test_cost):
            rec.log(f"{ENTITY}/mean_test_cost", rr.Scalars(m.mean_test_cost))
            rec.log(f"{ENTITY}/success_rate", rr.Scalars(m.success_rate))
        if m is solved:
            rec.log(f"{ENTITY}/events", rr.TextLog(f"solved: X+ from every evaluation start at episode {m.episode}"))
    rec.flush()
    data = memory.drain_as_bytes()
    rec.disconnect()
    Path(path).write_bytes(data)
