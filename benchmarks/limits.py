"""Each task's oracle: the best mean test cost a controller with the true model reaches, in our evaluator.

- Mountain car and pendulum swing-up (and their stochastic twins): value iteration on a fine
  grid of the closed-form CLS2 equations (`brl_mujoco.oracles.value_iteration`; the twins take
  the expectation over the command noise), then its greedy policy (one-step lookahead with the
  same model) run by `brl_mujoco.evaluate.Evaluator` on the task's evaluation starts in MuJoCo.
  The grid's own estimate (its value at the starts), the greedy policy simulated with the
  closed form (the published limits' protocol) and the evaluator's figure are written, with
  their relative differences to the published limits in docs/evaluation.md.
- RobotRotate: the same value iteration on the (heading error, angular velocity) grid, each
  grid point's transitions simulated by the task's own environment (the command layer's
  memory restarts from the measured velocity there), the policy interpolating its action values.
- Cart-pole balance and swing-up: the rollout planner (`brl_mujoco.oracles.planner`) over an
  LQR / energy-pumping base policy, with the cart-pole's equations of motion as the model.
- RobotDribble and RobotReceivePass: the rollout planner over the hand-coded controller with
  the task's MuJoCo environment as the model, deciding every ``block`` steps (the evaluator's
  ``action_repeat``), with its budget stated; on the first ``--planner-starts`` starts only
  when given (the hand-coded controller is then also measured there).

The hand-coded controllers (robot tasks) and the planners' base policies (cart-pole) are
measured in the same run on the same starts; for the planner tasks the oracle is the best of
the planner and these references there (``chosen`` says which), the planner's own figures
under ``planner``. A stochastic twin's oracle is the deterministic
task's (grid value or planner) except where the value iteration models its noise (mountain
car, pendulum), evaluated on the noisy environment with noise seeds ``0 .. n - 1``
(``--seeds``; the simulator planners' twins use the first seed only).

Tasks not asked for with ``--tasks`` keep their entries from an existing limits file, so the
parts can be run one at a time. ``--quick`` runs coarse grids and tiny planner budgets (a smoke
test; its figures are not limits).

    python benchmarks/limits.py [--tasks NAME ...] [--quick] [--seeds N] [--planner-starts N] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from brl_mujoco.baselines import CONTROLLERS, controller_for
from brl_mujoco.envs.registry import get_spec, list_tasks
from brl_mujoco.evaluate import EvaluationResult, Evaluator
from brl_mujoco.oracles import LIMITS_FILE, read_limits
from brl_mujoco.oracles.planner import CartPoleModel, LQRPolicy, RolloutPlanner, SimulatorModel, SwingUpPolicy
from brl_mujoco.oracles.value_iteration import GreedyGridPolicy, simulate_closed_form, value_iteration
from brl_mujoco.results import provenance, results_dir, write_result

TITLE = "Oracles: the best mean test cost a controller with the true model reaches on each task's evaluation starts"
#: The published limits (docs/evaluation.md) the value iteration must reproduce, and how closely.
REFERENCE_LIMITS = {"brl/MountainCar-v0": 25.97, "brl/PendulumSwingup-v0": 24.37}
REFERENCE_TOLERANCE = 0.005
#: Value iteration settings per task: grid shape, model, RK4 substeps per control period (full, quick).
GRIDS = {
    "MountainCar": {"shape": ((600, 600), (150, 150)), "model": "closed_form", "substeps": 20},
    "PendulumSwingup": {"shape": ((601, 601), (151, 151)), "model": "closed_form", "substeps": 10},
    "RobotRotate": {"shape": ((315, 141), (63, 29)), "model": "simulated", "substeps": 1},
}
#: Rollout-planner budgets per task (full, quick): searched depth, block (steps each searched action
#: is held), base-policy tail, and whether it decides every block (the evaluator's action_repeat).
ROBOT_BUDGET = ({"depth": 1, "block": 5, "tail": 30, "hold": True}, {"depth": 1, "block": 10, "tail": 10, "hold": True})
PLANNERS = {
    "CartPoleBalance": ({"depth": 3, "block": 5, "tail": 150}, {"depth": 1, "block": 5, "tail": 30}),
    # A short tail here: the energy-pumping base policy is weak, and a long tail of it hides what a different move buys.
    "CartPoleSwingup": ({"depth": 2, "block": 5, "tail": 30}, {"depth": 1, "block": 10, "tail": 30}),
    "RobotDribble": ROBOT_BUDGET,
    "RobotReceivePass": ROBOT_BUDGET,
}
NOISE_NODES = 5


def summary(result: EvaluationResult) -> dict[str, Any]:
    """The evaluator's figures of one evaluation."""
    return {**result.summary(), "max_steps": int(result.steps.max()), "solved": result.solved}


