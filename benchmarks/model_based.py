"""Learning benchmark (issue 5): model learning and planning FQI vs the same learner without the model.

For each task (``brl/MountainCar-v0``, ``brl/PendulumSwingup-v0``, ``brl/CartPoleSwingup-v0``) and
seed, two growing-batch `Experiment` runs with the same learner file: ``model-based`` (the task's
learner in `LEARNER`: ``model-based-gp``, or on the cart-pole swing-up ``model-based-ensemble``,
whose policies also plan at decision time) and ``model-free`` (the same learner with its
``[model]`` section removed). The greedy policy is evaluated on the task's fixed start states
after every episode (``--eval-every K``: after every K-th and the last, so the episode counts
below are known to within K); a run stops once it is solved (X+ from every start) or at the
episode budget.

Per run: episodes and simulated interaction seconds (real transitions only) until the first
evaluation reaching X+ from >= 95% of the starts (``episodes_95``) and from all of them
(``episodes_solved``), the best success rate and mean test cost, the episodes and seconds run, the
wall-clock time, and the success-rate curve (``[episode, success rate]`` per evaluation). Over
seeds: medians and IQRs (`brl_mujoco.summary`: an unreached figure counts as never, a median it
decides is ``null``).

Targets (judged in the JSON): model-based needs fewer real episodes (median, to 95%) than
model-free on every task; cart-pole swing-up solved with at most 64 s of simulated interaction
(PILCO's budget: 1 random + 15 trials of 4 s). The swing-up's model-based learner plans at
decision time (its ``[model.lookahead]``), so each of its evaluations runs a search per start and
decision and takes nearly all of a run's time (``--eval-every`` shortens a run); the model-free
one is its FQI alone, acting greedily on the fitted Q. Each evaluation prints a progress line to
stderr, and each finished run its record as one JSON line.

The result goes to ``benchmarks/results/model_based.json`` (``--ceiling``:
``model_based_ceiling.json``; ``--out``: elsewhere) with its provenance
(`brl_mujoco.results.write_result`), and to stdout.

    python benchmarks/model_based.py --quick           # 5 seeds, small budgets, 2 processes
    python benchmarks/model_based.py --seeds 10 --episodes 20 --jobs 2

``--ceiling`` asks instead what FQI could learn on the cart-pole swing-up from a perfect model:
each learner in `CEILING_LEARNERS` fits on a large batch from the true simulator (random held
actions from broad starts, half of them near upright, far more data than any model-based run
plans), and its greedy policy is evaluated every 10 iterations from the task's start states
and from upright starts; the peer is a bang-bang LQR controller with the same actions and
decision period, from the same upright starts.

    python benchmarks/model_based.py --ceiling
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from typing import Any

import numpy as np

from brl_mujoco.parallel import run_in_processes
from brl_mujoco.results import write_result
from brl_mujoco.summary import quartiles

TITLE = "Model learning and planning FQI against the same learner without its model: real episodes to solve"
CEILING_TITLE = "FQI on a large true-simulator batch of the cart-pole swing-up, against a bang-bang LQR controller"
TASKS = ("brl/MountainCar-v0", "brl/PendulumSwingup-v0", "brl/CartPoleSwingup-v0")
#: The model-based learner file of each task; its model-free counterpart is the same file without ``[model]``.
LEARNER = {"brl/MountainCar-v0": "model-based-gp", "brl/PendulumSwingup-v0": "model-based-gp",
           "brl/CartPoleSwingup-v0": "model-based-ensemble"}  # fmt: skip
PILCO_SECONDS = 64.0


def run(task: str, variant: str, seed: int, episodes: int, eval_every: int = 1) -> dict[str, Any]:
    """One growing-batch run of `variant` (``model-based`` or ``model-free``) on `task`, evaluated after
    every `eval_every`-th episode and the last."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from brl_mujoco.config import ExperimentConfig, load_learner
    from brl_mujoco.experiment import EpisodeMetrics, Experiment

    learner = load_learner(LEARNER[task])
    if variant == "model-free":
        learner = learner.replace(model=None)
    config = ExperimentConfig(task, learner, episodes=episodes, seed=seed, eval_every=eval_every, stop_when_solved=True)
    exp = Experiment(config)
    out: dict[str, Any] = {"task": task, "variant": variant, "learner": LEARNER[task], "seed": seed,
                           "gamma": config.gamma, "action_repeat": config.action_repeat,
                           "episodes_95": None, "seconds_95": None, "episodes_solved": None, "seconds_solved": None,
                           "curve": []}  # fmt: skip
    start = time.perf_counter()

    def record(m: EpisodeMetrics) -> None:
        if np.isnan(m.success_rate):  # not an evaluated episode
            return
        out["curve"].append([m.episode, round(m.success_rate, 3)])
        print(f"{task} {variant} seed {seed}: episode {m.episode}, {m.interaction_seconds:.1f} s, success "
              f"{m.success_rate:.2f}, {time.perf_counter() - start:.0f} s wall", file=sys.stderr, flush=True)
        if m.success_rate >= 0.95 and out["episodes_95"] is None:
            out["episodes_95"], out["seconds_95"] = m.episode, m.interaction_seconds
        if m.success_rate == 1.0 and out["episodes_solved"] is None:  # the run stops here (stop_when_solved)
            out["episodes_solved"], out["seconds_solved"] = m.episode, m.interaction_seconds

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            exp.run(on_episode=record)
        finally:
            exp.close()
    best = exp.best
    out.update(best_success_rate=best.success_rate, best_mean_test_cost=best.mean_test_cost,
               episodes_run=exp.episode, seconds_run=exp.metrics[-1].interaction_seconds if exp.metrics else 0.0,
               wall_seconds=round(time.perf_counter() - start, 1))  # fmt: skip
    print(json.dumps(out), file=sys.stderr, flush=True)  # the run's record survives an interrupted benchmark
    return out


