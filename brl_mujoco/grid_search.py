"""The thesis's GP hyperparameter grid search (Cunha 2015, section 4.4, Tables 4.1, 4.3, 4.5, 4.7).

Every point of a grid over the kernel's length scale, signal and noise levels is one GP-FQI run
(an `ExperimentConfig` whose GP kernel is ``signal^2 * Matern-5/2(length_scale) + noise^2`` with
fixed hyperparameters) on the same task, budget and seeds; the points then rank by the success
rate and mean test cost of their best policy, and the ten best make the thesis-style table.

Points run in parallel processes (`brl_mujoco.parallel.run_in_processes`, spawn context).
What crosses the process boundary is JSON text (the config out, a dict of plain values back):
nothing is pickled but strings and numbers.

A spec is a `GridSpec`, or the same fields as a dict or a TOML file::

    task = "brl/MountainCar-v0"
    learner = "gp"                  # the GP learner (learners/) whose other settings every point keeps
    length_scales = [0.05, 0.1, 0.2]
    signals = [1.0]
    noises = [0.01, 0.03, 0.1]
    episodes = 20
    seeds = [0, 1, 2]

    python -m brl_mujoco.grid_search grid.toml --workers 2 --out results/grid
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import statistics
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from brl_mujoco.parallel import run_in_processes
from brl_mujoco.summary import median
from brl_mujoco.validation import check_integer, is_integer

__all__ = ["COLUMNS", "GridResult", "GridSpec", "markdown_table", "rank", "run_grid", "run_point", "write_csv"]

_AXES = ("length_scales", "signals", "noises")


def _positive(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value > 0


@dataclass(frozen=True)
class GridSpec:
    """A hyperparameter grid over one task.

    Attributes:
        task: The task id, e.g. ``"brl/MountainCar-v0"``.
        length_scales: Length-scale axis; each value one number for all inputs or a tuple of one
            per input, in the base learner's ``length_scale_units`` (``"task"``: multiples of the
            task's length scales; ``"range"``: fractions of each input's range; ``"input"``: the
            inputs' own units).
        signals: Signal standard deviations (the kernel's ``ConstantKernel`` is its square).
        noises: Noise standard deviations (the kernel's ``WhiteKernel`` is its square). With the
            base learner's ``normalize_y=True`` both are relative to the std of the targets.
        learner: A GP learner (a name of `brl list` or a learner file) whose other settings every point keeps.
        episodes: Growing-batch episodes per run.
        seeds: Seeds; every point runs once per seed.
        nu: Matern smoothness (2.5: CLS2's Matern-5/2).
        eval_every: Evaluate the greedy policy every this many episodes (and after the last).
        stop_when_solved: End a run at its first policy that reaches X+ from every start.
    """

    task: str
    length_scales: tuple[float | tuple[float, ...], ...]
    signals: tuple[float, ...]
    noises: tuple[float, ...]
    learner: str = "gp"
    episodes: int = 20
    seeds: tuple[int, ...] = (0,)
    nu: float = 2.5
    eval_every: int = 1
    stop_when_solved: bool = False

    def __post_init__(self) -> None:
        from brl_mujoco.config import LearnerFileError, load_learner

        def tupled(value: Any) -> Any:
            return tuple(tupled(v) for v in value) if isinstance(value, list | tuple) else value

        for name in (*_AXES, "seeds"):  # TOML and JSON give lists; keep the spec hashable
            object.__setattr__(self, name, tupled(getattr(self, name)))
        for name in _AXES:
            axis = getattr(self, name)
            if not isinstance(axis, tuple) or not axis:
                raise ValueError(f"grid axis {name!r} is empty; give at least one value")
            for value in axis:
                scales = value if name == "length_scales" and isinstance(value, tuple) else (value,)
                if not scales or not all(_positive(v) for v in scales):
                    raise ValueError(f"grid axis {name!r}: values must be positive finite numbers, got {value!r}")
        if not self.seeds or not all(is_integer(s, 0) for s in self.seeds):
            raise ValueError(f"seeds must be a non-empty list of non-negative integers, got {self.seeds!r}")
        try:
            regressor = load_learner(self.learner).regressor.type
        except LearnerFileError as e:
            raise ValueError(f"learner: {e}") from None
        if regressor not in ("gp", "local_gp"):
            raise ValueError(f"learner must be a GP learner (regressor 'gp' or 'local_gp'), got {self.learner!r} "
                             f"({regressor!r})")  # fmt: skip
        for name in ("episodes", "eval_every"):
            check_integer(getattr(self, name), name)
        if not _positive(self.nu):
            raise ValueError(f"nu must be a positive number, got {self.nu!r}")

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> GridSpec:
        """Build a spec from a dict (a parsed TOML or JSON file).

        Raises:
            ValueError: An unknown or missing key, or an invalid value (see the attributes).
        """
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(raw) - set(names))
        if unknown:
            raise ValueError(f"unknown grid spec key(s) {unknown}; allowed: {names}")
        missing = sorted({"task", *_AXES} - set(raw))
        if missing:
            raise ValueError(f"grid spec is missing {missing}")
        return cls(**raw)

    @classmethod
    def from_toml(cls, path: str | Path) -> GridSpec:
        """Read a spec from a TOML file (keys as in `from_dict`)."""
        with open(path, "rb") as f:
            return cls.from_dict(tomllib.load(f))

    def points(self) -> list[tuple[float | tuple[float, ...], float, float]]:
        """Every (length scale, signal, noise) of the grid, length scale varying slowest."""
        return [(ell, sf, sn) for ell in self.length_scales for sf in self.signals for sn in self.noises]

    def config(self, length_scale: float | tuple[float, ...], signal: float, noise: float, seed: int) -> Any:
        """The `ExperimentConfig` of one grid point and seed: the base learner with that fixed kernel."""
        from brl_mujoco.config import ExperimentConfig, load_learner
        from brl_mujoco.learn.gp import matern_kernel_spec

        base = load_learner(self.learner)
        ell = list(length_scale) if isinstance(length_scale, tuple) else length_scale
        params = {**base.regressor.params, "kernel": matern_kernel_spec(ell, signal, noise, self.nu),
                  "hyperparameters": "fixed"}  # fmt: skip
        learner = dataclasses.replace(base, regressor=dataclasses.replace(base.regressor, params=params))
        return ExperimentConfig(self.task, learner, episodes=self.episodes, seed=seed, eval_every=self.eval_every,
                                stop_when_solved=self.stop_when_solved)  # fmt: skip


@dataclass(frozen=True)
class GridResult:
    """One grid point's outcome over its seeds.

    Attributes:
        length_scale, signal, noise: The point.
        episodes_to_solve: Median over seeds of the first episode whose greedy policy reached X+
            from every evaluation start (an unsolved seed counts as never, `brl_mujoco.summary`);
            None if that median is never.
        solved_runs: Seeds that solved the task within the budget.
        best_mean_test_cost: Median over seeds of the best policy's mean test cost (NaN if a seed
            had no evaluated policy).
        success_rate: Mean over seeds of the best policy's success rate.
        runs: Number of seeds.
        wall_seconds: Total wall-clock seconds of the point's runs.
    """

    length_scale: float | tuple[float, ...]
    signal: float
    noise: float
    episodes_to_solve: float | None
    solved_runs: int
    best_mean_test_cost: float
    success_rate: float
    runs: int
    wall_seconds: float


#: Table columns, as the thesis's Tables 4.1/4.3 (plus the run counts and time).
COLUMNS = ("rank", "length_scale", "signal", "noise", "episodes_to_solve", "solved_runs", "best_mean_test_cost",
           "success_rate", "runs", "wall_seconds")  # fmt: skip


def run_point(config_json: str) -> str:
    """Run one GP-FQI experiment from its config JSON; its summary as JSON (the process-pool task).

    Returns:
        JSON of ``episodes_to_solve`` (None if unsolved), ``best_mean_test_cost``,
        ``best_success_rate`` and ``wall_seconds``.
    """
    from threadpoolctl import threadpool_limits

    from brl_mujoco.config import ExperimentConfig
    from brl_mujoco.experiment import Experiment

    # One BLAS thread per process: the pool already fills the cores, and GP solves are small.
    with threadpool_limits(limits=1, user_api="blas"):
        experiment = Experiment(ExperimentConfig.from_json(config_json))
        try:
            experiment.run()
        finally:
            experiment.close()
    best = experiment.best
    return json.dumps({
        "episodes_to_solve": None if experiment.solved_at is None else experiment.solved_at.episode,
        "best_mean_test_cost": float("nan") if best is None else best.mean_test_cost,
        "best_success_rate": 0.0 if best is None else best.success_rate,
        "wall_seconds": experiment.metrics[-1].wall_seconds if experiment.metrics else 0.0,
    })  # fmt: skip


def _summarise(point: tuple[Any, float, float], runs: list[dict[str, Any]]) -> GridResult:
    median_episodes = median(r["episodes_to_solve"] for r in runs)
    return GridResult(
        length_scale=point[0], signal=point[1], noise=point[2],
        episodes_to_solve=None if math.isinf(median_episodes) else median_episodes,
        solved_runs=sum(r["episodes_to_solve"] is not None for r in runs),
        best_mean_test_cost=median(r["best_mean_test_cost"] for r in runs),
        success_rate=float(statistics.fmean(r["best_success_rate"] for r in runs)), runs=len(runs),
        wall_seconds=float(sum(r["wall_seconds"] for r in runs)),
    )  # fmt: skip


def run_grid(spec: GridSpec, workers: int = 1) -> list[GridResult]:
    """Run every point and seed of the grid; the results ranked best first (`rank`).

    Args:
        spec: The grid.
        workers: Parallel processes (spawn context); 1 runs everything in this process.

    Raises:
        ValueError: ``workers`` is not an integer >= 1.
    """
    check_integer(workers, "workers")
    points = spec.points()
    jobs = [(i, spec.config(*point, seed).to_json()) for i, point in enumerate(points) for seed in spec.seeds]
    if workers == 1:
        outputs = [run_point(text) for _, text in jobs]
    else:  # a failed run fails the grid, once every run has ended (the first failure in job order)
        outputs = [r.get() for r in run_in_processes(run_point, [text for _, text in jobs], min(workers, len(jobs)))]
    per_point: list[list[dict[str, Any]]] = [[] for _ in points]
    for (i, _), output in zip(jobs, outputs, strict=True):
        per_point[i].append(json.loads(output))
    return rank([_summarise(point, runs) for point, runs in zip(points, per_point, strict=True)])


def rank(results: list[GridResult]) -> list[GridResult]:
    """Best first: highest success rate, then lowest mean test cost, then fewest episodes to solve."""

    def key(r: GridResult) -> tuple[float, float, float]:
        cost = math.inf if math.isnan(r.best_mean_test_cost) else r.best_mean_test_cost
        return (-r.success_rate, cost, math.inf if r.episodes_to_solve is None else r.episodes_to_solve)

    return sorted(results, key=key)


def _row(rank_: int, r: GridResult) -> dict[str, Any]:
    ell = " ".join(f"{v:g}" for v in r.length_scale) if isinstance(r.length_scale, tuple) else f"{r.length_scale:g}"
    return {
        "rank": rank_, "length_scale": ell, "signal": f"{r.signal:g}", "noise": f"{r.noise:g}",
        "episodes_to_solve": "-" if r.episodes_to_solve is None else f"{r.episodes_to_solve:g}",
        "solved_runs": f"{r.solved_runs}/{r.runs}", "best_mean_test_cost": f"{r.best_mean_test_cost:.2f}",
        "success_rate": f"{r.success_rate:.3f}", "runs": r.runs, "wall_seconds": f"{r.wall_seconds:.1f}",
    }  # fmt: skip


def write_csv(results: list[GridResult], path: str | Path) -> None:
    """Write every result, in the given (ranked) order, as CSV with the `COLUMNS` header."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(_row(i + 1, r) for i, r in enumerate(results))


def markdown_table(results: list[GridResult], top: int = 10) -> str:
    """The ``top`` best results (given ranked) as a Markdown table, as the thesis's Table 4.1."""
    header = ["rank", "length scale", "signal", "noise", "episodes to solve", "solved runs",
              "best mean test cost", "success rate"]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for i, r in enumerate(results[:top]):
        row = _row(i + 1, r)
        lines.append("| " + " | ".join(str(row[c]) for c in COLUMNS[:8]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Command line: run a TOML grid spec, write ``grid.csv`` and ``grid.md``, print the table."""
    parser = argparse.ArgumentParser(description="GP-FQI hyperparameter grid search (thesis Tables 4.1/4.3)")
    parser.add_argument("spec", help="TOML grid spec (see the module docstring)")
    parser.add_argument("--workers", type=int, default=1, help="parallel processes")
    parser.add_argument("--out", default=".", help="directory for grid.csv and grid.md")
    args = parser.parse_args(argv)
    results = run_grid(GridSpec.from_toml(args.spec), workers=args.workers)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(results, out / "grid.csv")
    table = markdown_table(results)
    (out / "grid.md").write_text(table)
    sys.stdout.write(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
