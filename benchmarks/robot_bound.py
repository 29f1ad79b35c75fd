"""How far is each hand-coded robot controller from what its task's action set allows?

For every evaluation start of a deterministic robot task, the one-step rollout of the hand-coded
controller (Bertsekas' rollout algorithm) on the true simulator: at each decision (every
``--action-repeat`` control steps; default the decision period of `benchmarks/robot.py`'s learner
file on the task) it tries every action, holds it for one
decision and then follows the hand-coded controller to the end; it keeps the action that reaches
the goal soonest. It is a policy over the task's action set at the learner's decision period,
so its time to goal bounds the best such policy's from above: a learned policy has at least that
much room to beat the controller. (It is not guaranteed to beat the controller itself, which
decides every control step: held for a decision, the controller's own action is not among the
candidates.) The robot's state includes the command layer's
rate-limited memory, which a vector environment cannot set, so each decision replays the chosen
prefix from the start (deterministic twins only; the cost is quadratic in the episode length).

Per task: the controller's and the rollout's success and mean time to goal, over the starts both
reach, their ratio, and on how many starts the rollout is faster. The result goes to
``benchmarks/results/robot_bound.json`` (``--out``: elsewhere) with its provenance
(`brl_mujoco.results.write_result`), and to stdout.

    python benchmarks/robot_bound.py                                   # Dribble and ReceivePass, 100 starts
    python benchmarks/robot_bound.py --tasks RobotReceivePass --starts 10  # a quick look
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym
import numpy as np
from robot import LEARNER

import brl_mujoco  # noqa: F401  (registers the ids)
from brl_mujoco.baselines import CONTROLLERS, controller_for
from brl_mujoco.config import ExperimentConfig, load_learner
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.envs.task import GOAL
from brl_mujoco.evaluate import Evaluator
from brl_mujoco.results import write_result

TITLE = "Hand-coded robot controllers against their one-step rollout at the learner's decision period"


class _Rollouts:
    """Steps to the goal of every first action after a fixed prefix, then the controller."""

    def __init__(self, env_id: str, action_repeat: int):
        self.spec = get_spec(env_id)
        self.controller = controller_for(env_id)
        self.repeat = action_repeat
        self.n = self.spec.n_actions
        self.env = gym.make_vec(env_id, num_envs=self.n, vectorization_mode="vector_entry_point",
                                horizon=self.spec.evaluation.horizon, n_threads=1)  # fmt: skip

    def __call__(self, start: np.ndarray, prefix: list[int], first: np.ndarray) -> np.ndarray:
        """(n,) steps to the goal, inf where the episode fails or times out."""
        obs, _ = self.env.reset(seed=0, options={"initial_state": np.repeat(start[None], self.n, axis=0)})
        t = 0
        for action in prefix:  # every copy replays the same prefix (none of it ended the episode)
            for _ in range(self.repeat):
                obs, *_ = self.env.step(np.full(self.n, action))
                t += 1
        active, steps = np.ones(self.n, dtype=bool), np.full(self.n, np.inf)
        k = 0
        while active.any():
            actions = first if k < self.repeat else self.controller(obs)
            obs, _, terminated, truncated, info = self.env.step(np.asarray(actions, dtype=np.int64))
            t, k = t + 1, k + 1
            ended = active & (terminated | truncated)
            steps[ended & (info["entered"] == GOAL)] = t
            active &= ~ended
        return steps

    def rollout_steps(self, start: np.ndarray) -> float:
        prefix: list[int] = []
        while True:
            steps = self(start, prefix, np.arange(self.n))
            best = int(np.argmin(steps))
            if not np.isfinite(steps[best]):
                return float("inf")
            prefix.append(best)
            if steps[best] <= len(prefix) * self.repeat:  # the goal was reached within the prefix
                return float(steps[best])

    def close(self) -> None:
        self.env.close()


def run(task_name: str, n_starts: int, action_repeat: int) -> dict[str, Any]:
    """Controller and rollout on the first `n_starts` evaluation starts of one task."""
    env_id = get_spec(task_name).env_id()
    rollouts = _Rollouts(env_id, action_repeat)
    t0 = time.perf_counter()
    starts = rollouts.spec.evaluation.start_states[:n_starts]
    try:
        # The controller itself, deciding every control step: the learners' evaluation protocol.
        evaluator = Evaluator(env_id, start_states=starts)
        try:
            result = evaluator(rollouts.controller)
        finally:
            evaluator.close()
        hand = np.where(result.success, result.steps, np.inf)
        improved = np.array([rollouts.rollout_steps(s) for s in starts])
    finally:
        rollouts.close()
    both = np.isfinite(hand) & np.isfinite(improved)
    period = rollouts.spec.control_period

    def seconds(steps: np.ndarray) -> float | None:
        return round(float(steps[both].mean() * period), 4) if both.any() else None

    return {
        "task": env_id, "starts": len(starts), "action_repeat": action_repeat,
        "hand_coded_success": float(np.isfinite(hand).mean()), "rollout_success": float(np.isfinite(improved).mean()),
        "hand_coded_time_to_goal": seconds(hand), "rollout_time_to_goal": seconds(improved),
        "rollout_over_hand_coded": round(float(improved[both].sum() / hand[both].sum()), 4) if both.any() else None,
        "rollout_faster_on": int(np.sum(improved[both] < hand[both])), "both_reach": int(both.sum()),
        "wall_s": round(time.perf_counter() - t0, 1),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["RobotDribble", "RobotReceivePass"], choices=sorted(CONTROLLERS))
    parser.add_argument("--starts", type=int, default=100, help="the first N evaluation starts of each task")
    parser.add_argument("--action-repeat", type=int, default=None,
                        help="control steps per decision (default: that of robot.py's learner on the task)")  # fmt: skip
    parser.add_argument("--out", default=None, help="write the results file here instead of "
                        "benchmarks/results/robot_bound.json")  # fmt: skip
    args = parser.parse_args()
    for name in ("starts", "action_repeat"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    learner = load_learner(LEARNER)

    def repeat(task_name: str) -> int:
        return args.action_repeat or ExperimentConfig(get_spec(task_name).env_id(), learner).action_repeat

    results = [run(t, args.starts, repeat(t)) for t in args.tasks]
    figures = {"title": TITLE, "learner": LEARNER, "starts": args.starts, "results": results}
    print(write_result("robot_bound", figures, out=args.out).read_text(encoding="utf-8"), end="")


if __name__ == "__main__":
    main()