def evaluate(env_id: str, policy, seeds: list[int], start_states: np.ndarray | None = None,
             action_repeat: int = 1) -> dict[str, Any]:  # fmt: skip
    """`policy` in the evaluator, once per noise seed (one for a deterministic task): mean over seeds and per seed."""
    stochastic = get_spec(env_id).env_id(True) == env_id
    runs = []
    t = time.perf_counter()
    for seed in seeds if stochastic else [0]:
        evaluator = Evaluator(env_id, start_states=start_states, seed=seed, action_repeat=action_repeat)
        try:
            runs.append(summary(evaluator(policy)))
        finally:
            evaluator.close()
    out = {
        "mean_cost": float(np.mean([r["mean_test_cost"] for r in runs])),
        "success_rate": float(np.mean([r["success_rate"] for r in runs])),
        "failure_rate": float(np.mean([r["failure_rate"] for r in runs])),
        "mean_steps": float(np.mean([r["mean_steps"] for r in runs])),
        "max_steps": max(r["max_steps"] for r in runs),
        "n_starts": len(start_states) if start_states is not None else len(get_spec(env_id).evaluation.start_states),
        "evaluation_seconds": time.perf_counter() - t,
    }
    out["wall_seconds"] = out["evaluation_seconds"]  # a grid oracle adds its value iteration
    if stochastic:
        out["noise_seeds"] = seeds if len(runs) > 1 else seeds[:1]
        out["per_seed_cost"] = [r["mean_test_cost"] for r in runs]
    return out


def grid_oracle(name: str, quick: bool, seeds: list[int]) -> dict[str, dict[str, Any]]:
    """Value-iteration oracles of a task and its stochastic twin."""
    spec = get_spec(name)
    settings = GRIDS[name]
    shape = settings["shape"][1 if quick else 0]
    out = {}
    values = {}
    for stochastic in (False, True) if spec.noise is not None else (False,):
        env_id = spec.env_id(stochastic)
        modelled = stochastic and settings["model"] == "closed_form"
        source = env_id if modelled else spec.env_id()
        if source not in values:
            t = time.perf_counter()
            values[source] = value_iteration(source, shape, model=settings["model"], substeps=settings["substeps"],
                                             noise_nodes=NOISE_NODES)  # fmt: skip
            values[source + ":seconds"] = time.perf_counter() - t
        v = values[source]
        figures = {"method": "value iteration on a grid, greedy one-step lookahead" if v.model == "closed_form"
                   else "value iteration on a grid of simulated transitions, greedy on interpolated action values",
                   "model": v.model, "grid_shape": list(v.grid.shape),
                   "grid_low": v.grid.low.tolist(), "grid_high": v.grid.high.tolist(),
                   "noise_modelled": modelled, "noise_nodes": v.noise_nodes if modelled else None,
                   "substeps": v.substeps if v.model == "closed_form" else None,
                   "iterations": v.iterations, "bellman_residual": v.residual,
                   "value_iteration_seconds": values[source + ":seconds"]}  # fmt: skip
        figures.update(evaluate(env_id, GreedyGridPolicy(v), seeds))
        entry = {}
        if name in CONTROLLERS:
            entry["hand_coded"] = {"method": "the hand-coded controller (brl_mujoco.baselines)",
                                   **evaluate(env_id, controller_for(name), seeds)}  # fmt: skip
        figures["grid_estimate"] = float(np.mean(v(spec.evaluation.start_states)))
        if v.model == "closed_form" and not stochastic:
            # The published limits' protocol: the greedy policy simulated with the closed form itself.
            costs = simulate_closed_form(spec, GreedyGridPolicy(v), spec.evaluation.start_states, v.substeps)
            figures["closed_form_simulation_cost"] = float(costs.mean())
        figures["grid_over_evaluator"] = figures["grid_estimate"] / figures["mean_cost"] - 1.0
        if env_id in REFERENCE_LIMITS:
            ref = REFERENCE_LIMITS[env_id]
            figures["reference_limit"] = ref
            figures["evaluator_vs_reference"] = figures["mean_cost"] / ref - 1.0
            figures["grid_vs_reference"] = figures["grid_estimate"] / ref - 1.0
            if "closed_form_simulation_cost" in figures:
                figures["closed_form_vs_reference"] = figures["closed_form_simulation_cost"] / ref - 1.0
            figures["reference_tolerance"] = REFERENCE_TOLERANCE
            figures["reproduces_reference"] = abs(figures["evaluator_vs_reference"]) <= REFERENCE_TOLERANCE
        figures["wall_seconds"] = figures["value_iteration_seconds"] + figures["evaluation_seconds"]
        out[env_id] = {"oracle": figures, **entry}
    return out


def base_policy(name: str):
    """The planner's base policy and what it is called in the results."""
    spec = get_spec(name)
    if name == "CartPoleBalance":
        return LQRPolicy(spec), "bang-bang LQR at upright (weights (1, 1, 100, 10), control weight 1)"
    if name == "CartPoleSwingup":
        return SwingUpPolicy(spec), "energy pumping, then the LQR within 0.4 rad of upright"
    return controller_for(name), "the hand-coded controller (brl_mujoco.baselines)"


