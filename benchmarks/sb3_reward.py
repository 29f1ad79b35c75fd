"""Stable-Baselines3 DQN on CartPoleBalance with CLS2's rewards and with ``reward="horizon"``, against random.

For each training budget (``--steps``, default 3000) and seed (``--seeds``, default 5: seeds 0..4)
it trains ``stable_baselines3.DQN("MlpPolicy", env, seed=seed)`` with every other setting SB3's
default (discount 0.99, target network copied every 10,000 steps, ...) on
``gym.make("brl/CartPoleBalance-v0")`` (CLS2's rewards, the default) and on
``gym.make("brl/CartPoleBalance-v0", reward="horizon")``; then runs ``--episodes`` (default 20)
greedy episodes of each trained policy (``predict(obs, deterministic=True)``) and of a uniformly
random policy (seeded per seed), all from the same start states (``reset(seed=10_000 + i)``). An
episode ends when the pole or the cart leaves the working set, or at the 200-step horizon.

Reported per budget: for each reward, the mean steps survived per seed, their mean and the
fraction of episodes that failed; the same for the random policy; and the target the issue set,
DQN with ``reward="horizon"`` surviving longer than random (means over seeds), as true or false.
SB3's DQN defaults are recorded with them (``dqn_defaults``): with them a 3000-step run never
updates its target network (``target_update_interval`` 10,000), so what it learns is one step of
reward ahead; a longer budget (``--steps 3000 30000``) shows the rewards once it bootstraps.
Runs go to a spawn process pool (``--workers``), one torch thread each.

Needs the ``sb3`` extra (``pip install -e ".[sb3]"``). The result goes to
``benchmarks/results/sb3_reward.json`` (``--out``: elsewhere) with its provenance
(`brl_mujoco.results.write_result`), and to stdout.

    python benchmarks/sb3_reward.py [--steps 3000 [30000 ...]] [--seeds 5] [--episodes 20] [--workers 2] [--out PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import numpy as np

from brl_mujoco.parallel import JobResult, run_in_processes
from brl_mujoco.results import write_result

TITLE = 'Stable-Baselines3 DQN on CartPoleBalance: CLS2\'s rewards and reward="horizon" against a random policy'
TASK = "brl/CartPoleBalance-v0"
REWARDS = ("cls2", "horizon")
START_SEED = 10_000  # reset seed of evaluation episode i: START_SEED + i, the same for every policy


def survived(policy, episodes: int) -> list[int]:
    """Steps each of `episodes` episodes of ``policy(obs) -> action`` lasted, from the shared starts."""
    import gymnasium as gym

    import brl_mujoco  # noqa: F401  (registers the ids in a spawned worker)

    env = gym.make(TASK)
    out = []
    for i in range(episodes):
        obs, _ = env.reset(seed=START_SEED + i)
        steps = 0
        while True:
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            steps += 1
            if terminated or truncated:
                break
        out.append(steps)
    env.close()
    return out


def train_and_evaluate(reward: str, steps: int, seed: int, episodes: int) -> dict[str, Any]:
    """One DQN run with SB3's defaults on `reward`, and its greedy episodes' lengths."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import DQN

    import brl_mujoco  # noqa: F401

    torch.set_num_threads(1)
    start = time.perf_counter()
    model = DQN("MlpPolicy", gym.make(TASK, reward=reward), seed=seed, device="cpu").learn(steps)
    lengths = survived(lambda obs: int(model.predict(obs, deterministic=True)[0]), episodes)
    return {"reward": reward, "steps": steps, "seed": seed, "episode_steps": lengths,
            "wall_s": round(time.perf_counter() - start, 1)}  # fmt: skip


def random_episodes(seed: int, episodes: int) -> list[int]:
    rng = np.random.default_rng(seed)
    return survived(lambda obs: int(rng.integers(2)), episodes)


def summary(per_seed: dict[int, list[int]], horizon: int) -> dict[str, Any]:
    means = {str(s): float(np.mean(v)) for s, v in per_seed.items()}
    every = [n for v in per_seed.values() for n in v]
    return {"mean_steps": float(np.mean(list(means.values()))), "mean_steps_per_seed": means,
            "failure_rate": float(np.mean([n < horizon for n in every])),
            "episode_steps": {str(s): v for s, v in per_seed.items()}}  # fmt: skip


def dqn_defaults() -> dict[str, Any]:
    import inspect

    import stable_baselines3
    from stable_baselines3 import DQN

    keys = ("gamma", "learning_rate", "learning_starts", "train_freq", "target_update_interval", "batch_size",
            "exploration_fraction", "exploration_final_eps", "buffer_size")  # fmt: skip
    params = inspect.signature(DQN.__init__).parameters
    return {"stable_baselines3": stable_baselines3.__version__, **{k: params[k].default for k in keys}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, nargs="+", default=[3000], help="DQN training steps (one or more budgets)")
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per budget and reward")
    parser.add_argument("--episodes", type=int, default=20, help="greedy evaluation episodes per trained policy")
    parser.add_argument("--workers", type=int, default=2, help="processes for the DQN runs")
    parser.add_argument("--out", default=None, help="write the results file here instead of "
                        "benchmarks/results/sb3_reward.json")  # fmt: skip
    args = parser.parse_args()
    from brl_mujoco.envs.gym_adapter import horizon_failure_cost, max_discount
    from brl_mujoco.envs.registry import get_spec

    spec = get_spec(TASK)
    start = time.perf_counter()
    jobs = [(reward, steps, seed, args.episodes) for steps in args.steps for seed in range(args.seeds)
            for reward in REWARDS]  # fmt: skip

    def progress(r: JobResult[dict[str, Any]]) -> None:  # on stderr as each run ends
        if r.error is not None:
            print(f"run {jobs[r.index][:3]} failed: {r.error}", file=sys.stderr, flush=True)
        else:
            v = r.value
            print(f"{v['reward']} steps={v['steps']} seed={v['seed']}: mean {np.mean(v['episode_steps']):.1f} "
                  f"steps survived ({v['wall_s']} s)", file=sys.stderr, flush=True)  # fmt: skip

    runs = [r.get() for r in run_in_processes(train_and_evaluate, jobs, args.workers, progress, unpack=True, threads=1)]
    random = summary({s: random_episodes(s, args.episodes) for s in range(args.seeds)}, spec.horizon)
    budgets = {}
    for steps in args.steps:
        dqn = {reward: summary({r["seed"]: r["episode_steps"] for r in runs if r["steps"] == steps
                                and r["reward"] == reward}, spec.horizon) for reward in REWARDS}  # fmt: skip
        budgets[str(steps)] = {
            "dqn": dqn, "random": random,
            "targets": {"horizon_survives_longer_than_random": dqn["horizon"]["mean_steps"] > random["mean_steps"]},
            "wall_s_per_run": {reward: float(np.mean([r["wall_s"] for r in runs if r["steps"] == steps
                                                      and r["reward"] == reward])) for reward in REWARDS},
        }  # fmt: skip
    figures = {"title": TITLE, "task": TASK, "horizon": spec.horizon, "seeds": args.seeds,
               "episodes": args.episodes, "evaluation_reset_seeds": f"{START_SEED}..{START_SEED + args.episodes - 1}",
               "horizon_failure_reward": -horizon_failure_cost(spec), "horizon_max_discount": max_discount(spec),
               "dqn_defaults": dqn_defaults(), "budgets": budgets,
               "wall_s": round(time.perf_counter() - start, 1)}  # fmt: skip
    print(write_result("sb3_reward", figures, out=args.out).read_text(encoding="utf-8"), end="")


if __name__ == "__main__":
    main()
