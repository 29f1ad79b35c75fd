"""Sweeps: many independent growing-batch runs (tasks x variants x learners x grid x seeds).

A sweep file (TOML) names the cells; every cell is one `ExperimentConfig` run in a process of
its own (a local ``spawn`` process pool by default, a Ray cluster when asked) and written to a
directory of its own::

    OUT/
      sweep.toml              the sweep file as given (copied)
      cells.json              every cell: id, directory, config hash
      runs/<EnvId>/<learner>/seed-<k>/
        config.json           the ExperimentConfig (ExperimentConfig.from_json round-trips it)
        metrics.csv           one row per episode (EpisodeMetrics fields; floats as repr: exact)
        result.json           status ("ok" or "failed", with the error), config hash, summary
      table.csv, table.md     per task, variant and learner: median [IQR] over seeds (`brl_mujoco.sweep_report`)
      results.md              (`reproduce` only) the command, the git commit, the table, the plots
      curves.json             per task, variant and learner: the learning curve's median and IQR band
      curves/<Task>-<variant>.png  learning curves: cost (log axis) and success, per learner, the oracle dashed
      invocations.json        (`reproduce` only) every invocation that ran cells here: command, commit, wall time

Workers receive and return plain JSON-able values (the config as JSON text, metrics as dicts);
the driver writes every file atomically as results arrive, so a remote Ray cluster needs no
shared filesystem (only brl_mujoco installed on its nodes). A run is a pure function of its
config (see `brl_mujoco.build`), and every worker runs single-threaded, so the local pool
and Ray give the same metrics for the same cells.

Resume: a cell is finished when its ``result.json`` says "ok" and records the hash of the
cell's current config; finished cells are skipped, everything else (new, changed, failed,
interrupted) runs. Two sweeps must not write into one folder at the same time.

Split over machines: ``shard=(K, N)`` (``brl reproduce --shard K/N``) runs only the cells whose
index in the sweep's order is K mod N; the others are neither run nor failed, and the folder's
table counts them as missing (``ok`` < ``seeds``, without failures). `merge_sweeps` (``brl
reproduce --merge DIR``) copies the finished cells of other folders of the same sweep file (the
same ``sweep.toml`` text, the same config hashes) into one folder, with every folder's
``invocations.json`` entries; a finished cell it already holds is never replaced by a different
result. `reproduce` then runs what is left and aggregates the whole: one table.

The sweep file::

    description = "..."                         # optional
    tasks = ["PendulumSwingup", "CartPoleBalance"]
    variants = ["deterministic", "stochastic"]  # default: ["deterministic"]
    seeds = 10                                  # 0..9, or a list of integers
    episodes = 20                               # or a table {default = 20, MountainCar = 50}
    eval_every = 1                              # optional, as episodes
    stop_when_solved = false                    # optional

    [learners.nfq]                              # a learner of `brl list` (learners/*.toml) ...
    iterations_per_episode = 5                  # ... with its keys overridden, as a child file would
    regressor = {n_epochs = 100}                # merged into the learner's [regressor] table
    grid = {"exploration.epsilon" = [0.1, 0.3], "regressor.n_epochs" = [50, 100]}  # cartesian product
    tasks = ["PendulumSwingup"]                 # optional: only these of the sweep's tasks (default: all)

    [learners.trees-small]
    base = "trees"                              # a custom label over a learner (or a .toml file's path)
    [learners.model-based]
    if_available = true                         # skipped (and noted) where no such learner exists

Ray is imported only here, and only when asked for.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import hashlib
import itertools
import json
import os
import re
import shlex
import sys
import time
import tomllib
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from brl_mujoco.config import (
    ExperimentConfig,
    LearnerConfig,
    LearnerFileError,
    learner_names,
    load_learner,
    merge_tables,
)
from brl_mujoco.data.atomic import atomic_write_text
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.metrics_file import format_metrics_csv
from brl_mujoco.parallel import run_in_processes
from brl_mujoco.results import provenance as run_provenance
from brl_mujoco.results import results_dir, write_result
from brl_mujoco.summary import finite_or_none
from brl_mujoco.validation import check_integer, is_integer

__all__ = ["Cell", "MergeReport", "Sweep", "SweepFileError", "SweepMergeError", "SweepReport", "check_shard",
           "config_hash", "load_sweep", "merge_sweeps", "parse_shard", "parse_sweep", "read_cell_result", "reproduce",
           "run_cell", "run_sweep", "sweeps_dir"]  # fmt: skip

VARIANTS = ("deterministic", "stochastic")
RESULT_FORMAT, RESULT_VERSION = "brl_mujoco.sweep.cell", 1
_TOP_KEYS = {"description", "tasks", "variants", "seeds", "episodes", "eval_every", "stop_when_solved", "learners"}
_LEARNER_KEYS = {"base", "if_available", "grid", "tasks"}
_SAFE = re.compile(r"[^A-Za-z0-9._=+-]+")


class SweepFileError(ValueError):
    """A sweep file that does not parse or validate; the message names the file and the key."""


# -- the sweep definition ----------------------------------------------------------------------
@dataclass(frozen=True)
class Cell:
    """One independent run of a sweep.

    Attributes:
        task: the task name (``"PendulumSwingup"``). variant: ``"deterministic"`` or ``"stochastic"``.
        learner: the learner's label in the sweep (with its grid point, e.g. ``"nfq[epsilon=0.1]"``).
        seed: the run's seed. config: the run's full configuration.
    """

    task: str
    variant: str
    learner: str
    seed: int
    config: ExperimentConfig

    @property
    def path(self) -> str:
        """The cell's directory relative to the sweep's ``runs/`` folder (POSIX separators)."""
        return f"{self.config.task.removeprefix('brl/')}/{_SAFE.sub('_', self.learner)}/seed-{self.seed}"

    @property
    def hash(self) -> str:
        return config_hash(self.config)


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file: the cells, and the learners left out because no such learner exists."""

    cells: tuple[Cell, ...]
    source: str  # the TOML text
    name: str  # the file's name (or "<string>")
    description: str = ""
    unavailable: tuple[str, ...] = ()