def planner_oracle(name: str, quick: bool, seeds: list[int], planner_starts: int | None) -> dict[str, dict[str, Any]]:
    """Rollout-planner oracles of a task and its stochastic twin, beside the base policy."""
    spec = get_spec(name)
    budget = PLANNERS[name][1 if quick else 0]
    starts = spec.evaluation.start_states[:planner_starts] if planner_starts else None
    base, base_name = base_policy(name)
    simulator = spec.domain != "cartpole"
    model = SimulatorModel(spec.env_id()) if simulator else CartPoleModel(spec, substeps=1)
    planner = RolloutPlanner(spec, model, base, **budget)
    repeat = budget["block"] if budget.get("hold") else 1
    out = {}
    for stochastic in (False, True) if spec.noise is not None else (False,):
        env_id = spec.env_id(stochastic)
        # The simulator planners cost minutes per noise seed: they and their references run the first only.
        eval_seeds = seeds[:1] if simulator else seeds
        reference = "hand_coded" if simulator else "base_policy"
        entry: dict[str, Any] = {reference: {"method": base_name, **evaluate(env_id, base, eval_seeds, starts)}}
        if repeat > 1:
            # The base policy deciding every block, as the planner does (its candidate 0).
            entry["base_policy_held"] = {"method": base_name, "action_repeat": repeat,
                                         **evaluate(env_id, base, eval_seeds, starts, action_repeat=repeat)}  # fmt: skip
        figures = {
            "method": "rollout planner (MPC): every sequence of `depth` actions held `block` steps, then the base "
                      "policy for `tail` steps, and the base policy alone; the cheapest first action",
            "model": "the task's MuJoCo vector environment (deterministic)" if simulator
                     else "the cart-pole's equations of motion (Sutton and Barto), RK4 one step per control period",
            "base_policy": base_name, **budget, "action_repeat": repeat,
            "candidates": len(planner.sequences),
            "simulated_steps_per_decision_per_start": len(planner.sequences) * (budget["depth"] * budget["block"] + budget["tail"]),
            "noise_modelled": False,
        }  # fmt: skip
        figures.update(evaluate(env_id, planner, eval_seeds, starts, action_repeat=repeat))
        entry["planner"] = figures
        # The oracle is the best controller measured here (the planner unless a reference did better,
        # as the noise-free plans can on a noisy twin), on the same starts and noise seeds.
        chosen = min(["planner", reference, "base_policy_held"][: 3 if repeat > 1 else 2],
                     key=lambda k: entry[k]["mean_cost"])  # fmt: skip
        entry["oracle"] = {**entry[chosen], "chosen": chosen}
        out[env_id] = entry
    if simulator:
        model.close()
    return out


def main() -> None:
    names = [t.name for t in list_tasks() if not t.stochastic]
    parser = argparse.ArgumentParser(description=TITLE)
    parser.add_argument("--tasks", nargs="+", default=names, choices=names, help="tasks to compute (default: all)")
    parser.add_argument("--quick", action="store_true", help="coarse grids and tiny planner budgets (not limits)")
    parser.add_argument("--seeds", type=int, default=5, help="noise seeds per stochastic twin's evaluation")
    parser.add_argument("--planner-starts", type=int, default=None,
                        help="run the simulator planners (robot tasks) on the first N evaluation starts only")  # fmt: skip
    parser.add_argument("--out", default=None, help="results file (default: benchmarks/results/limits.json)")
    args = parser.parse_args()
    if args.seeds < 1 or (args.planner_starts is not None and args.planner_starts < 1):
        parser.error("--seeds and --planner-starts must be >= 1")
    origin = provenance()
    path = args.out or results_dir() / LIMITS_FILE
    tasks = read_limits(path)
    seeds = list(range(args.seeds))
    for name in args.tasks:
        t = time.perf_counter()
        if name in GRIDS:
            computed = grid_oracle(name, args.quick, seeds)
        else:
            computed = planner_oracle(name, args.quick, seeds,
                                      args.planner_starts if get_spec(name).domain == "soccer" else None)  # fmt: skip
        for entry in computed.values():
            entry["task_seconds"] = time.perf_counter() - t
            entry["quick"] = args.quick
            entry["computed"] = origin["date"]  # each entry's own run: the file's provenance is the last run's
            entry["command"] = origin["command"]
        tasks.update(computed)
        print(json.dumps({k: v["oracle"] for k, v in computed.items()}, indent=2), flush=True)
        # Written after every task: a later task's failure keeps the earlier ones.
        write_result("limits", {"title": TITLE, "tasks": dict(sorted(tasks.items()))}, out=path, origin=origin)


if __name__ == "__main__":
    main()
