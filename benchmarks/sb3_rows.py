"""Stable-Baselines3 DQN and PPO with their defaults on a `brl reproduce` sweep's tasks and seeds: rows for its table.

What a user would pick instead of our learners (issue 47): for every (task, variant) of a
``brl reproduce`` results file's ``rows`` (default ``benchmarks/results/reproduce-quick.json``) and
every seed of its sweep (``benchmarks/sweeps/<record["sweep"]>``), train
``stable_baselines3.DQN("MlpPolicy", env, seed=seed, device="cpu")`` and the same with ``PPO``,
every other setting SB3's default (recorded as ``dqn_defaults`` / ``ppo_defaults``), on
``gym.make(id, reward="horizon")`` (the suite's reward for discounted learners,
`brl_mujoco.envs.gym_adapter`). SB3 decides at every control step (our learners' decision period
may be longer: CartPoleBalance's learners hold each action for 3 steps).

Target and budget per (task, variant), from our learners' rows of that results file: the target
success is the highest ``best_success_rate_median`` over our learners (ties: the lower
``best_mean_test_cost_median``, then the first row), that learner is ``reference_learner``; our
interaction is its ``interaction_seconds_median`` (total simulated interaction seconds of a run,
median over seeds), or, in a file whose rows lack it, the bound episodes x horizon x control period
(``our_interaction_source`` says which). SB3's budget is ``--factor`` (default 100) x that, in
env steps (seconds / control period).

Every ``budget / --evals`` steps (default 20 evaluations) the greedy SB3 policy
(``predict(obs, deterministic=True)``, one batched call per step) runs on the task's fixed
evaluation starts and on the run's validation starts (`brl_mujoco.experiment.ValidatedEvaluator`,
drawn as `brl_mujoco.experiment.Experiment` draws them for the same seed and count), so its test
cost and success are our learners'. Per run: ``seconds_to_target`` (interaction seconds at the
first evaluation whose fixed-start success reaches the target), ``seconds_to_solve`` and
``episodes_to_solve`` (the first evaluation reaching X+ from every fixed start; episodes: SB3's
finished training episodes), the best policy (lowest validation cost, `best_episode`) with its
fixed-start test cost and success, the final evaluation's, and the run's wall seconds. Rows per
(task, variant, algorithm) aggregate them over seeds as `brl_mujoco.sweep_report.aggregate` does
(median [IQR], unreached as +inf, null in JSON). Runs go to a spawn process pool (``--workers``;
0: in this process), one torch thread each; a progress line per run on stderr.

Needs the ``sb3`` extra (``pip install -e ".[sb3]"``). The result goes to
``benchmarks/results/sb3_rows-<sweep stem>.json`` (``--out``: elsewhere) with its provenance
(`brl_mujoco.results.write_result`), and to stdout.

    python benchmarks/sb3_rows.py [--results PATH] [--sweep PATH] [--factor 100] [--evals 20] [--algorithms DQN PPO] [--workers 2] [--out PATH]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from brl_mujoco.parallel import JobResult, run_in_processes
from brl_mujoco.results import results_dir, write_result
from brl_mujoco.summary import finite_or_none, quartiles

TITLE = "Stable-Baselines3 DQN and PPO (default settings) on the sweep's tasks and seeds"
#: The algorithms, by the name `--algorithms` takes, with their learner label in the rows.
ALGORITHMS: dict[str, str] = {"DQN": "SB3 DQN", "PPO": "SB3 PPO"}
#: The keys of every row, in order: the sweep's rows' (`brl_mujoco.sweep_report.aggregate`), then SB3's own.
QUARTILE_METRICS = ("episodes_to_solve", "seconds_to_solve", "best_mean_test_cost", "best_success_rate",
                    "wall_seconds", "interaction_seconds")  # fmt: skip
ROW_KEYS: tuple[str, ...] = (
    "task", "variant", "learner", "seeds", "ok", "failed", "solved",
    *(f"{m}_{q}" for m in QUARTILE_METRICS for q in ("median", "q25", "q75")),
    "target_success_rate", "reference_learner", "our_interaction_seconds", "our_interaction_source",
    "budget_seconds", "seconds_to_target_median", "seconds_to_target_q25", "seconds_to_target_q75",
    "reached_target", "final_success_rate_median",
)  # fmt: skip
#: The evaluation curve of a run: one list per key, one entry per evaluation.
CURVE_KEYS = ("steps", "interaction_seconds", "episodes", "mean_test_cost", "success_rate", "failure_rate",
              "validation_cost", "validation_success_rate", "wall_seconds")  # fmt: skip
MEASURED, BOUND = "interaction_seconds_median", "budget bound"  # the two our_interaction_source values


def check_algorithms(algorithms: Sequence[str]) -> list[str]:
    """`algorithms` as a list if each is one of `ALGORITHMS`' names, else a clear error."""
    unknown = [a for a in algorithms if a not in ALGORITHMS]
    if unknown or not algorithms:
        raise ValueError(f"unknown algorithm(s) {unknown or list(algorithms)}; allowed: {list(ALGORITHMS)}")
    return list(algorithms)


