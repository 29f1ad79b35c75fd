"""Soccer-robot benchmark: hand-coded controllers and control-step speed, printed as JSON.

Run: ``python benchmarks/robot.py``. For each robot task (deterministic and stochastic
twin) the hand-coded controller's success rate, failure rate and mean time to goal on the
task's fixed evaluation start states; then the time of one 20 ms control step through the
Gymnasium API on one core, against real time. The ``learned`` rows are left empty
(``null``) until the NFQ and Q-Batch learners of `brl_mujoco.learn` are run on these tasks.
"""

from __future__ import annotations

import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym
import numpy as np

import brl_mujoco  # noqa: F401  (registers the ids)
from brl_mujoco.baselines import evaluate_controller

TASKS = ("RobotRotate", "RobotDribble", "RobotReceivePass")


def step_speed(env_id: str, n_steps: int = 2000) -> dict:
    """Seconds per control step of the single Gymnasium environment, random actions."""
    env = gym.make(env_id)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.integers(env.action_space.n, size=n_steps)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    period = env.unwrapped.task_spec.control_period
    env.close()
    per_step = elapsed / n_steps
    return {"us_per_step": round(per_step * 1e6, 1), "steps_per_s": round(1 / per_step),
            "x_real_time": round(period / per_step, 1)}  # fmt: skip


def main() -> None:
    rows = []
    for name in TASKS:
        for suffix in ("", "Stochastic"):
            env_id = f"brl/{name}{suffix}-v0"
            e = evaluate_controller(env_id)
            rows.append({"task": env_id, "controller": "hand-coded", **{
                k: (round(v, 4) if isinstance(v, float) else v) for k, v in e.as_dict().items() if k != "task"}})
    learned = [{"task": f"brl/{name}{suffix}-v0", "controller": learner, "success_rate": None,
                "mean_time_to_goal": None, "note": "to be filled by brl_mujoco.learn (not run yet)"}
               for name in TASKS for suffix in ("", "Stochastic") for learner in ("NFQ", "NFQ+Q-Batch")]  # fmt: skip
    speed = {f"brl/{name}-v0": step_speed(f"brl/{name}-v0") for name in TASKS}
    print(json.dumps({"hand_coded": rows, "learned": learned, "control_step_speed": speed}, indent=2))


if __name__ == "__main__":
    main()
