"""Soccer-robot benchmark: learned (NFQ + Q-Batch) versus hand-coded controllers.

For each robot task and twin (deterministic, stochastic):

* ``hand_coded``: the task's controller from `brl_mujoco.baselines`, run by
  `brl_mujoco.baselines.evaluate_controller` on the task's fixed evaluation start states:
  success rate (X+ reached), failure rate and mean time to goal (over the successful starts).
* ``learned``: one growing-batch `Experiment` per seed with the ``nfq-qbatch`` learner file
  (`LEARNER`, ``--learner``: another file; one file serves every task, its seconds resolved with
  the task's control period), evaluated after every episode; each seed's
  best policy (highest success rate, then lowest mean test cost) is then run through the same
  `evaluate_controller` as the hand-coded row, so both rows are the same protocol and metrics
  (in a stochastic twin the re-run draws the hand-coded row's noise, seed 0, not the noise the
  best policy was picked on). Per seed and the median over seeds (`brl_mujoco.summary`: a seed
  whose mean time to goal is missing, no start reached, counts as never reaching it).
* ``held_out`` (in both rows): the same on as many other starts from the task's start box
  (`held_out_starts`). The best policy was picked on the evaluation starts, so its figures there
  are the best of many evaluations; on these starts no choice was made.
* ``comparison``: the learned controller beats the hand-coded one when its median success rate
  is higher, or equal and its median mean time to goal lower. The issue's target: it beats it
  on at least 2 of the 3 tasks; ``target_met`` is judged per twin and overall (both twins), on
  the evaluation starts (the protocol); ``held_out_tasks_beaten`` says where it holds off them.

Then the time of one 20 ms control step through the Gymnasium API on one core. Each episode prints
a progress line to stderr, and each finished seed its figures as one JSON line there, so a run cut
short still leaves them. The result goes to ``benchmarks/results/robot.json`` (``--out``:
elsewhere) with its provenance (`brl_mujoco.results.write_result`), and to stdout.

    python benchmarks/robot.py --quick                    # 2 seeds, a few episodes, deterministic only
    python benchmarks/robot.py --seeds 5                  # the full table (single core: long)
    python benchmarks/robot.py --tasks RobotDribble --twins stochastic --jobs 2
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import gymnasium as gym
import numpy as np

import brl_mujoco  # noqa: F401  (registers the ids)
from brl_mujoco.baselines import Evaluation, evaluate_controller
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.parallel import run_in_processes
from brl_mujoco.results import write_result
from brl_mujoco.summary import median

TITLE = "Soccer robot: NFQ + Q-Batch's best policy against the hand-coded controller, per task and twin"
TASKS = ("RobotRotate", "RobotDribble", "RobotReceivePass")
TWINS = {"deterministic": False, "stochastic": True}  # --twins name: whether it is the stochastic twin
#: The learner file every robot task runs (``--learner``: another).
LEARNER = "nfq-qbatch"
#: Each task's episode budget (``--episodes``: one for every task). Dribble's start curriculum
#: (``tasks/robot_dribble.toml``'s ``[learning] start_curriculum``) takes the first 20 episodes.
EPISODES = {"RobotRotate": 25, "RobotDribble": 60, "RobotReceivePass": 150}
QUICK_EPISODES = 4
#: Seed of the held-out starts (the tasks' evaluation starts are drawn with seed 2015).
HELD_OUT_SEED = 7


def _rounded(e: Evaluation) -> dict[str, Any]:
    """The evaluation's fields, rounded; NaN (no start reached the goal) as None, for strict JSON."""
    return {k: ((round(v, 4) if np.isfinite(v) else None) if isinstance(v, float) else v)
            for k, v in e.as_dict().items() if k != "task"}  # fmt: skip


def held_out_starts(env_id: str) -> np.ndarray:
    """As many fresh starts as the task's evaluation, from its start box with `HELD_OUT_SEED`.

    Each seed's best policy is the best of its evaluations on the task's evaluation starts, so its
    figures there are picked on them; these starts, seen by no selection, show what carries over.
    """
    spec = get_spec(env_id)
    evaluation = spec.evaluation.start_states
    if not spec.evaluation.source.startswith("seed=") or not spec.start.contains(evaluation).all():
        raise ValueError(f"{env_id}: held-out starts need evaluation starts drawn from the start box, "
                         f"got {spec.evaluation.source!r}")  # fmt: skip
    rng = np.random.default_rng(HELD_OUT_SEED)
    return rng.uniform(spec.start.low, spec.start.high, size=evaluation.shape)