def check_factor(factor: Any) -> float:
    """`factor` if it is a finite number > 0, else a clear error."""
    if isinstance(factor, bool) or not isinstance(factor, int | float) or not math.isfinite(factor) or factor <= 0:
        raise ValueError(f"factor must be a finite number > 0 (SB3's budget over our interaction), got {factor!r}")
    return float(factor)


def check_reproduce_record(record: Any, name: str) -> Mapping[str, Any]:
    """`record` if it is a `brl reproduce` results record (benchmark "reproduce", ``sweep``, ``rows``), else a clear error."""
    if not isinstance(record, Mapping) or record.get("benchmark") != "reproduce":
        got = record.get("benchmark") if isinstance(record, Mapping) else type(record).__name__
        raise ValueError(f"{name}: not a `brl reproduce` results file (benchmark {got!r}; allowed: 'reproduce', "
                         "e.g. benchmarks/results/reproduce-quick.json)")  # fmt: skip
    if not isinstance(record.get("sweep"), str) or not isinstance(record.get("rows"), list) or not record["rows"]:
        raise ValueError(f"{name}: a reproduce results file needs 'sweep' (the sweep file's name) and a non-empty "
                         "'rows' list (the table)")  # fmt: skip
    return record


def read_reproduce(path: str | Path) -> Mapping[str, Any]:
    """The `brl reproduce` results record at `path`, checked (`check_reproduce_record`)."""
    path = Path(path)
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a readable results file ({e})") from None
    return check_reproduce_record(record, str(path))


def plan(record: Mapping[str, Any], sweep: Any, factor: float) -> list[dict[str, Any]]:
    """Target, budget and seeds of every (task, variant) of `record`'s rows, in the rows' order.

    Args:
        record: a `brl reproduce` results record (its ``rows``).
        sweep: its `brl_mujoco.sweep.Sweep` (the cells give each seed's episode budget and
            validation-start count).
        factor: SB3's budget over our interaction seconds (> 0).

    Returns:
        One dict per (task, variant): task, variant, env_id, target_success_rate (None where no
        learner has a success figure), reference_learner, our_interaction_seconds,
        our_interaction_source, control_period, budget_seconds, budget_steps and seeds (a list of
        ``{"seed", "validation_starts"}``).

    Raises:
        ValueError: a row has no cells in `sweep`, or the budget rounds to no step.
    """
    from brl_mujoco.envs.registry import env_id, get_spec

    factor = check_factor(factor)
    record = check_reproduce_record(record, "results record")
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for row in record["rows"]:
        groups.setdefault((row["task"], row["variant"]), []).append(row)
    out = []
    for (task, variant), rows in groups.items():
        scored = [r for r in rows if isinstance(r.get("best_success_rate_median"), int | float)]

        def rank(r: Mapping[str, Any]) -> tuple[float, float]:
            cost = r.get("best_mean_test_cost_median")
            return -r["best_success_rate_median"], cost if isinstance(cost, int | float) else math.inf

        ref = min(scored, key=rank) if scored else rows[0]  # min: the first of equals
        cells = [c for c in sweep.cells if (c.task, c.variant, c.learner) == (task, variant, ref["learner"])]
        if not cells:
            raise ValueError(f"row {task} ({variant}) {ref['learner']}: no such cells in sweep {sweep.name!r}; is it "
                             f"the sweep the results file was made with ({record['sweep']!r})?")  # fmt: skip
        spec = get_spec(task)
        measured = ref.get(MEASURED)
        if isinstance(measured, int | float) and measured > 0:
            seconds, source = float(measured), MEASURED
        else:  # an older file: the most a run of the episode budget can interact
            episodes = float(np.median([c.config.episodes for c in cells]))
            seconds, source = episodes * spec.horizon * spec.control_period, BOUND
        steps = round(factor * seconds / spec.control_period)
        if steps < 1:
            raise ValueError(f"{task} ({variant}): factor {factor:g} x {seconds:g} s is under one control step "
                             f"({spec.control_period:g} s); raise --factor")  # fmt: skip
        out.append({
            "task": task, "variant": variant, "env_id": env_id(task + ("Stochastic" if variant == "stochastic" else "")),
            "target_success_rate": ref["best_success_rate_median"] if scored else None,
            "reference_learner": ref["learner"] if scored else None, "our_interaction_seconds": seconds,
            "our_interaction_source": source, "control_period": spec.control_period,
            "budget_seconds": steps * spec.control_period, "budget_steps": steps,
            "seeds": [{"seed": c.seed, "validation_starts": c.config.validation_starts}
                      for c in sorted(cells, key=lambda c: c.seed)],
        })  # fmt: skip
    return out