def config_hash(config: ExperimentConfig) -> str:
    """SHA-256 of the config's canonical JSON: equal iff the run is the same run."""
    # Round-trip first, so a tuple and the list JSON turns it into hash alike.
    return hashlib.sha256(ExperimentConfig.from_json(config.to_json()).to_json().encode()).hexdigest()


def _err(name: str, key: str, message: str) -> SweepFileError:
    return SweepFileError(f"{name}: key {key!r}: {message}")


def _positive_int(name: str, key: str, v: Any) -> int:
    if not is_integer(v, 1):
        raise _err(name, key, f"expected an integer >= 1, got {v!r}")
    return v


def _str_list(name: str, key: str, v: Any, allowed: Sequence[str] | None = None) -> list[str]:
    if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
        raise _err(name, key, f"expected a non-empty list of strings, got {v!r}")
    if allowed is not None:
        bad = [x for x in v if x not in allowed]
        if bad:
            raise _err(name, key, f"unknown value(s) {bad}; allowed: {list(allowed)}")
    if len(set(v)) != len(v):
        raise _err(name, key, f"duplicate entries in {v!r}")
    return v


def _per_task(name: str, key: str, table: dict[str, Any], tasks: Sequence[str], check: Callable[[str, Any], Any],
              what: str, example: str) -> dict[str, Any]:  # fmt: skip
    """Task -> value of a ``{default = value, <Task> = value}`` table (``episodes``, a learner's
    ``base``): keys are tasks of the sweep or ``default``, `check(key, value)` validates each value,
    and every task must get one."""
    bad = sorted(set(table) - set(tasks) - {"default"})
    if bad:
        raise _err(name, f"{key}.{bad[0]}", f"not a task of this sweep; allowed: {['default', *tasks]}")
    table = {k: check(f"{key}.{k}", v) for k, v in table.items()}
    missing = [] if "default" in table else sorted(set(tasks) - set(table))
    if missing:
        raise _err(name, key, f"no {what} for {missing}; add default = {example}")
    return {task: table.get(task, table.get("default")) for task in tasks}


def _learner_points(name: str, label: str, table: Any) -> list[tuple[str, LearnerConfig]] | None:
    """The (label, config) grid points of one ``[learners.<label>]`` table; None if its learner is unavailable.

    ``base`` (default: the label) names a learner of `brl list` or a learner file; the table's
    other keys override it as a child learner file would (`brl_mujoco.config.merge_tables`), and
    ``grid`` maps dotted keys (``"exploration.epsilon"``, ``"regressor.n_epochs"``) to lists.
    """
    key = f"learners.{label}"
    if not isinstance(table, dict):
        raise _err(name, key, f"expected a table, got {table!r}")
    base = table.get("base", label)
    if not isinstance(base, str) or not base:
        raise _err(name, f"{key}.base", f"expected a learner name or a learner file's path, got {base!r}")
    available = table.get("if_available", False)
    if not isinstance(available, bool):
        raise _err(name, f"{key}.if_available", f"expected true or false, got {available!r}")
    try:
        preset = load_learner(base)
    except LearnerFileError as e:
        if available and e.key in ("learner", "file"):
            return None
        raise _err(name, f"{key}.base" if "base" in table else key, str(e)) from None
    merged = merge_tables(preset.to_dict(), {k: v for k, v in table.items() if k not in _LEARNER_KEYS})
    merged["name"] = label
    grid = table.get("grid", {})
    if not isinstance(grid, dict):
        raise _err(name, f"{key}.grid", f"expected a table of lists, got {grid!r}")
    for gk, values in grid.items():
        if not isinstance(values, list) or not values:
            raise _err(name, f"{key}.grid.{gk}", f"expected a non-empty list of values, got {values!r}")
    points = []
    for combo in itertools.product(*grid.values()):
        learner = copy.deepcopy(merged)
        parts = []
        for gk, value in zip(grid, combo):
            *heads, last = gk.split(".")
            target = learner
            for head in heads:
                target = target.setdefault(head, {})
                if not isinstance(target, dict):
                    raise _err(name, f"{key}.grid.{gk}", f"{head!r} is not a table of the learner")
            target[last] = value
            parts.append(f"{last}={json.dumps(value, separators=(',', ':'))}")
        try:
            config = LearnerConfig.from_dict(learner, source=f"{name} [{key}]")
        except LearnerFileError as e:
            raise SweepFileError(str(e)) from None
        points.append((f"{label}[{','.join(parts)}]" if parts else label, config))
    return points