def train_and_evaluate(env_id: str, learner: str, seed: int, episodes: int) -> dict[str, Any]:
    """One growing-batch run of the learner file `learner`; its best policy evaluated like the hand-coded controller.

    Returns the seed's `Evaluation` fields (on the task's evaluation starts) and ``held_out`` (on
    `held_out_starts`), plus the best episode, the training wall-clock and the learning curve's
    success rates.
    """
    import torch

    torch.set_num_threads(1)  # one core per run: the machine is shared
    from brl_mujoco.agents import GreedyPolicy
    from brl_mujoco.config import ExperimentConfig, load_learner
    from brl_mujoco.experiment import EpisodeMetrics, Experiment

    start = time.perf_counter()
    config = ExperimentConfig(env_id, load_learner(learner), episodes=episodes, seed=seed)
    exp = Experiment(config)
    best: dict[str, Any] = {"key": None, "fqi": None, "episode": 0}

    def keep_best(m: EpisodeMetrics) -> None:
        print(f"{env_id} seed {seed}: episode {m.episode}/{episodes}, success {m.success_rate:.2f}, "
              f"{time.perf_counter() - start:.0f} s wall", file=sys.stderr, flush=True)
        # The best policy by this benchmark's own criterion: success first, then (at equal
        # success) the test cost, i.e. the steps to the goal. Experiment.best ranks by test cost
        # alone, where a timed-out start costs only the horizon, so a faster policy missing a
        # few of the starts would outrank one reaching all of them.
        key = (-m.success_rate, m.mean_test_cost)
        if best["key"] is None or key < best["key"]:
            best.update(key=key, fqi=copy.deepcopy(exp.fqi), episode=m.episode)

    try:
        exp.run(on_episode=keep_best)
    finally:
        exp.close()
    best_fqi, best_episode, repeat = best["fqi"], best["episode"], config.action_repeat
    e = evaluate_controller(env_id, GreedyPolicy(best_fqi), action_repeat=repeat)
    held = evaluate_controller(env_id, GreedyPolicy(best_fqi), action_repeat=repeat, start_states=held_out_starts(env_id))
    out = {"seed": seed, **_rounded(e), "held_out": _rounded(held), "best_episode": best_episode,
           "train_seconds": round(time.perf_counter() - start, 1),
           "curve_success": [round(m.success_rate, 2) for m in exp.metrics]}  # fmt: skip
    print(json.dumps({"task": env_id, **out}), file=sys.stderr, flush=True)
    return out


def _median(values: list[float | None]) -> float | None:
    """The median over seeds, rounded; None where not reached (`brl_mujoco.summary`: a None counts as never)."""
    m = median(values)
    return round(m, 4) if np.isfinite(m) else None


def beats(learned: dict[str, Any], hand: dict[str, Any]) -> bool:
    """Higher success rate, or equal success and lower mean time to goal."""
    ls, hs = learned["success_rate"], hand["success_rate"]
    if ls is None:
        return False
    if ls != hs:
        return ls > hs
    lt, ht = learned["mean_time_to_goal"], hand["mean_time_to_goal"]
    return lt is not None and (ht is None or not np.isfinite(ht) or lt < ht)