def evaluation_steps(budget_steps: int, evals: int) -> list[int]:
    """The env-step counts at which a run is evaluated: every ``budget / evals`` steps, the last at the budget."""
    if isinstance(evals, bool) or not isinstance(evals, int) or evals < 1:
        raise ValueError(f"evals must be an integer >= 1, got {evals!r}")
    return sorted({max(1, round(budget_steps * k / evals)) for k in range(1, evals + 1)})


def reduce_run(curve: Mapping[str, Sequence[Any]], target: float | None) -> dict[str, Any]:
    """A run's figures from its evaluation curve (`CURVE_KEYS`, one entry per evaluation).

    ``seconds_to_target``: interaction seconds at the first evaluation whose fixed-start success
    is >= `target` (None if never, or no target); ``seconds_to_solve`` / ``episodes_to_solve``:
    at the first with success 1 (X+ from every fixed start); ``best_*``: the evaluation
    `brl_mujoco.experiment.best_episode` picks (lowest validation cost, the earlier on a tie);
    ``final_*``: the last evaluation's; ``interaction_seconds``: the run's total.
    """
    from brl_mujoco.experiment import best_episode

    n = len(curve["steps"])
    if n == 0:
        raise ValueError("reduce_run: the curve has no evaluation")
    rows = [{k: curve[k][i] for k in CURVE_KEYS} for i in range(n)]
    reached = next((r for r in rows if target is not None and r["success_rate"] >= target), None)
    solved = next((r for r in rows if r["success_rate"] == 1.0), None)
    best = best_episode(rows)
    last = rows[-1]
    return {
        "seconds_to_target": reached["interaction_seconds"] if reached else None,
        "seconds_to_solve": solved["interaction_seconds"] if solved else None,
        "episodes_to_solve": solved["episodes"] if solved else None,
        "best_steps": best["steps"] if best else None,
        "best_mean_test_cost": finite_or_none(best["mean_test_cost"]) if best else None,
        "best_success_rate": finite_or_none(best["success_rate"]) if best else None,
        "final_mean_test_cost": finite_or_none(last["mean_test_cost"]),
        "final_success_rate": finite_or_none(last["success_rate"]),
        "interaction_seconds": last["interaction_seconds"],
    }


