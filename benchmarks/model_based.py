"""Learning benchmark (issue 5): model learning and planning FQI vs the same learner without the model.

For each task (``brl/MountainCar-v0``, ``brl/PendulumSwingup-v0``, ``brl/CartPoleSwingup-v0``) and
seed, two growing-batch `Experiment` runs with the same learner config: ``model-based`` (the
task's entry in `CONFIGS`, a `brl_mujoco.experiment.LEARNERS` name) and ``model-free`` (the same
config with ``model={}``). The greedy policy is evaluated on the task's fixed start states after
every episode; a run stops once it is solved (X+ from every start) or at the episode budget.

Per run: episodes and simulated interaction seconds (real transitions only) until the first
evaluation reaching X+ from >= 95% of the starts (``episodes_95``) and from all of them
(``episodes_solved``), the best success rate and mean test cost, the wall-clock time, and the
success-rate curve. Over seeds: medians and IQRs (an unreached figure counts as never: a median it
decides is ``null``).

Targets (printed with pass/fail): model-based needs fewer real episodes (median, to 95%) than
model-free on every task; cart-pole swing-up solved with at most 64 s of simulated interaction
(PILCO's budget: 1 random + 15 trials of 4 s).

    python benchmarks/model_based.py --quick           # 5 seeds, small budgets, 2 processes
    python benchmarks/model_based.py --seeds 10 --episodes 20 --jobs 2 --out result.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

import numpy as np

TASKS = ("brl/MountainCar-v0", "brl/PendulumSwingup-v0", "brl/CartPoleSwingup-v0")
CONFIGS = {"brl/MountainCar-v0": "model-based", "brl/PendulumSwingup-v0": "model-based-pendulum",
           "brl/CartPoleSwingup-v0": "model-based-cartpole"}  # fmt: skip
PILCO_SECONDS = 64.0


def run(task: str, variant: str, seed: int, episodes: int) -> dict[str, Any]:
    """One growing-batch run of `variant` (``model-based`` or ``model-free``) on `task`."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from brl_mujoco.experiment import LEARNERS, Experiment, ExperimentConfig

    learner = LEARNERS[CONFIGS[task]]
    if variant == "model-free":
        learner = dataclasses.replace(learner, model={})
    exp = Experiment(ExperimentConfig(task, learner, episodes=episodes, seed=seed))
    out: dict[str, Any] = {"task": task, "variant": variant, "seed": seed, "episodes_95": None, "seconds_95": None,
                           "episodes_solved": None, "seconds_solved": None, "curve": []}  # fmt: skip
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            while exp.episode < episodes:
                m = exp.run_episode(evaluate=True)
                out["curve"].append(round(m.success_rate, 3))
                if m.success_rate >= 0.95 and out["episodes_95"] is None:
                    out["episodes_95"], out["seconds_95"] = m.episode, m.interaction_seconds
                if exp.solved_at is not None:
                    out["episodes_solved"], out["seconds_solved"] = m.episode, m.interaction_seconds
                    break
        finally:
            exp.close()
    best = exp.best
    out.update(best_success_rate=best.success_rate, best_mean_test_cost=best.mean_test_cost,
               episodes_run=exp.episode, wall_seconds=round(time.perf_counter() - start, 1))  # fmt: skip
    return out


def _quantiles(values: list[float | None]) -> dict[str, float | None]:
    """Median and IQR, an unreached figure (None) counting as never (infinite)."""
    x = np.array([np.inf if v is None else v for v in values], dtype=float)
    q = np.percentile(x, [25, 50, 75], method="lower") if len(x) else [np.inf] * 3
    return {k: (None if not np.isfinite(v) else float(v)) for k, v in zip(("q25", "median", "q75"), q)}


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    table: dict[str, Any] = {}
    for task in TASKS:
        row = {}
        for variant in ("model-based", "model-free"):
            rs = [r for r in runs if r["task"] == task and r["variant"] == variant]
            if not rs:
                continue
            row[variant] = {
                "seeds": len(rs),
                "episodes_95": _quantiles([r["episodes_95"] for r in rs]),
                "seconds_95": _quantiles([r["seconds_95"] for r in rs]),
                "episodes_solved": _quantiles([r["episodes_solved"] for r in rs]),
                "seconds_solved": _quantiles([r["seconds_solved"] for r in rs]),
                "best_success_rate": _quantiles([r["best_success_rate"] for r in rs]),
                "wall_seconds": _quantiles([r["wall_seconds"] for r in rs]),
            }
        if len(row) == 2:
            inf = float("inf")
            mb, mf = row["model-based"]["episodes_95"]["median"], row["model-free"]["episodes_95"]["median"]
            row["target_fewer_episodes"] = (mb if mb is not None else inf) < (mf if mf is not None else inf)
        table[task] = row
    cart = table.get("brl/CartPoleSwingup-v0", {}).get("model-based")
    if cart is not None:
        s = cart["seconds_solved"]["median"]
        table["target_cartpole_pilco_budget"] = {"median_seconds_solved": s, "budget": PILCO_SECONDS,
                                                 "pass": s is not None and s <= PILCO_SECONDS}  # fmt: skip
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 seeds, budgets of 6/10/10 episodes")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=None, help="episode budget per run (all tasks)")
    parser.add_argument("--tasks", nargs="*", default=list(TASKS))
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default=None, help="also write the JSON here")
    args = parser.parse_args()
    budgets = {"brl/MountainCar-v0": 6, "brl/PendulumSwingup-v0": 10, "brl/CartPoleSwingup-v0": 10}
    if not args.quick:
        budgets = {t: 20 for t in TASKS}
    if args.episodes is not None:
        budgets = {t: args.episodes for t in TASKS}
    jobs = [(t, v, s, budgets[t]) for t in args.tasks for s in range(args.seeds) for v in ("model-based", "model-free")]
    start = time.perf_counter()
    runs = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for f in as_completed([pool.submit(run, *j) for j in jobs]):
            runs.append(f.result())
    runs.sort(key=lambda r: (r["task"], r["variant"], r["seed"]))
    result = {"benchmark": "model_based", "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
              "budgets": budgets, "summary": summarise(runs), "runs": runs,
              "wall_seconds": round(time.perf_counter() - start, 1)}  # fmt: skip
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
