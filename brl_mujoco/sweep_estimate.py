"""A sweep's projected cost before it runs: core-hours and wall hours from measured per-episode times.

``benchmarks/speed.py`` (section d) times one growing-batch episode (collect, refit, evaluate)
of each learner on each task at a few batch sizes (10 and 50 episodes) and writes its CPU
seconds, the evaluation's apart, to ``benchmarks/results/speed.json``: a cell runs in one
process, so its CPU seconds are the core seconds it takes. `estimate_sweep` projects a sweep
from them: for every cell, the cost of its episode k is interpolated between the timed
episode counts as a power law (``t(k) = t_i (k / k_i)^p`` through the neighbouring points,
the end segments extended beyond them), the training part on every episode and the
evaluation part on the evaluated ones; a cell costs the sum over its budget (the whole
budget: ``stop_when_solved`` may end a run earlier). The wall time replays the local pool on
the core-seconds: cells in the sweep's order, each to the first free worker.
``brl reproduce --estimate`` prints it.

Matching a cell to a timing (`timing_key`): the task without its stochastic suffix (a twin
runs the same learner on the same dynamics plus a noise draw) and the learner's configuration
without its name, description and update rule (the targets cost little next to the fits, so
learners that differ only there share one timing). A cell whose learner and task were not
timed at two episode counts at least has no estimate: it is named, never guessed.
"""

from __future__ import annotations

import hashlib
import heapq
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from brl_mujoco.config import LearnerConfig
from brl_mujoco.results import results_dir
from brl_mujoco.sweep import Cell, Sweep, load_sweep
from brl_mujoco.validation import check_integer

__all__ = ["CellEstimate", "Estimate", "Timings", "estimate_sweep", "load_timings", "parse_timings", "timing_key",
           "timings_path"]  # fmt: skip

#: The section of ``speed.json`` that holds the per-episode times.
SECTION = "d"
#: Learner keys that leave an episode's cost alone (`timing_key` drops them).
_COST_FREE_KEYS = ("name", "description", "update_rule")


def timings_path() -> Path:
    """``benchmarks/results/speed.json``, where ``benchmarks/speed.py`` writes the timings."""
    return results_dir() / "speed.json"