CEILING_LEARNERS = ("trees", "nfq-qbatch")  # learner files


def _upright_starts(n: int, rng: np.random.Generator) -> np.ndarray:
    """Cart-pole states (angle, angular velocity, position, velocity) near upright at rest."""
    return np.column_stack([rng.uniform(-0.1, 0.1, n), np.zeros(n), rng.uniform(-0.2, 0.2, n), np.zeros(n)])


def lqr_bang_bang(deadband: float = 3.0) -> Any:
    """A policy pushing -10/0/+10 N by the sign of the LQR force of the linearised cart-pole.

    Sutton-Barto dynamics about upright (cart 1.0 kg, pole 0.1 kg, half-length 0.5 m), LQR with
    Q = diag(10, 1, 1, 1) on (angle, angular velocity, position, velocity) and R = 0.1; a force
    within `deadband` newtons of zero becomes "none".
    """
    from scipy.linalg import solve_continuous_are

    g, mass_cart, mass_pole, half = 9.81, 1.0, 0.1, 0.5
    total = mass_cart + mass_pole
    den = half * (4 / 3 - mass_pole / total)
    a, b = np.zeros((4, 4)), np.zeros((4, 1))
    a[0, 1] = a[2, 3] = 1.0
    a[1, 0], b[1, 0] = g / den, -1 / (total * den)
    a[3, 0], b[3, 0] = -mass_pole * half * g / (den * total), 1 / total + mass_pole * half / (total**2 * den)
    r = np.array([[0.1]])
    gain = np.linalg.solve(r, b.T @ solve_continuous_are(a, b, np.diag([10.0, 1, 1, 1]), r))[0]

    def policy(obs: np.ndarray) -> np.ndarray:
        force = -np.asarray(obs) @ gain
        return np.where(force > deadband, 2, np.where(force < -deadband, 0, 1))

    return policy