def parse_sweep(text: str, name: str = "<string>", overrides: Mapping[str, Any] | None = None) -> Sweep:
    """Parse and validate a sweep (TOML text) into its cells.

    Args:
        text: the TOML text (see the module docstring for its keys).
        name: the file's name, for error messages.
        overrides: top-level keys replacing the file's (e.g. ``{"seeds": 2, "episodes": 3}``),
            validated like the file's own.

    Raises:
        SweepFileError: bad TOML or a bad key; the message names the file, the key and what is allowed.
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SweepFileError(f"{name}: not valid TOML ({e})") from None
    raw.update(dict(overrides or {}))
    unknown = sorted(set(raw) - _TOP_KEYS)
    if unknown:
        raise _err(name, unknown[0], f"unknown key; allowed: {sorted(_TOP_KEYS)}")
    for required in ("tasks", "seeds", "learners"):
        if required not in raw:
            raise _err(name, required, "missing (required keys: tasks, seeds, learners)")
    tasks = _str_list(name, "tasks", raw["tasks"])
    variants = _str_list(name, "variants", raw.get("variants", ["deterministic"]), VARIANTS)
    seeds = raw["seeds"]
    if is_integer(seeds):
        seeds = list(range(_positive_int(name, "seeds", seeds)))
    elif not isinstance(seeds, list) or not seeds or not all(is_integer(s, 0) for s in seeds):
        raise _err(name, "seeds", f"expected an integer >= 1 (seeds 0..n-1) or a list of integers >= 0, got {seeds!r}")
    elif len(set(seeds)) != len(seeds):
        raise _err(name, "seeds", f"duplicate seeds in {seeds!r}")
    episodes = raw.get("episodes", 20)
    if isinstance(episodes, dict):
        episodes = _per_task(name, "episodes", episodes, tasks, lambda k, v: _positive_int(name, k, v), "budget", "N")
    else:
        episodes = dict.fromkeys(tasks, _positive_int(name, "episodes", episodes))
    eval_every = _positive_int(name, "eval_every", raw.get("eval_every", 1))
    stop = raw.get("stop_when_solved", False)
    if not isinstance(stop, bool):
        raise _err(name, "stop_when_solved", f"expected true or false, got {stop!r}")
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise _err(name, "description", f"expected a string, got {description!r}")
    learners = raw["learners"]
    if not isinstance(learners, dict) or not learners:
        raise _err(name, "learners", "expected a non-empty table of [learners.<name>] tables")

    points: list[tuple[str, str, LearnerConfig]] = []  # (the table's label, the grid point's label, config)
    unavailable = []
    only: dict[str, list[str]] = {}  # label -> the tasks its `tasks` key limits it to
    for label, table in learners.items():
        if isinstance(table, dict) and "tasks" in table:
            only[label] = _str_list(name, f"learners.{label}.tasks", table["tasks"], tasks)
        folder = _SAFE.sub("_", label)
        if not folder or folder.startswith("."):  # "", ".", "..", hidden names: not a cell folder of its own
            raise _err(name, f"learners.{label}", "a learner label names its cells' folder (runs/<EnvId>/<label>/), "
                       "so it must be a non-empty name that does not start with '.'; e.g. [learners.nfq-small]")  # fmt: skip
        found = _learner_points(name, label, table)
        if found is None:
            unavailable.append(label)
        else:
            points.extend((label, point, config) for point, config in found)
    if not points:
        raise _err(name, "learners", f"none available (unavailable: {unavailable}); known: {learner_names()}")
    cells = []
    for task in tasks:
        try:
            spec = get_spec(task)
        except ValueError as e:
            raise _err(name, "tasks", str(e)) from None
        for variant in variants:
            stochastic = variant == "stochastic"
            if stochastic and spec.noise is None:
                raise _err(name, "variants", f"task {task!r} has no stochastic variant")
            for table_label, label, learner in points:
                if task not in only.get(table_label, tasks):
                    continue
                for seed in seeds:
                    config = ExperimentConfig(spec.env_id(stochastic), learner, episodes[task], seed, eval_every, stop)
                    # Normalise through JSON (TOML lists vs the presets' tuples), as workers see it.
                    config = ExperimentConfig.from_json(config.to_json())
                    cells.append(Cell(spec.name, variant, label, seed, config))
    ids = [c.path for c in cells]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise _err(name, "learners", f"two cells share the directory {dup!r} (learner labels differ only in "
                   "characters outside [A-Za-z0-9._=+-])")  # fmt: skip
    return Sweep(tuple(cells), text, name, description, tuple(unavailable))


def load_sweep(path: str | os.PathLike[str], overrides: Mapping[str, Any] | None = None) -> Sweep:
    """Read and validate a sweep file (see `parse_sweep`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise SweepFileError(f"{path}: cannot read ({e.strerror or e})") from None
    return parse_sweep(text, str(path), overrides)


def sweeps_dir() -> Path:
    """The shipped sweep definitions (``benchmarks/sweeps/`` of a checkout)."""
    from brl_mujoco.paths import tasks_dir

    # tasks/ and benchmarks/ share a parent in a checkout; an installed wheel needs
    # benchmarks/sweeps force-included beside tasks/ under brl_mujoco/_data.
    return tasks_dir().parent / "benchmarks" / "sweeps"


# -- one cell, in a worker ---------------------------------------------------------------------
def run_cell(config_json: str) -> dict[str, Any]:
    """Run one cell in this process; never raises for a failing run (it is reported instead).

    Args:
        config_json: the cell's `ExperimentConfig` as JSON (plain text crosses process
            and machine boundaries without pickling our objects).

    Returns:
        ``{"result": {...}, "metrics": [row, ...]}``: the summary that becomes ``result.json``
        (``status`` "ok" or "failed" with ``error`` and ``traceback``) and the learning
        curve's rows (dicts over `brl_mujoco.metrics_file.METRIC_COLUMNS`; NaN where not evaluated).
    """
    # One thread per worker: the pool already fills the cores, and the thread count must not
    # differ between the local pool and Ray (BLAS reductions may round differently).
    os.environ["OMP_NUM_THREADS"] = "1"  # read by torch when a neural regressor first imports it
    from threadpoolctl import threadpool_limits

    from brl_mujoco import __version__
    from brl_mujoco.experiment import Experiment

    start, cpu = time.perf_counter(), time.process_time()
    result: dict[str, Any] = {"format": RESULT_FORMAT, "format_version": RESULT_VERSION, "status": "failed",
                              "package_version": __version__}  # fmt: skip
    rows: list[dict[str, Any]] = []
    try:
        config = ExperimentConfig.from_json(config_json)
        result["config_hash"] = config_hash(config)
        with threadpool_limits(1):
            exp = Experiment(config)
            try:
                metrics = exp.run()
            finally:
                exp.close()
        rows = [dataclasses.asdict(m) for m in metrics]
        solved, best, last = exp.solved_at, exp.best, metrics[-1]
        result.update(
            status="ok", episodes_run=len(metrics), transitions=last.transitions,
            episodes_to_solve=solved.episode if solved else None,
            seconds_to_solve=solved.interaction_seconds if solved else None,
            best_episode=best.episode if best else None,
            best_mean_test_cost=finite_or_none(best.mean_test_cost) if best else None,
            best_success_rate=finite_or_none(best.success_rate) if best else None,
            best_failure_rate=finite_or_none(best.failure_rate) if best else None,
            final_mean_test_cost=finite_or_none(last.mean_test_cost),
            final_success_rate=finite_or_none(last.success_rate),
        )  # fmt: skip
    except Exception as e:  # noqa: BLE001  (a failing cell is data for the sweep, not the sweep's end)
        result.update(error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc())
    result["wall_seconds"] = time.perf_counter() - start
    result["cpu_seconds"] = time.process_time() - cpu  # this process only: one core's work
    return {"result": result, "metrics": rows}


# -- files -------------------------------------------------------------------------------------
def _atomic_write(path: Path, text: str) -> None:
    """Write beside `path` under a hidden name, then ``os.replace``: a kill leaves old or new, never half."""
    atomic_write_text(path, text)


def _json(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n"


def read_cell_result(path: Path) -> dict[str, Any] | None:
    """A cell's ``result.json``, or None where it is missing, unreadable or not a cell result."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("format") == RESULT_FORMAT else None


def _is_finished(cell_dir: Path, cell: Cell) -> bool:
    result = read_cell_result(cell_dir / "result.json")
    return (result is not None and result.get("status") == "ok" and result.get("config_hash") == cell.hash
            and (cell_dir / "metrics.csv").is_file())  # fmt: skip


def _write_cell(cell_dir: Path, cell: Cell, output: Mapping[str, Any]) -> dict[str, Any]:
    result = {**output["result"], "cell": cell.path, "task": cell.task, "variant": cell.variant,
              "learner": cell.learner, "seed": cell.seed, "env_id": cell.config.task, "config_hash": cell.hash}  # fmt: skip
    # metrics first, result.json last: result.json is the commit mark that resume trusts.
    _atomic_write(cell_dir / "metrics.csv", format_metrics_csv(output.get("metrics", [])))
    _atomic_write(cell_dir / "result.json", _json(result))
    return result


def _failure(error: BaseException) -> dict[str, Any]:
    return {"result": {"format": RESULT_FORMAT, "format_version": RESULT_VERSION, "status": "failed",
                       "error": f"worker lost: {type(error).__name__}: {error}"}, "metrics": []}  # fmt: skip


# -- executors ---------------------------------------------------------------------------------
def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ImportError("running a sweep on Ray needs the ray package: pip install 'brl_mujoco[sweep]' "
                          "(or pip install ray)") from None  # fmt: skip
    return ray


def _run_ray(jobs: list[str], address: str, workers: int | None, on_done: Callable[[int, dict[str, Any]], None]) -> None:
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        if address == "local":
            # A private single-machine instance; loopback: nothing outside this machine joins it.
            ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False, _node_ip_address="127.0.0.1",
                     log_to_driver=False)  # fmt: skip
        else:
            ray.init(address=address, log_to_driver=False)
        started = True
    try:
        # num_cpus=1 per cell: one run per core, and Ray then sets OMP_NUM_THREADS=1 as well.
        remote = ray.remote(num_cpus=1, max_retries=0)(run_cell)
        refs = {remote.remote(job): i for i, job in enumerate(jobs)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    output = ray.get(ref)
                except Exception as e:  # noqa: BLE001  (worker crash, node lost: recorded, the sweep goes on)
                    output = _failure(e)
                on_done(refs[ref], output)
    finally:
        if started:
            ray.shutdown()


# -- splitting and merging ---------------------------------------------------------------------
class SweepMergeError(ValueError):
    """Sweep folders that cannot be merged into one table; the message names the folders (or the cell) and why."""


def check_shard(shard: Any, name: str = "shard") -> tuple[int, int]:
    """`shard` as ``(K, N)``: two integers with N >= 1 and K in 0..N-1 (the cells whose index is K mod N).

    Raises:
        ValueError: anything else; the message names `name`, the value and what is allowed.
    """
    if not isinstance(shard, tuple | list) or len(shard) != 2 or not all(is_integer(v) for v in shard):
        raise ValueError(f"{name} must be a pair (K, N) of integers with N >= 1 and K in 0..N-1, got {shard!r}")
    k, n = int(shard[0]), int(shard[1])
    if n < 1:
        raise ValueError(f"{name} {k}/{n}: N, the number of shards, must be an integer >= 1")
    if not 0 <= k < n:
        raise ValueError(f"{name} {k}/{n}: K must be in 0..{n - 1} (shard K/N runs the cells whose index is K mod N)")
    return k, n


def parse_shard(text: str, name: str = "--shard") -> tuple[int, int]:
    """``"K/N"`` (``brl reproduce --shard``) as ``(K, N)``.

    Raises:
        ValueError: not two integers ``K/N`` with N >= 1 and K in 0..N-1; the message names the text.
    """
    match = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if match is None:
        raise ValueError(f"{name} {text!r}: expected K/N, two integers with N >= 1 and K in 0..N-1 (e.g. 0/2)")
    return check_shard((int(match[1]), int(match[2])), name)


def _shard_cells(cells: Sequence[Cell], shard: tuple[int, int] | None) -> list[Cell]:
    if shard is None:
        return list(cells)
    k, n = shard
    return [c for i, c in enumerate(cells) if i % n == k]


@dataclass
class MergeReport:
    """What `merge_sweeps` did.

    Attributes:
        into: the folder merged into. copied: per source folder (as given), the finished cells copied from it.
        kept: cells a source also had finished with the same result, left as they were.
        invocations: the entries of ``into/invocations.json`` after the merge.
    """

    into: Path
    copied: dict[str, int] = field(default_factory=dict)
    kept: int = 0
    invocations: int = 0


# What the machine decides, not the run: two folders whose cells differ only here hold the same result.
_MACHINE_RESULT_KEYS = frozenset({"wall_seconds", "cpu_seconds", "package_version"})


def _run_figures_of(cell_dir: Path) -> tuple[dict[str, Any], list[dict[str, str]]]:
    """A finished cell's result.json and metrics.csv rows (as written: exact), without wall-clock figures."""
    result = read_cell_result(cell_dir / "result.json") or {}
    with open(cell_dir / "metrics.csv", newline="", encoding="utf-8") as fh:
        rows = [{k: v for k, v in row.items() if not k.startswith("wall")} for row in csv.DictReader(fh)]
    return {k: v for k, v in result.items() if k not in _MACHINE_RESULT_KEYS}, rows


def _write_sweep_files(out: Path, sweep: Sweep) -> None:
    (out / "runs").mkdir(parents=True, exist_ok=True)
    _atomic_write(out / "sweep.toml", sweep.source)
    _atomic_write(out / "cells.json", _json({"sweep": sweep.name, "unavailable_learners": list(sweep.unavailable),
                                             "cells": [{"path": c.path, "config_hash": c.hash} for c in sweep.cells]}))  # fmt: skip


def _read_invocations(path: Path) -> list[dict[str, Any]]:
    try:
        entries = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    return [e for e in entries if isinstance(e, dict)] if isinstance(entries, list) else []


def merge_sweeps(into: str | os.PathLike[str], sources: Sequence[str | os.PathLike[str]],
                 sweep: Sweep | str | os.PathLike[str] | None = None) -> MergeReport:  # fmt: skip
    """Copy the finished cells of other folders of one sweep (its shards, run elsewhere) into `into`.

    A source's cell is taken when its ``result.json`` says "ok" with the config hash of the cell in
    `sweep` (and its ``metrics.csv`` exists); everything else of it (failed, unfinished, another
    config) is left out, for `run_sweep` to run. Each source's ``invocations.json`` entries join
    `into`'s, each entry once, so the results file names every machine's invocation. Every check
    is made before anything is written: a refused merge changes nothing.

    Args:
        into: the folder merged into (created if missing; its sweep.toml and cells.json are written).
        sources: sweep folders (`run_sweep`'s `out`) that ran the same sweep file.
        sweep: the sweep (a `Sweep` or a sweep file's path); default: ``into/sweep.toml``. Pass the
            `Sweep` of a sweep parsed with overrides: sweep.toml holds the file's text only.

    Returns:
        A `MergeReport`.

    Raises:
        SweepMergeError: a source that is `into` itself, is not a sweep folder, or whose sweep.toml
            differs from the sweep's (both files named); a cell finished in two folders with
            different results (the cell and both folders named): `into`'s finished cells are never
            replaced by a different result.
        SweepFileError: `sweep` not given and ``into/sweep.toml`` missing or invalid.
    """
    into = Path(into)
    if sweep is None:
        sweep = load_sweep(into / "sweep.toml")
    elif not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    if isinstance(sources, str | os.PathLike):
        sources = [sources]
    folders = [Path(s) for s in sources]
    for src in folders:
        if src.resolve() == into.resolve():
            raise SweepMergeError(f"cannot merge {src} into itself (--out and --merge name one folder)")
        toml = src / "sweep.toml"
        try:
            text = toml.read_text(encoding="utf-8")
        except OSError as e:
            why = e.strerror or e
            raise SweepMergeError(f"cannot merge {src}: not a sweep folder (cannot read {toml}: {why})") from None
        if text != sweep.source:
            raise SweepMergeError(
                f"cannot merge {src} into {into}: {toml} differs from {sweep.name}, the sweep of {into}; one table "
                "comes from one sweep file, so every folder must have run the same file (compare the two)")  # fmt: skip
    plan: list[tuple[Cell, Path, Path]] = []  # (cell, source folder, its cell directory to copy)
    kept = 0
    for cell in sweep.cells:
        have = into / "runs" / cell.path if _is_finished(into / "runs" / cell.path, cell) else None
        for src in folders:
            d = src / "runs" / cell.path
            if not _is_finished(d, cell):
                continue
            if have is None:
                plan.append((cell, src, d))
                have = d
            elif _run_figures_of(have) == _run_figures_of(d):
                kept += 1
            else:
                raise SweepMergeError(
                    f"cell {cell.path}: {d} holds a different result from {have} (same config, other figures); "
                    "a merge never replaces a finished cell with a different result: remove the one to drop")  # fmt: skip
    _write_sweep_files(into, sweep)
    report = MergeReport(into=into, copied={str(s): 0 for s in folders}, kept=kept)
    for cell, src, d in plan:
        target = into / "runs" / cell.path
        _atomic_write(target / "config.json", cell.config.to_json() + "\n")
        _atomic_write(target / "metrics.csv", (d / "metrics.csv").read_text(encoding="utf-8"))
        _atomic_write(target / "result.json", (d / "result.json").read_text(encoding="utf-8"))  # last: the commit mark
        report.copied[str(src)] += 1
    entries, seen = [], set()
    for folder in (into, *folders):
        for entry in _read_invocations(folder / "invocations.json"):
            key = json.dumps(entry, sort_keys=True)
            if key not in seen:
                seen.add(key)
                entries.append(entry)
    if entries:
        _atomic_write(into / "invocations.json", _json(entries))
    report.invocations = len(entries)
    return report


# -- running a sweep ---------------------------------------------------------------------------
@dataclass
class SweepReport:
    """What a sweep did and where its outputs are.

    Attributes:
        out: the sweep folder. ran, skipped, failed: cell counts (failed is among ran).
        missing: cells of the sweep with no result for their config after the run (other shards').
        shard: the ``(K, N)`` run, or None. merged: what `merge_sweeps` copied in (`reproduce` with `merge`).
        table_csv, table_md: the aggregated table. plots: the learning-curve figures.
        results: every cell's ``result.json`` content. wall_seconds: the sweep's wall time.
        results_md, results_file: ``results.md`` and the results file of `reproduce` (None for a plain sweep).
    """

    out: Path
    ran: int = 0
    skipped: int = 0
    failed: int = 0
    table_csv: Path | None = None
    table_md: Path | None = None
    plots: list[Path] = field(default_factory=list)
    results: list[dict[str, Any]] = field(default_factory=list)
    wall_seconds: float = 0.0
    results_md: Path | None = None
    results_file: Path | None = None
    missing: int = 0
    shard: tuple[int, int] | None = None
    merged: MergeReport | None = None


def run_sweep(sweep: Sweep | str | os.PathLike[str], out: str | os.PathLike[str], *, ray_address: str | None = None,
              workers: int | None = None, overrides: Mapping[str, Any] | None = None, plots: bool = True,
              progress: Callable[[int, int, dict[str, Any]], None] | None = None,
              shard: tuple[int, int] | None = None) -> SweepReport:  # fmt: skip
    """Run every unfinished cell of a sweep (of its shard), then aggregate all cells into tables and plots.

    Args:
        sweep: a parsed `Sweep`, or the path of a sweep file.
        out: the sweep folder (created; an existing one is resumed).
        ray_address: None: a local process pool. ``"local"``: start a private local Ray
            instance. Otherwise the address of a Ray cluster to connect to (``"auto"``,
            ``"ray://host:10001"``, ``"host:6379"``). An already initialised Ray is used as is.
        workers: parallel runs (default: all cores; for Ray "local", its CPUs).
        overrides: top-level sweep keys replacing the file's (only with a path).
        plots: draw the learning-curve figures.
        progress: called as ``progress(done, total, result)`` after each cell (total: the shard's cells).
        shard: ``(K, N)``: only the cells whose index in the sweep's order is K mod N (one of N
            machines' share); the others are neither run nor failed: missing from the table
            until the folders are merged (`merge_sweeps`). None: every cell.

    Returns:
        A `SweepReport`.

    Raises:
        SweepFileError: an invalid sweep file. ImportError: Ray asked for but not installed.
        ValueError: a bad `workers` or `shard` (the message names it and what is allowed).
    """
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep, overrides)
    elif overrides:
        raise ValueError("run_sweep: overrides apply to a sweep file; parse_sweep(..., overrides=) a Sweep instead")
    if workers is not None:
        check_integer(workers, "workers", context="run_sweep: ")
    if shard is not None:
        shard = check_shard(shard, "run_sweep: shard")
    start = time.perf_counter()
    out = Path(out)
    runs = out / "runs"
    _write_sweep_files(out, sweep)
    cells = _shard_cells(sweep.cells, shard)
    todo = [c for c in cells if not _is_finished(runs / c.path, c)]
    for c in todo:  # config.json up front: an interrupted sweep shows what it was running
        _atomic_write(runs / c.path / "config.json", c.config.to_json() + "\n")
    report = SweepReport(out=out, skipped=len(cells) - len(todo), shard=shard)

    def on_done(i: int, output: dict[str, Any]) -> None:
        result = _write_cell(runs / todo[i].path, todo[i], output)
        report.ran += 1
        report.failed += result["status"] != "ok"
        if progress is not None:
            progress(report.ran + report.skipped, len(cells), result)

    jobs = [c.config.to_json() for c in todo]
    if jobs:
        if ray_address is None:
            # A worker that died (BrokenProcessPool and the like) fails its cells only.
            run_in_processes(run_cell, jobs, min(workers or os.cpu_count() or 1, len(jobs)),
                             lambda r: on_done(r.index, r.value if r.ok else _failure(r.error)))  # fmt: skip
        else:
            _run_ray(jobs, ray_address, workers, on_done)
    report.results = [r for c in sweep.cells if (r := read_cell_result(runs / c.path / "result.json")) is not None]
    have = {(r.get("cell"), r.get("config_hash")) for r in report.results}
    report.missing = sum((c.path, c.hash) not in have for c in sweep.cells)
    from brl_mujoco.sweep_report import aggregate  # reporting reads this module's cells and files

    report.table_csv, report.table_md, report.plots = aggregate(out, sweep, plots=plots)
    report.wall_seconds = time.perf_counter() - start
    return report


# -- aggregation -------------------------------------------------------------------------------
# -- the benchmark ------------------------------------------------------------------------------
def reproduce(quick: bool, out: str | os.PathLike[str], ray_address: str | None = None, workers: int | None = None,
              *, sweep_file: str | os.PathLike[str] | None = None, overrides: Mapping[str, Any] | None = None,
              command: str | None = None, plots: bool = True,
              progress: Callable[[int, int, dict[str, Any]], None] | None = None,
              results: str | os.PathLike[str] | None = None, shard: tuple[int, int] | None = None,
              merge: Sequence[str | os.PathLike[str]] = ()) -> SweepReport:  # fmt: skip
    """Regenerate the project's results table: the benchmark sweep, its table, plots, ``results.md`` and results file.

    The full sweep (``benchmarks/sweeps/full.toml``): MountainCar, PendulumSwingup,
    CartPoleBalance and CartPoleSwingup, deterministic and stochastic, the shipped learner
    families (`learners/`), 10 seeds. The quick one (``quick.toml``) is a small version for a
    laptop (2 cores, well under 15 minutes).

    Args:
        quick: the quick sweep instead of the full one.
        out: the output folder (an existing one is resumed: finished cells are kept).
        ray_address: as `run_sweep` (None: local processes).
        workers: parallel runs (default: all cores).
        sweep_file: another sweep file instead of the shipped one.
        overrides: top-level sweep keys replacing the file's (e.g. a tiny budget for CI).
        command: the command line to record in ``results.md`` (default: the ``brl reproduce`` equivalent).
        plots: draw the learning curves.
        progress: as `run_sweep`.
        results: where the results file goes (`brl_mujoco.results.write_result`; default
            ``benchmarks/results/reproduce-<sweep file's stem>.json``), from which ``brl docs``
            generates the README's results block and ``docs/results.md``.
        shard: ``(K, N)``: run only this machine's share of the cells (as `run_sweep`).
        merge: sweep folders of the same sweep file (other machines' shards) whose finished cells
            and invocations are merged into `out` first (`merge_sweeps`); what is then left runs here.

    Returns:
        The `SweepReport`; ``results_md`` is ``OUT/results.md`` (the command, the git commit,
        the table, the plots); the table alone is in ``OUT/table.csv`` and ``OUT/table.md``.

    Raises:
        SweepFileError: an invalid sweep file. SweepMergeError: a folder of `merge` that cannot be
            merged (`merge_sweeps`). ValueError: a bad `shard` or `workers`.
    """
    path = Path(sweep_file) if sweep_file is not None else sweeps_dir() / ("quick.toml" if quick else "full.toml")
    sweep = load_sweep(path, overrides)
    out = Path(out)
    if shard is not None:
        shard = check_shard(shard, "reproduce: shard")
    if isinstance(merge, str | os.PathLike):
        merge = [merge]
    if command is None:
        parts = ["brl", "reproduce"] + (["--quick"] if quick else []) + ["--out", str(out)]
        parts += ["--ray-address", ray_address] if ray_address else []
        parts += ["--workers", str(workers)] if workers else []
        parts += ["--results", str(results)] if results is not None else []
        parts += ["--shard", f"{shard[0]}/{shard[1]}"] if shard is not None else []
        for folder in merge:
            parts += ["--merge", str(folder)]
        command = shlex.join(parts)
        if sweep_file is not None or overrides:
            command += f"  # sweep file {path}" + (f", overrides {json.dumps(dict(overrides))}" if overrides else "")
    origin = run_provenance(command)  # the commit the sweep starts from, not one made while it ran
    commit, dirty = origin["git_commit"], origin["git_dirty"]
    merged = merge_sweeps(out, merge, sweep) if merge else None
    # Every invocation that runs cells of this folder is recorded before it starts (a sweep resumed or split over
    # machines is one table): one killed before its end stays in the list as unfinished.
    invocations_path = out / "invocations.json"
    entry = {"command": command, "git_commit": commit, "git_dirty": dirty, "date": origin["date"],
             "cpus": os.cpu_count(), "finished": False,
             **({"shard": f"{shard[0]}/{shard[1]}"} if shard is not None else {})}  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    _atomic_write(invocations_path, _json([*_read_invocations(invocations_path), entry]))
    report = run_sweep(sweep, out, ray_address=ray_address, workers=workers, plots=plots, progress=progress,
                       shard=shard)  # fmt: skip
    report.merged = merged
    from brl_mujoco import __version__
    from brl_mujoco.sweep_report import table_rows

    table = report.table_md.read_text(encoding="utf-8") if report.table_md else ""
    plots_md = "\n".join(f"![{p.stem}]({p.relative_to(out).as_posix()})" for p in report.plots)
    provenance = [
        f"- command: `{command}`",
        f"- git commit: `{commit}`" + (" (with uncommitted changes)" if dirty else ""),
        (f"- brl_mujoco {__version__}, Python {sys.version.split()[0]}, {os.cpu_count()} CPUs, "
         f"{'local processes' if ray_address is None else f'Ray ({ray_address})'}"),
        (f"- sweep: `{path.name}` (sha256 {hashlib.sha256(sweep.source.encode()).hexdigest()[:12]}), "
         f"{len(sweep.cells)} runs: {report.ran} run now, {report.skipped} already done, {report.failed} failed"
         + (f", {report.missing} missing (not run here)" if report.missing else "")),
        f"- wall time this invocation: {report.wall_seconds:.0f} s",
    ]  # fmt: skip
    if shard is not None:
        provenance.append(f"- shard {shard[0]}/{shard[1]}: the cells whose index in the sweep is {shard[0]} mod "
                          f"{shard[1]}; the other shards' cells are missing here until merged (`--merge`)")  # fmt: skip
    if merged is not None:
        provenance.append("- merged from: " + ", ".join(f"`{k}` ({n} runs)" for k, n in merged.copied.items()))
    if sweep.unavailable:
        provenance.append(f"- no such learner in this build, skipped: {', '.join(sweep.unavailable)}")
    if sweep.description:
        provenance += ["", sweep.description.strip()]
    invocations = _read_invocations(invocations_path)
    done = {**entry, "finished": True, "ran": report.ran, "failed": report.failed, "wall_seconds": report.wall_seconds,
            **({"merged": dict(merged.copied)} if merged is not None else {})}  # fmt: skip
    invocations = [done if e == entry else e for e in invocations] if entry in invocations else [*invocations, done]
    _atomic_write(invocations_path, _json(invocations))
    lines = [f"# brl_mujoco benchmark results{' (quick)' if quick else ''}", "", *provenance,
             "", "## Results", "", table, "## Learning curves", "", plots_md, ""]  # fmt: skip
    report.results_md = out / "results.md"
    _atomic_write(report.results_md, "\n".join(lines))
    figures = {"title": f"Results sweep ({path.stem})", "description": sweep.description.strip(),
               "sweep": path.name, "sweep_sha256": hashlib.sha256(sweep.source.encode()).hexdigest(),
               "cells": len(sweep.cells), "ran": report.ran, "skipped": report.skipped, "failed": report.failed,
               "missing": report.missing,
               "unavailable_learners": list(sweep.unavailable), "wall_seconds": report.wall_seconds,
               "runner": "local processes" if ray_address is None else f"Ray ({ray_address})",
               "rows": table_rows(report.table_csv) if report.table_csv else [],
               "curves": json.loads((out / "curves.json").read_text(encoding="utf-8")),
               "invocations": invocations}  # fmt: skip
    report.results_file = write_result("reproduce", figures, origin=origin,
                                  out=results if results is not None else results_dir() / f"reproduce-{path.stem}.json")
    return report