def aggregate_row(cell: Mapping[str, Any], learner: str, runs: Sequence[Mapping[str, Any] | None]) -> dict[str, Any]:
    """One table row (`ROW_KEYS`) of a (task, variant, algorithm) over its seeds.

    Args:
        cell: the (task, variant)'s `plan` entry.
        learner: the row's label (`ALGORITHMS`' values).
        runs: per seed, the run's `reduce_run` figures with its ``wall_seconds``, or None where it failed.
    """
    ok = [r for r in runs if r is not None]
    row: dict[str, Any] = {"task": cell["task"], "variant": cell["variant"], "learner": learner,
                           "seeds": len(runs), "ok": len(ok), "failed": len(runs) - len(ok),
                           "solved": sum(r["episodes_to_solve"] is not None for r in ok)}  # fmt: skip
    for key in (*QUARTILE_METRICS, "seconds_to_target"):
        vals = [r.get(key) for r in ok]
        if key not in ("episodes_to_solve", "seconds_to_solve", "seconds_to_target"):  # None: not measured here
            vals = [math.nan if v is None else v for v in vals]
        q = quartiles(vals)
        row.update({f"{key}_median": finite_or_none(q.median), f"{key}_q25": finite_or_none(q.q25),
                    f"{key}_q75": finite_or_none(q.q75)})  # fmt: skip
    row.update({k: cell[k] for k in ("target_success_rate", "reference_learner", "our_interaction_seconds",
                                     "our_interaction_source", "budget_seconds")})  # fmt: skip
    row["reached_target"] = sum(r["seconds_to_target"] is not None for r in ok)
    final = quartiles([math.nan if r["final_success_rate"] is None else r["final_success_rate"] for r in ok])
    row["final_success_rate_median"] = finite_or_none(final.median)
    return {k: row[k] for k in ROW_KEYS}