def _compare(learned: dict[str, Any], hand: dict[str, Any]) -> dict[str, Any]:
    """Both rows' (success rate, mean time to goal) and whether the learned one `beats` the other."""
    return {"hand_coded": [hand["success_rate"], hand["mean_time_to_goal"]],
            "learned_median": [learned["success_rate"], learned["mean_time_to_goal"]],
            "learned_beats_hand_coded": beats(learned, hand)}  # fmt: skip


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


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the benchmark, print its JSON (and write it to ``--out``); returns the result."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=5, help="training seeds per task and twin (0..N-1)")
    parser.add_argument("--episodes", type=int, default=None, help="episode budget of every task (default: EPISODES)")
    parser.add_argument("--jobs", type=int, default=1, help="training runs in parallel processes (one core each)")
    parser.add_argument("--quick", action="store_true", help=f"2 seeds, {QUICK_EPISODES} episodes, deterministic only")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--twins", nargs="+", default=list(TWINS), choices=TWINS,
                        help="which twins of each task to run (--quick: deterministic only)")
    parser.add_argument("--learner", default=LEARNER, help=f"the learner file's name or path (default {LEARNER})")
    parser.add_argument("--out", default=None, help="write the results file here instead of "
                        "benchmarks/results/robot.json")  # fmt: skip
    args = parser.parse_args(argv)
    from brl_mujoco.config import ExperimentConfig, load_learner

    learner = load_learner(args.learner)  # a bad name fails here, before any run
    seeds = list(range(2 if args.quick else args.seeds))
    twins = ("deterministic",) if args.quick else tuple(dict.fromkeys(args.twins))
    t0 = time.perf_counter()

    ids = [(name, twin, get_spec(name).env_id(TWINS[twin])) for name in args.tasks for twin in twins]
    hand = {env_id: {"task": env_id, "controller": "hand-coded", **_rounded(evaluate_controller(env_id)),
                     "held_out": _rounded(evaluate_controller(env_id, start_states=held_out_starts(env_id)))}
            for *_, env_id in ids}  # fmt: skip
    budget = {name: QUICK_EPISODES if args.quick else (args.episodes or EPISODES[name]) for name in args.tasks}
    jobs = [(env_id, args.learner, seed, budget[name]) for name, _, env_id in ids for seed in seeds]
    if args.jobs > 1:  # one thread per run, as in this process (OMP_NUM_THREADS above, torch in the run)
        runs = [r.get() for r in run_in_processes(train_and_evaluate, jobs, args.jobs, unpack=True, threads=1)]
    else:
        runs = [train_and_evaluate(*job) for job in jobs]

    learned, comparison = [], []
    for name, _, env_id in ids:
        per_seed = [r for (task, *_), r in zip(jobs, runs, strict=True) if task == env_id]
        resolved = ExperimentConfig(env_id, learner)
        row = {"task": env_id, "controller": args.learner, "episodes": budget[name],
               "gamma": resolved.gamma, "action_repeat": resolved.action_repeat, "seeds": len(per_seed),
               "success_rate": _median([r["success_rate"] for r in per_seed]),
               "mean_time_to_goal": _median([r["mean_time_to_goal"] for r in per_seed]),
               "failure_rate": _median([r["failure_rate"] for r in per_seed]),
               "held_out": {k: _median([r["held_out"][k] for r in per_seed])
                            for k in ("success_rate", "mean_time_to_goal", "failure_rate")},
               "per_seed": per_seed}  # fmt: skip
        learned.append(row)
        h = hand[env_id]
        comparison.append({"task": env_id, **_compare(row, h), "held_out": _compare(row["held_out"], h["held_out"])})
    target = {}
    for twin in twins:
        rows = [c for (_, t, _), c in zip(ids, comparison, strict=True) if t == twin]
        won = [c["task"] for c in rows if c["learned_beats_hand_coded"]]
        target[twin] = {"tasks_beaten": won, "target_met": len(won) >= 2,
                        "held_out_tasks_beaten": [c["task"] for c in rows if c["held_out"]["learned_beats_hand_coded"]]}
    result = {
        "title": TITLE, "mode": "quick" if args.quick else "full", "learner": args.learner,
        "learner_config": learner.to_dict(),
        "seeds": seeds, "hand_coded": list(hand.values()), "learned": learned, "comparison": comparison,
        "target_met": {**target, "all_twins": all(t["target_met"] for t in target.values())},
        "control_step_speed": {i: step_speed(i) for i in (get_spec(name).env_id() for name in args.tasks)},
        "wall_seconds": round(time.perf_counter() - t0, 1),
    }  # fmt: skip
    text = write_result("robot", result, out=args.out).read_text(encoding="utf-8")
    print(text, end="")
    return json.loads(text)


if __name__ == "__main__":
    main()
