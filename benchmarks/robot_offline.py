"""Robot diagnostic (issue 6): can NFQ + Q-Batch learn Dribble and ReceivePass from good data?

Where the growing-batch runs of `benchmarks/robot.py` learn a task slowly or not at all, this
script asks whether exploration is to blame, by taking it out: for each task it collects a fixed
batch of episodes of the hand-coded controller (`brl_mujoco.baselines.controller_for`) in which
each decision's command is replaced by a uniformly random action with probability
``--random-fraction``, so the batch holds many goal-reaching episodes and every action is tried.
The learner file of `benchmarks/robot.py` (`LEARNER` there) then runs fitted-Q iterations offline
on that batch, and after every ``--iterations`` iterations its greedy policy is evaluated on the
task's fixed start states. Also reported, after the last round, on the batch's states: how often
the greedy action equals the hand-coded one, and the mean of Q(s, greedy) and of Q(s, hand-coded)
(the action gap the Q-function resolves). Q starts at 0, below every return, so the value of
reaching the goal travels one decision back per iteration (Q-Batch's observed returns only take
over where Q is above them): give ``--rounds`` x ``--iterations`` at least the task's decisions to
the goal (the hand-coded controller's steps to the goal, ``hand_coded``'s ``mean_steps_to_goal``,
over the learner's ``action_repeat``). The result goes to ``benchmarks/results/robot_offline.json``
(``--out``: elsewhere) with its provenance (`brl_mujoco.results.write_result`), and to stdout.

    python benchmarks/robot_offline.py                              # Dribble and ReceivePass, 150 iterations
    python benchmarks/robot_offline.py --tasks RobotReceivePass --rounds 2 --iterations 5  # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from brl_mujoco.results import write_result

TITLE = "NFQ + Q-Batch fitted offline on perturbed hand-coded robot episodes: success after each round"

DEFAULT_EPISODES = {"RobotDribble": 30, "RobotReceivePass": 60}


def run(task_name: str, episodes: int, random_fraction: float, rounds: int, iterations: int, seed: int) -> dict[str, Any]:
    """Collect the perturbed hand-coded batch of one task, fit offline, evaluate after each round."""
    import torch

    torch.set_num_threads(1)
    from robot import LEARNER

    from brl_mujoco.agents import GreedyPolicy
    from brl_mujoco.baselines import controller_for
    from brl_mujoco.config import ExperimentConfig, load_learner
    from brl_mujoco.data import collect_episodes
    from brl_mujoco.envs.registry import get_spec
    from brl_mujoco.experiment import Experiment

    task = get_spec(task_name).env_id()
    config = ExperimentConfig(task, load_learner(LEARNER), episodes=1, seed=seed)
    exp = Experiment(config)
    controller, n_actions = controller_for(task), exp.spec.n_actions

    def perturbed(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        actions = controller(obs)
        return np.where(rng.random(len(actions)) < random_fraction, rng.integers(0, n_actions, len(actions)), actions)

    # The experiment's own environment, deciding as the learner does (its FQI learns on decisions).
    batch = collect_episodes(exp.env, perturbed, episodes, seed=seed, action_repeat=config.action_repeat)
    ends = batch.episode_bounds()[1] - 1
    goal_episodes = int(np.sum(batch.terminal[ends] & (batch.cost[ends] == exp.spec.goal_cost)))
    out: dict[str, Any] = {"task": task, "learner": LEARNER, "gamma": config.gamma,
                           "action_repeat": config.action_repeat, "episodes": episodes, "transitions": len(batch), "goal_reaching_episodes": goal_episodes,
                           "rounds": []}  # fmt: skip
    start = time.perf_counter()
    for r in range(rounds):
        exp.fqi.update(batch.decisions(config.action_repeat, config.gamma), n_iterations=iterations)
        res = exp.evaluator(GreedyPolicy(exp.fqi))
        row = {"iterations": (r + 1) * iterations, "success_rate": res.success_rate, "failure_rate": res.failure_rate,
               "mean_test_cost": round(res.mean_test_cost, 2), "fqi_loss": exp.fqi.losses_[-1]}  # fmt: skip
        if r == rounds - 1:
            q = exp.fqi.q_values(batch.obs)
            hand = controller(batch.obs)
            row["greedy_equals_hand_coded"] = round(float(np.mean(q.argmin(axis=1) == hand)), 4)
            row["mean_q_greedy"] = float(q.min(axis=1).mean())
            row["mean_q_hand_coded"] = float(q[np.arange(len(q)), hand].mean())
        out["rounds"].append(row)
    out["wall_s"] = round(time.perf_counter() - start, 1)
    out["best_success_rate"] = max(row["success_rate"] for row in out["rounds"])
    exp.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(DEFAULT_EPISODES), choices=list(DEFAULT_EPISODES))
    parser.add_argument("--episodes", type=int, default=None, help="episodes in the batch (default: per task)")
    parser.add_argument("--random-fraction", type=float, default=0.3, help="probability of a random action per cycle")
    parser.add_argument("--rounds", type=int, default=6, help="evaluations, one after every --iterations")
    parser.add_argument("--iterations", type=int, default=25, help="fitted-Q iterations per round")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", default=None, help="write the results file here instead of "
                        "benchmarks/results/robot_offline.json")  # fmt: skip
    args = parser.parse_args()
    if not 0.0 <= args.random_fraction <= 1.0:
        parser.error(f"--random-fraction must lie in [0, 1], got {args.random_fraction}")
    for name in ("episodes", "rounds", "iterations"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name} must be at least 1, got {value}")
    from brl_mujoco.baselines import evaluate_controller

    results = [run(t, args.episodes or DEFAULT_EPISODES[t], args.random_fraction, args.rounds, args.iterations,
                   args.seed) for t in args.tasks]  # fmt: skip
    hand = {t: evaluate_controller(t).as_dict() for t in args.tasks}
    figures = {"title": TITLE, "random_fraction": args.random_fraction, "seed": args.seed, "rounds": args.rounds,
               "iterations": args.iterations, "results": results, "hand_coded": hand}  # fmt: skip
    figures = json.loads(json.dumps(figures, default=float))  # numpy scalars as plain numbers
    print(write_result("robot_offline", figures, out=args.out).read_text(encoding="utf-8"), end="")


if __name__ == "__main__":
    main()