def ceiling(name: str, n_episodes: int = 1000, length: int = 100, iterations: int = 60,
            seed: int = 0) -> dict[str, Any]:  # fmt: skip
    """FQI with the learner file `name` on a true-simulator batch of the cart-pole swing-up."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import gymnasium as gym
    import torch

    from brl_mujoco.agents import GreedyPolicy
    from brl_mujoco.config import ExperimentConfig, load_learner
    from brl_mujoco.data import collect_episodes
    from brl_mujoco.evaluate import Evaluator
    from brl_mujoco.experiment import Experiment

    torch.set_num_threads(1)
    start = time.perf_counter()
    task = "brl/CartPoleSwingup-v0"
    config = ExperimentConfig(task, load_learner(name), episodes=1, seed=seed)
    k = config.action_repeat
    rng = np.random.default_rng(seed)
    starts = np.column_stack([rng.uniform(-np.pi, np.pi, n_episodes), rng.uniform(-8, 8, n_episodes),
                              rng.uniform(-2, 2, n_episodes), rng.uniform(-2, 2, n_episodes)])  # fmt: skip
    near = rng.random(n_episodes) < 0.5
    starts[near] = np.column_stack([rng.uniform(-0.4, 0.4, near.sum()), rng.uniform(-2, 2, near.sum()),
                                    starts[near, 2], rng.uniform(-1, 1, near.sum())])  # fmt: skip
    env = gym.make(task, max_episode_steps=length)
    try:
        batch = collect_episodes(env, lambda obs, r: r.integers(0, 3, len(obs)), n_episodes, seed=seed,
                                 initial_states=starts, action_repeat=k)  # fmt: skip
    finally:
        env.close()
    exp = Experiment(config)  # its FQI and evaluator
    upright = Evaluator(task, start_states=_upright_starts(50, np.random.default_rng(seed + 1)), action_repeat=k)
    out: dict[str, Any] = {"learner": name, "action_repeat": k, "gamma": config.gamma, "transitions": len(batch),
                           "curve": []}  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            decisions = batch.decisions(k, config.gamma)
            for done in range(10, iterations + 1, 10):
                exp.fqi.update(decisions, n_iterations=10)
                policy = GreedyPolicy(exp.fqi)
                task_starts, up = exp.evaluator(policy), upright(policy)
                out["curve"].append({"iterations": done, "success_rate": task_starts.success_rate,
                                     "mean_test_cost": round(task_starts.mean_test_cost, 1),
                                     "upright_success_rate": up.success_rate,
                                     "upright_failure_rate": up.failure_rate})  # fmt: skip
            out["lqr_upright_success_rate"] = upright(lqr_bang_bang()).success_rate
        finally:
            exp.close()
            upright.close()
    out["best_success_rate"] = max(c["success_rate"] for c in out["curve"])
    out["best_upright_success_rate"] = max(c["upright_success_rate"] for c in out["curve"])
    out["wall_seconds"] = round(time.perf_counter() - start, 1)
    return out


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
                "episodes_95": quartiles([r["episodes_95"] for r in rs]).to_json(),
                "seconds_95": quartiles([r["seconds_95"] for r in rs]).to_json(),
                "episodes_solved": quartiles([r["episodes_solved"] for r in rs]).to_json(),
                "seconds_solved": quartiles([r["seconds_solved"] for r in rs]).to_json(),
                "best_success_rate": quartiles([r["best_success_rate"] for r in rs]).to_json(),
                "wall_seconds": quartiles([r["wall_seconds"] for r in rs]).to_json(),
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
    parser.add_argument("--eval-every", type=int, default=1,
                        help="evaluate after every K-th episode and the last (default 1, the protocol's)")
    parser.add_argument("--out", default=None, help="write the results file here instead of "
                        "benchmarks/results/model_based.json (--ceiling: model_based_ceiling.json)")  # fmt: skip
    parser.add_argument("--ceiling", action="store_true",
                        help="FQI on a true-simulator swing-up batch instead (module docstring)")
    args = parser.parse_args()
    if args.ceiling:
        start = time.perf_counter()
        # One thread per run, as `ceiling` sets for torch.
        runs = [r.get() for r in run_in_processes(ceiling, CEILING_LEARNERS, args.jobs, threads=1)]
        _print("model_based_ceiling", {"title": CEILING_TITLE, "task": "brl/CartPoleSwingup-v0", "runs": runs,
                                       "wall_seconds": round(time.perf_counter() - start, 1)}, args.out)  # fmt: skip
        return
    budgets = {"brl/MountainCar-v0": 6, "brl/PendulumSwingup-v0": 10, "brl/CartPoleSwingup-v0": 10}
    if not args.quick:
        budgets = {t: 20 for t in TASKS}
    if args.episodes is not None:
        budgets = {t: args.episodes for t in TASKS}
    jobs = [(t, v, s, budgets[t], args.eval_every)
            for t in args.tasks for s in range(args.seeds) for v in ("model-based", "model-free")]
    start = time.perf_counter()
    # One thread per run: `run` asks for OMP_NUM_THREADS=1 before torch loads.
    runs = [r.get() for r in run_in_processes(run, jobs, args.jobs, unpack=True, threads=1)]
    runs.sort(key=lambda r: (r["task"], r["variant"], r["seed"]))
    from brl_mujoco.config import load_learner

    tasks = [t for t in TASKS if t in args.tasks]
    result = {"title": TITLE, "mode": "quick" if args.quick else "full", "budgets": budgets,
              "eval_every": args.eval_every, "learners": {t: LEARNER[t] for t in tasks},
              "learner_configs": {name: load_learner(name).to_dict() for name in sorted({LEARNER[t] for t in tasks})},
              "summary": summarise(runs), "runs": runs, "wall_seconds": round(time.perf_counter() - start, 1)}  # fmt: skip
    _print("model_based", result, args.out)


def _print(name: str, figures: dict[str, Any], out: str | None) -> None:
    """Write `figures` as the results file `name` (or `out`) and print it."""
    print(write_result(name, figures, out=out).read_text(encoding="utf-8"), end="")


if __name__ == "__main__":
    main()