def timing_key(learner: LearnerConfig) -> str:
    """What a timing is shared by: a digest of the learner's configuration less its cost-free keys."""
    table = {k: v for k, v in learner.to_dict().items() if k not in _COST_FREE_KEYS}
    return hashlib.sha256(json.dumps(table, sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Timings:
    """Measured per-episode times by (deterministic task id, `timing_key`).

    Attributes:
        points: ``(task, key) -> {episodes: (train_seconds, evaluate_seconds)}`` of the measured points.
        unmeasured: ``(task, key) -> {episodes: why}`` of the points that were not (over the
            measuring limit, failed, left out by the time budget).
        source: where the timings came from (file, date, commit, mode, machine).
    """

    points: Mapping[tuple[str, str], Mapping[int, tuple[float, float]]]
    unmeasured: Mapping[tuple[str, str], Mapping[int, str]]
    source: Mapping[str, Any]


def _bad(path: Any, message: str) -> ValueError:
    return ValueError(f"{path}: {message} (write it with `python benchmarks/speed.py --only d`)")


def load_timings(path: str | os.PathLike[str] | None = None) -> Timings:
    """The per-episode times of a ``speed.json`` (default `timings_path`); see `parse_timings`.

    Raises:
        ValueError: the file is missing, not JSON, or has no valid section d (the message names
            the file and the entry).
    """
    path = Path(path) if path is not None else timings_path()
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise _bad(path, f"cannot read the timings ({e.strerror or e})") from None
    except ValueError as e:
        raise _bad(path, f"not JSON ({e})") from None
    return parse_timings(record, str(path))


def parse_timings(record: Any, where: str = "<timings>") -> Timings:
    """The per-episode times of a ``speed.json`` record (`where` names it in errors).

    Each entry of ``d.points`` has ``task`` (a deterministic task id), ``learner_key``
    (`timing_key`), ``episodes``, ``status`` and, where the status is ``"measured"``,
    ``cpu_seconds`` (the whole episode's core seconds) and ``evaluate_cpu_seconds`` (its
    evaluation's), else ``reason``.

    Raises:
        ValueError: no valid section d (the message names `where` and the entry).
    """
    section = record.get(SECTION) if isinstance(record, dict) else None
    if not isinstance(section, dict) or not isinstance(section.get("points"), list):
        raise _bad(where, f"no section {SECTION!r} with a list of timed points")
    points: dict[tuple[str, str], dict[int, tuple[float, float]]] = {}
    unmeasured: dict[tuple[str, str], dict[int, str]] = {}
    for i, p in enumerate(section["points"]):
        entry = f"{SECTION}.points[{i}]"
        if not isinstance(p, dict) or not all(isinstance(p.get(k), str) for k in ("task", "learner_key", "status")):
            raise _bad(where, f"{entry}: expected task, learner_key and status strings")
        episodes = p.get("episodes")
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
            raise _bad(where, f"{entry}: episodes must be an integer >= 1, got {episodes!r}")
        key = (p["task"], p["learner_key"])
        if p["status"] != "measured":
            unmeasured.setdefault(key, {})[episodes] = str(p.get("reason") or p["status"])
            continue
        seconds, evaluate = p.get("cpu_seconds"), p.get("evaluate_cpu_seconds")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
                   for v in (seconds, evaluate)) or evaluate > seconds:  # fmt: skip
            raise _bad(where, f"{entry}: a measured point needs 0 <= evaluate_cpu_seconds <= cpu_seconds, got "
                       f"{evaluate!r} and {seconds!r}")  # fmt: skip
        points.setdefault(key, {})[episodes] = (float(seconds - evaluate), float(evaluate))
    # The section's own provenance (speed.py keeps a section that one run did not remeasure), else the file's.
    measured = section.get("provenance") if isinstance(section.get("provenance"), dict) else record
    source = {"file": where, "mode": section.get("mode"),
              **{k: measured.get(k) for k in ("date", "git_commit", "git_dirty", "machine")}}  # fmt: skip
    return Timings(points, unmeasured, source)


def _power_law(points: Sequence[tuple[int, float]], k: int) -> float:
    """The value at `k` on the piecewise power law through `points` (sorted by episodes, >= 2 of them)."""
    i = 0
    while i < len(points) - 2 and k > points[i + 1][0]:
        i += 1
    (k0, v0), (k1, v1) = points[i], points[i + 1]
    if v0 <= 0 or v1 <= 0:  # no power law through a zero: a straight line instead
        return max(0.0, v0 + (v1 - v0) * (k - k0) / (k1 - k0))
    return v0 * (k / k0) ** (math.log(v1 / v0) / math.log(k1 / k0))


@dataclass(frozen=True)
class CellEstimate:
    """One cell's projection: `core_seconds`, or None and `reason` where it has no timing.

    `source`: ``"done"`` (a finished cell of the sweep folder: its own CPU seconds), ``"sweep"``
    (the median CPU seconds of the folder's finished cells of its task, variant and learner),
    ``"timings"`` (the per-episode timings) or ``""`` (none).
    """

    cell: Cell
    core_seconds: float | None
    reason: str = ""
    source: str = "timings"


@dataclass(frozen=True)
class Estimate:
    """A sweep's projection.

    Attributes:
        sweep: the sweep file's name. cells: every cell's `CellEstimate`, in the sweep's order.
        workers: the parallel runs the wall time assumes. core_hours: the timed cells' sum.
        wall_hours: the local pool's wall time over the timed cells. timings: `Timings.source`.
    """

    sweep: str
    cells: tuple[CellEstimate, ...]
    workers: int
    core_hours: float
    wall_hours: float
    timings: Mapping[str, Any]

    @property
    def missing(self) -> list[CellEstimate]:
        """The cells without an estimate."""
        return [c for c in self.cells if c.core_seconds is None]

    def to_dict(self, top: int = 5) -> dict[str, Any]:
        """JSON-able summary: totals, the `top` (task, variant, learner) groups by cost, the cells without timing."""
        groups: dict[tuple[str, str, str], list[CellEstimate]] = {}
        for c in self.cells:
            groups.setdefault((c.cell.task, c.cell.variant, c.cell.learner), []).append(c)
        timed = sorted(((sum(c.core_seconds or 0.0 for c in cs), g, cs) for g, cs in groups.items()
                        if any(c.core_seconds is not None for c in cs)), reverse=True)  # fmt: skip
        total = self.core_hours * 3600
        largest = [{"task": g[0], "variant": g[1], "learner": g[2], "cells": len(cs),
                    "episodes": cs[0].cell.config.episodes, "core_hours": round(s / 3600, 4),
                    "share": round(s / total, 4) if total > 0 else None} for s, g, cs in timed[:top]]  # fmt: skip
        missing = [{"task": g[0], "variant": g[1], "learner": g[2], "cells": len(cs), "reason": cs[0].reason}
                   for g, cs in groups.items() if all(c.core_seconds is None for c in cs)]  # fmt: skip
        done = [c for c in self.cells if c.source == "done"]
        remaining = [c.core_seconds for c in self.cells if c.source != "done" and c.core_seconds is not None]
        progress = {} if not any(c.source in ("done", "sweep") for c in self.cells) else {
            "done_cells": len(done), "done_core_hours": round(sum(c.core_seconds or 0.0 for c in done) / 3600, 4),
            "remaining_core_hours": round(sum(remaining) / 3600, 4),
            "remaining_wall_hours": round(_pool_seconds(remaining, self.workers) / 3600 if remaining else 0.0, 4),
            "from_sweep_cells": sum(c.source == "sweep" for c in self.cells),
        }  # fmt: skip
        return {
            "sweep": self.sweep, "cells": len(self.cells), "timed_cells": len(self.cells) - len(self.missing), **progress,
            "complete": not self.missing, "core_hours": round(self.core_hours, 4), "workers": self.workers,
            "wall_hours": round(self.wall_hours, 4), "largest": largest, "no_timing": missing,
            "timings": dict(self.timings),
            "method": ("per cell: the sum over its episodes of the timed per-episode CPU seconds, interpolated "
                       "in episodes as a power law between the timed episode counts; wall hours: the cells in "
                       "order on the first free worker; cells without timing count 0 in both"
                       + ("" if not self.missing else " (so both totals are lower bounds)")),
        }  # fmt: skip


def _cell_seconds(cell: Cell, timings: Timings) -> tuple[float | None, str]:
    from brl_mujoco.envs.registry import get_spec

    task = get_spec(cell.config.task).env_id(stochastic=False)
    key = (task, timing_key(cell.config.learner))
    measured = sorted(timings.points.get(key, {}).items())
    if len(measured) < 2:
        known = [f"episode {k}: {why}" for k, why in sorted(timings.unmeasured.get(key, {}).items())]
        have = [f"episode {k}: measured" for k, _ in measured]
        detail = "; ".join(have + known) or "this learner configuration was not timed on this task"
        return None, f"{task} with learner {cell.config.learner.name!r} needs timings at 2 episode counts ({detail})"
    train = [(k, t) for k, (t, _) in measured]
    evaluate = [(k, e) for k, (_, e) in measured]
    episodes, every = cell.config.episodes, cell.config.eval_every
    total = 0.0
    for k in range(1, episodes + 1):
        total += _power_law(train, k)
        if k % every == 0 or k == episodes:  # the episodes `Experiment.run_episode` evaluates
            total += _power_law(evaluate, k)
    return total, ""


def _pool_seconds(durations: Sequence[float], workers: int) -> float:
    """Wall seconds of jobs handed in order to the first free of `workers` (the local pool's rule)."""
    free = [0.0] * workers
    for d in durations:
        heapq.heappush(free, heapq.heappop(free) + d)
    return max(free)


def _folder_seconds(sweep: Sweep, folder: Path) -> tuple[dict[int, float], dict[tuple[str, str, str], float]]:
    """A sweep folder's finished cells' CPU seconds: by cell index, and the median per (task, variant, learner)."""
    from brl_mujoco.summary import median
    from brl_mujoco.sweep import read_cell_result

    done: dict[int, float] = {}
    groups: dict[tuple[str, str, str], list[float]] = {}
    for i, cell in enumerate(sweep.cells):
        result = read_cell_result(folder / "runs" / cell.path / "result.json")
        cpu = result.get("cpu_seconds") if result is not None else None
        if (result is not None and result.get("status") == "ok" and result.get("config_hash") == cell.hash
                and isinstance(cpu, int | float) and math.isfinite(cpu)):  # fmt: skip
            done[i] = float(cpu)
            groups.setdefault((cell.task, cell.variant, cell.learner), []).append(float(cpu))
    return done, {g: median(v) for g, v in groups.items()}


def estimate_sweep(sweep: Sweep | str | os.PathLike[str], timings: Timings | str | os.PathLike[str] | None = None,
                   workers: int | None = None, *, folder: str | os.PathLike[str] | None = None) -> Estimate:  # fmt: skip
    """Project a sweep's core-hours and wall hours from measured per-episode times.

    Args:
        sweep: a parsed `Sweep` or a sweep file's path.
        timings: `Timings`, or a ``speed.json`` path (default `timings_path`).
        workers: parallel runs for the wall time (default: this machine's cores).
        folder: the sweep's output folder, if it has started: its finished cells count at their
            own CPU seconds (and as done), the others of their task, variant and learner at the
            median of those, before the timings are consulted.

    Raises:
        SweepFileError: an invalid sweep file. ValueError: unreadable timings or a bad `workers`.
    """
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    if not isinstance(timings, Timings):
        timings = load_timings(timings)
    workers = check_integer(workers if workers is not None else os.cpu_count() or 1, "workers",
                            context="estimate_sweep: ")  # fmt: skip
    done, medians = _folder_seconds(sweep, Path(folder)) if folder is not None else ({}, {})
    cells = []
    for i, c in enumerate(sweep.cells):
        group = (c.task, c.variant, c.learner)
        if i in done:
            cells.append(CellEstimate(c, done[i], source="done"))
        elif group in medians:
            cells.append(CellEstimate(c, medians[group], source="sweep"))
        else:
            seconds, reason = _cell_seconds(c, timings)
            cells.append(CellEstimate(c, seconds, reason, "timings" if seconds is not None else ""))
    cells = tuple(cells)
    timed = [c.core_seconds for c in cells if c.core_seconds is not None]
    wall = _pool_seconds(timed, workers) if timed else 0.0
    return Estimate(sweep.name, cells, workers, sum(timed) / 3600, wall / 3600, timings.source)