def _evaluation_callback(at: Sequence[int], evaluate: Callable[[Any], dict[str, Any]]) -> Any:
    """An SB3 callback that calls ``evaluate(model)`` once the env steps reach each of `at`, then stops training."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Evaluations(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.episodes = 0  # finished training episodes (terminated or truncated)
            self.rows: list[dict[str, Any]] = []

        def _on_step(self) -> bool:
            self.episodes += int(np.sum(self.locals["dones"]))
            if self.num_timesteps < at[len(self.rows)]:
                return True
            self.rows.append({"steps": self.num_timesteps, "episodes": self.episodes, **evaluate(self.model)})
            return len(self.rows) < len(at)  # False after the last: PPO would finish its rollout otherwise

    return Evaluations()


def run_one(algorithm: str, env_id: str, seed: int, validation_starts: int, at: Sequence[int]) -> dict[str, Any]:
    """Train one SB3 algorithm with its defaults on `env_id` (``reward="horizon"``), evaluating at each of `at` steps.

    Returns:
        ``{"algorithm", "env_id", "seed", "curve" (`CURVE_KEYS` -> list), "wall_seconds"}``.
    """
    import gymnasium as gym
    import stable_baselines3
    import torch

    import brl_mujoco  # noqa: F401  (registers the ids in a spawned worker)
    from brl_mujoco.envs.registry import get_spec
    from brl_mujoco.envs.spec import fresh_evaluation_starts
    from brl_mujoco.evaluate import Evaluator
    from brl_mujoco.experiment import ValidatedEvaluator, validation_seed

    check_algorithms([algorithm])
    spec = get_spec(env_id)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as a sweep's workers; restored for a caller in this process (--workers 0)
    start = time.perf_counter()
    try:
        if validation_starts:
            states = fresh_evaluation_starts(spec, validation_starts, validation_seed(seed, spec.evaluation.seed))
            evaluator: Any = ValidatedEvaluator(env_id, states, seed=seed)
        else:
            evaluator = Evaluator(env_id, seed=seed)

        def evaluate(model: Any) -> dict[str, Any]:
            fixed = evaluator(lambda obs: model.predict(np.asarray(obs, dtype=np.float32), deterministic=True)[0])
            validation = getattr(evaluator, "last_validation", None)
            return {"mean_test_cost": fixed.mean_test_cost, "success_rate": fixed.success_rate,
                    "failure_rate": fixed.failure_rate,
                    "validation_cost": validation.mean_test_cost if validation else math.nan,
                    "validation_success_rate": validation.success_rate if validation else math.nan,
                    "wall_seconds": time.perf_counter() - start}  # fmt: skip

        callback = _evaluation_callback(list(at), evaluate)
        cls = getattr(stable_baselines3, algorithm)
        env = gym.make(env_id, reward="horizon")
        try:
            cls("MlpPolicy", env, seed=seed, device="cpu").learn(at[-1], callback=callback)
        finally:
            env.close()
            evaluator.close()
    finally:
        torch.set_num_threads(threads)
    rows = callback.rows
    for r in rows:
        r["interaction_seconds"] = r["steps"] * spec.control_period
    curve = {k: [r[k] for r in rows] for k in CURVE_KEYS}
    return {"algorithm": algorithm, "env_id": env_id, "seed": seed, "curve": curve,
            "wall_seconds": round(time.perf_counter() - start, 2)}  # fmt: skip


def defaults() -> dict[str, Any]:
    """SB3's version and the defaults of DQN and PPO that these runs rely on (their constructors' signatures)."""
    import inspect

    import stable_baselines3
    from stable_baselines3 import DQN, PPO

    keys = {DQN: ("gamma", "learning_rate", "learning_starts", "train_freq", "gradient_steps", "target_update_interval",
                  "batch_size", "exploration_fraction", "exploration_initial_eps", "exploration_final_eps",
                  "buffer_size"),
            PPO: ("gamma", "learning_rate", "n_steps", "batch_size", "n_epochs", "gae_lambda", "clip_range",
                  "ent_coef", "vf_coef", "max_grad_norm")}  # fmt: skip
    out: dict[str, Any] = {"stable_baselines3": stable_baselines3.__version__}
    for cls, names in keys.items():
        params = inspect.signature(cls.__init__).parameters
        out[f"{cls.__name__.lower()}_defaults"] = {k: params[k].default for k in names}
    return out


def _run_jobs(jobs: list[tuple[Any, ...]], workers: int,
              progress: Callable[[JobResult[Any]], None]) -> list[JobResult[Any]]:  # fmt: skip
    if workers == 0:  # in this process, one after the other
        results = []
        for i, job in enumerate(jobs):
            try:
                r: JobResult[Any] = JobResult(i, value=run_one(*job))
            except Exception as e:  # noqa: BLE001  (a failed run is counted, as in the pool)
                r = JobResult(i, error=e)
            progress(r)
            results.append(r)
        return results
    return run_in_processes(run_one, jobs, workers, progress, unpack=True, threads=1)


def benchmark(results: str | Path, *, sweep_path: str | Path | None = None, factor: float = 100.0, evals: int = 20,
              algorithms: Sequence[str] = tuple(ALGORITHMS), workers: int = 2) -> dict[str, Any]:  # fmt: skip
    """Every SB3 run of `results`' table and the rows over them: the results file's figures (module docstring).

    Args:
        results: a `brl reproduce` results file.
        sweep_path: its sweep file (default ``benchmarks/sweeps/<record["sweep"]>``).
        factor: SB3's budget over our interaction seconds (> 0).
        evals: greedy evaluations per run (>= 1).
        algorithms: names of `ALGORITHMS`.
        workers: processes (0: this one).

    Raises:
        ValueError: bad input (the message names it and what is allowed).
    """
    from brl_mujoco.sweep import load_sweep, sweeps_dir

    algorithms, factor = check_algorithms(algorithms), check_factor(factor)
    evaluation_steps(1, evals)  # validates evals
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an integer >= 0 (0: in this process), got {workers!r}")
    results = Path(results)
    record = read_reproduce(results)
    sweep_path = Path(sweep_path) if sweep_path is not None else sweeps_dir() / record["sweep"]
    sweep = load_sweep(sweep_path)
    same_sweep = record.get("sweep_sha256") == hashlib.sha256(sweep.source.encode()).hexdigest()
    if not same_sweep:
        print(f"warning: {sweep_path} differs from the sweep {results.name} was made with (sha256); its seeds and "
              "budgets are used", file=sys.stderr, flush=True)  # fmt: skip
    cells = plan(record, sweep, factor)
    jobs, keys = [], []
    for cell in cells:
        at = evaluation_steps(cell["budget_steps"], evals)
        for s in cell["seeds"]:
            for algorithm in algorithms:
                jobs.append((algorithm, cell["env_id"], s["seed"], s["validation_starts"], at))
                keys.append((cell["task"], cell["variant"], algorithm, s["seed"]))
    start = time.perf_counter()

    def progress(r: JobResult[Any]) -> None:  # on stderr as each run ends
        done[0] += 1
        task, variant, algorithm, seed = keys[r.index]
        if r.error is not None:
            print(f"{algorithm} {task} ({variant}) seed {seed} failed: {type(r.error).__name__}: {r.error}",
                  file=sys.stderr, flush=True)  # fmt: skip
        else:
            c = r.value["curve"]
            print(f"{algorithm} {task} ({variant}) seed {seed}: {c['steps'][-1]} steps, final success "
                  f"{c['success_rate'][-1]:.2f}, best {max(c['success_rate']):.2f} ({r.value['wall_seconds']:.0f} s; "
                  f"{done[0]}/{len(jobs)} runs, {time.perf_counter() - start:.0f} s in)", file=sys.stderr,
                  flush=True)  # fmt: skip

    done = [0]  # runs ended so far
    outcomes = _run_jobs(jobs, workers, progress)
    rows, runs = [], []
    for cell in cells:
        target = cell["target_success_rate"]
        for algorithm in algorithms:
            reduced: list[dict[str, Any] | None] = []
            for s in cell["seeds"]:
                r = outcomes[keys.index((cell["task"], cell["variant"], algorithm, s["seed"]))]
                base = {"task": cell["task"], "variant": cell["variant"], "algorithm": algorithm, "seed": s["seed"]}
                if r.error is not None:
                    runs.append({**base, "error": f"{type(r.error).__name__}: {r.error}"})
                    reduced.append(None)
                    continue
                figures = {**reduce_run(r.value["curve"], target), "wall_seconds": r.value["wall_seconds"]}
                runs.append({**base, **figures, "curve": r.value["curve"]})
                reduced.append(figures)
            rows.append(aggregate_row(cell, ALGORITHMS[algorithm], reduced))
    return {
        "title": TITLE, "source": results.name, "source_git_commit": record.get("git_commit"),
        "sweep": record["sweep"], "sweep_matches_source": same_sweep, "factor": factor, "evals": evals,
        "env": 'gym.make(id, reward="horizon"); SB3 decides at every control step',
        "policy": {"algorithms": [ALGORITHMS[a] for a in algorithms], "policy": "MlpPolicy", "device": "cpu",
                   "evaluation": "predict(obs, deterministic=True) on the fixed and validation starts"},
        **defaults(), "wall_s": round(time.perf_counter() - start, 1),
        "targets": [{k: v for k, v in c.items() if k != "seeds"} | {"seeds": [s["seed"] for s in c["seeds"]]}
                    for c in cells],
        "rows": rows, "runs": runs,
    }  # fmt: skip


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default=str(results_dir() / "reproduce-quick.json"),
                        help="the `brl reproduce` results file (default: benchmarks/results/reproduce-quick.json)")  # fmt: skip
    parser.add_argument("--sweep", default=None, help="its sweep file (default: benchmarks/sweeps/<its sweep>)")
    parser.add_argument("--factor", type=float, default=100.0, help="SB3's budget over our interaction seconds")
    parser.add_argument("--evals", type=int, default=20, help="greedy evaluations per run, evenly spaced")
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), help=f"of {list(ALGORITHMS)}")
    parser.add_argument("--workers", type=int, default=2, help="processes for the runs (0: this one)")
    parser.add_argument("--out", default=None, help="write the results file here instead of "
                        "benchmarks/results/sb3_rows-<sweep stem>.json")  # fmt: skip
    args = parser.parse_args(argv)
    try:
        figures = benchmark(args.results, sweep_path=args.sweep, factor=args.factor, evals=args.evals,
                            algorithms=args.algorithms, workers=args.workers)  # fmt: skip
    except ValueError as e:
        parser.error(str(e))
    out = args.out if args.out is not None else results_dir() / f"sb3_rows-{Path(figures['sweep']).stem}.json"
    command = None if argv is None else ["python", "benchmarks/sb3_rows.py", *argv]  # None: this process's own
    print(write_result("sb3_rows", figures, command=command, out=out).read_text(encoding="utf-8"), end="")


if __name__ == "__main__":
    main()
