"""Learning benchmark (issue 3): our fitted-Q learners vs MushroomRL and d3rlpy on the same batch; prints JSON.

Part 1, ours. For each task (``brl/MountainCar-v0``, ``brl/MountainCarStochastic-v0``,
``brl/CartPoleBalance-v0``), learner (``nfq``, ``nfq-qbatch``, ``nfq-qbatch-averaged``,
``nfq-qbatch-large-averaged``, ``nfq-watkins``, ``trees``; their configs are read from
`brl_mujoco.experiment.LEARNERS` when the run starts) and seed, one growing-batch `Experiment` with an evaluation on the task's fixed
start states after every episode (on the 20 ms cart-pole, each learner's ``-cartpole`` entry, `TASK_VARIANT`,
for 60 episodes, `TASK_EPISODES`). Per run: episodes and simulated interaction seconds until the first evaluation that
reached X+ from every start (``solved``), the best mean test cost and its success rate, the final
success rate, the largest later degradation of the test cost relative to the best
(``(cost_k - best) / best`` over evaluations after the best; the target is <= 1%), wall-clock
split into evaluation and the rest, and the learning curve. Over seeds: medians and IQRs (an
unsolved run counts as never solving: a median it decides is ``null``).

Part 2, peers, on our data. The final batch of one run (default: ``nfq-qbatch``, first seed, per
peer task) is saved with `brl_mujoco.data.save_batch` and handed to a server in the peers' own
virtualenv (``benchmarks/peers/``, see its README): MushroomRL 1.10 ``FQI`` with scikit-learn
Extra-Trees and d3rlpy 2.8 ``NFQ`` and ``DQN``. Each trains offline on the first k episodes of
the batch for every k (the growing batch replayed; ``--peer-episodes N``: k <= N only), and its
greedy policy is evaluated here, on the same start states, with our vectorised `Evaluator`, asking
the server for Q(obs) each step. So the peers get the same figures, episodes-to-solve included,
on exactly our data. Also timed:
MushroomRL's own one-episode-at-a-time ``Core.evaluate(initial_states=...)`` of its FQI policy on
CLS2's mountain car (``--mushroom-starts`` of the 1000 starts, scaled to 1000 where fewer: the
JSON says which), against our evaluation of our ``trees`` policy of the same size.

Targets (printed with pass/fail): every learner of ours solves mountain car in every seed;
NFQ + q_batch (every learner with a neural regressor and Q-Batch's rule) median episodes to
solve <= 3; best mean test cost <= 27.5 (the limit is 26.97);
later degradation <= 1%; our run solves in fewer episodes than every peer on the same data;
our evaluation time <= 1/10 of MushroomRL's.

Runs split over seeds (``--first-seed``: processes, machines) pool with ``--merge``: their runs
in one JSON, summarised and judged over all the seeds.

    python benchmarks/learners.py --quick                # 2 seeds, 5 episodes
    python benchmarks/learners.py --budget-s 3600        # 5 seeds, 20 episodes; long on 2 cores
    python benchmarks/learners.py --peers-python /tmp/peers-venv/bin/python --jobs 2 --out result.json
    python benchmarks/learners.py --seeds 5 --first-seed 5 --peers --out seeds5-9.json  # on another machine
    python benchmarks/learners.py --merge result.json seeds5-9.json --out seeds0-9.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from brl_mujoco.parallel import JobResult, run_in_processes
from brl_mujoco.summary import finite_or_none as _finite_or_none
from brl_mujoco.summary import quartiles

TASKS = ("brl/MountainCar-v0", "brl/MountainCarStochastic-v0", "brl/CartPoleBalance-v0")
OURS = ("nfq", "nfq-qbatch", "nfq-qbatch-averaged", "nfq-qbatch-large-averaged", "nfq-watkins", "trees")
PEERS = ("mushroom-fqi", "d3rlpy-nfq", "d3rlpy-dqn")
#: Tasks whose learners run as a LEARNERS variant: on the 20 ms cart-pole cycle each learner runs as its
#: ``-cartpole`` entry (gamma 0.98, no hint-to-goal, a decision every 3 cycles; the reasons are at those
#: entries in experiment.py).
TASK_VARIANT = {"brl/CartPoleBalance-v0": "-cartpole"}
#: Episode budgets other than the default 20 (``--episodes`` overrides every task's): NFQ took 16-59
#: episodes to first balance the cart-pole from every start; most runs solve the mountain car within 20.
TASK_EPISODES = {"brl/CartPoleBalance-v0": 60}
PEER_SERVER = Path(__file__).resolve().parent / "peers" / "server.py"
DEFAULT_PEERS_PYTHON = "/tmp/peers-venv/bin/python"
#: Keys of earlier versions' JSON, read by ``--merge`` as the current ones (saved results stay mergeable).
OLD_KEYS = {"solved_episode": "episodes_to_solve"}


# -- statistics ---------------------------------------------------------------------------------
def quantiles(values: list[float | None]) -> dict[str, Any]:
    """Median and interquartile range as JSON; None (never reached) counts as never (`brl_mujoco.summary`)."""
    return quartiles(values).to_json()


def later_degradation(costs: list[float]) -> dict[str, Any]:
    """Largest relative rise of the test cost over the best, among evaluations after the best one.

    Args:
        costs: mean test cost of each evaluation in order (NaN where an episode was not evaluated).
    """
    c = np.asarray(costs, dtype=float)
    ok = np.flatnonzero(np.isfinite(c))
    if len(ok) == 0:
        return {"best_index": None, "max_later_degradation": None, "n_later": 0}
    best = int(ok[np.argmin(c[ok])])  # the first of equal bests, as Experiment keeps it
    later = c[ok[ok > best]]
    worst = float(np.max(later / c[best] - 1.0)) if len(later) else 0.0
    return {"best_index": best, "max_later_degradation": max(worst, 0.0), "n_later": len(later)}


def finite_or_none(values: np.ndarray) -> list[float | None]:
    """`values` as a JSON list, with None for each infinite or NaN entry (strict JSON has neither)."""
    return [_finite_or_none(v) for v in np.asarray(values, dtype=float).ravel()]


# -- our learners -------------------------------------------------------------------------------
class TimedEvaluator:
    """Wraps an `Evaluator`, adding up the wall-clock of its calls."""

    def __init__(self, evaluator: Any):
        self.evaluator, self.seconds, self.calls = evaluator, 0.0, 0

    def __call__(self, policy: Any) -> Any:
        start = time.perf_counter()
        try:
            return self.evaluator(policy)
        finally:
            self.seconds += time.perf_counter() - start
            self.calls += 1

    def close(self) -> None:
        self.evaluator.close()


def learner_config_name(task: str, learner: str) -> str:
    """The `LEARNERS` entry that `learner` runs as on `task` (`TASK_VARIANT`)."""
    return learner + TASK_VARIANT.get(task, "")


def run_ours(task: str, learner: str, seed: int, episodes: int, save_to: str | None) -> dict[str, Any]:
    """One growing-batch run of one of our learners; saves its final batch to `save_to` if given."""
    import torch

    torch.set_num_threads(1)
    from brl_mujoco.agents import GreedyPolicy
    from brl_mujoco.data import save_batch
    from brl_mujoco.experiment import LEARNERS, Experiment, ExperimentConfig

    config = ExperimentConfig(task, LEARNERS[learner_config_name(task, learner)], episodes=episodes, seed=seed)
    exp = Experiment(config)
    timed = TimedEvaluator(exp.evaluator)
    exp.evaluator = timed
    # An acceptance-gated learner explores and learns as without its gate, so the learner's own
    # greedy policy after each episode is the ungated run's: evaluated beside the gated one (untimed).
    # (With a lookahead, the learner's own plans: the exploring ones, which read its own Q.)
    own = exp.fqi.exploring_q_values if hasattr(exp.fqi, "accepted_") else None
    own_costs, own_solved, own_seconds = [], None, 0.0

    def evaluate_own(m: Any) -> None:
        nonlocal own_solved, own_seconds
        t = time.perf_counter()
        result = timed.evaluator(GreedyPolicy(own))
        own_seconds += time.perf_counter() - t
        own_costs.append(result.mean_test_cost)
        if own_solved is None and result.solved:
            own_solved = m.episode

    start = time.perf_counter()
    try:
        metrics = exp.run(on_episode=None if own is None else evaluate_own)
        wall = time.perf_counter() - start - own_seconds
        eval_seconds, eval_calls = timed.seconds, timed.calls
        t = time.perf_counter()
        final = timed.evaluator(GreedyPolicy(exp.fqi))  # once more, to time one evaluation of the final policy
        one_eval = time.perf_counter() - t
        if save_to is not None:
            save_batch(exp.batch, save_to, task_id=task, task_version=int(exp.spec.version),
                       observation_space=exp.env.observation_space, action_space=exp.env.action_space, seed=seed,
                       extra={"learner": learner, "episodes": len(metrics)})  # fmt: skip
        costs = [m.mean_test_cost for m in metrics]
        solved, best = exp.solved_at, exp.best
        accepted = getattr(exp.fqi, "accepted_", None)  # an acceptance-gated learner: per update
        return {
            "task": task, "learner": learner, "seed": seed, "episodes": len(metrics),
            "config": json.loads(config.to_json())["learner"],
            "episodes_to_solve": None if solved is None else solved.episode,
            "solved_interaction_s": None if solved is None else solved.interaction_seconds,
            "best_mean_test_cost": None if best is None else best.mean_test_cost,
            "best_episode": None if best is None else best.episode,
            "best_success_rate": None if best is None else best.success_rate,
            "final_success_rate": metrics[-1].success_rate,
            "final_mean_test_cost": metrics[-1].mean_test_cost,
            **later_degradation(costs),
            "wall_s": wall, "evaluation_wall_s": eval_seconds, "evaluations": eval_calls,
            "learn_and_collect_wall_s": wall - eval_seconds,
            "one_evaluation_wall_s": one_eval, "n_eval_starts": len(final.test_cost),
            "transitions": metrics[-1].transitions,
            "accepted_updates": accepted,
            # per update, the new and the held policy's rollout cost in each of the gate model's members
            # (held null at the first update: no policy held yet)
            "gate_member_scores": None if accepted is None else [
                {"new": finite_or_none(new), "held": finite_or_none(held)} for new, held in exp.fqi.member_scores_],
            "ungated": None if own is None else {  # the learner's own policies: the run without the gate
                "episodes_to_solve": own_solved, "best_mean_test_cost": min(own_costs), **later_degradation(own_costs),
                "mean_test_costs": own_costs},
            "curve": [{"episode": m.episode, "interaction_s": m.interaction_seconds, "mean_test_cost": m.mean_test_cost,
                       "success_rate": m.success_rate, "failure_rate": m.failure_rate} for m in metrics],
            "saved_batch": save_to,
        }  # fmt: skip
    finally:
        exp.close()


#: What `summarize` reads of a finished run (`run_ours`'s record).
SUMMARIZED_RUN_KEYS = ("episodes_to_solve", "solved_interaction_s", "best_mean_test_cost", "best_episode",
                       "best_success_rate", "final_success_rate", "max_later_degradation", "n_later", "wall_s",
                       "one_evaluation_wall_s")  # fmt: skip


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians and IQRs over the seeds of one (task, learner); for a gated one, its ungated run's too."""
    own = [r["ungated"] for r in runs if r.get("ungated")]
    ungated = {} if not own else {"ungated": {
        "episodes_to_solve": quantiles([u["episodes_to_solve"] for u in own]),
        "best_mean_test_cost": quantiles([u["best_mean_test_cost"] for u in own]),
        "max_later_degradation": quantiles([u["max_later_degradation"] for u in own]),
        "worst_later_degradation": max((u["max_later_degradation"] or 0.0) for u in own)}}  # fmt: skip
    return {**ungated,
        "seeds": [r["seed"] for r in runs],
        "solved_seeds": sum(r["episodes_to_solve"] is not None for r in runs),
        "episodes_to_solve": quantiles([r["episodes_to_solve"] for r in runs]),
        "interaction_s_to_solve": quantiles([r["solved_interaction_s"] for r in runs]),
        "best_mean_test_cost": quantiles([r["best_mean_test_cost"] for r in runs]),
        "best_success_rate": quantiles([r["best_success_rate"] for r in runs]),
        "final_success_rate": quantiles([r["final_success_rate"] for r in runs]),
        "max_later_degradation": quantiles([r["max_later_degradation"] for r in runs]),
        "worst_later_degradation": max((r["max_later_degradation"] or 0.0) for r in runs),
        "evaluations_after_best": [r["n_later"] for r in runs],  # 0: the stability check had nothing to check
        "wall_s": quantiles([r["wall_s"] for r in runs]),
        "one_evaluation_wall_s": quantiles([r["one_evaluation_wall_s"] for r in runs]),
        "per_seed": {str(r["seed"]): {k: r[k] for k in ("episodes_to_solve", "solved_interaction_s",
                                                         "best_mean_test_cost", "best_episode", "best_success_rate",
                                                         "final_success_rate", "max_later_degradation", "wall_s")}
                     for r in runs},
    }  # fmt: skip


def report(runs: list[dict[str, Any]], peers: dict[str, Any], configs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The runs in (seed, task, learner) order, their `summarize` per task and learner, the peers and `targets`."""
    runs = sorted(runs, key=lambda r: (r["seed"], r["task"], r["learner"]))
    finished: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in runs:
        if "error" not in r:
            finished.setdefault(r["task"], {}).setdefault(r["learner"], []).append(r)
    summary = {task: {learner: summarize(mine) for learner, mine in by_learner.items()}
               for task, by_learner in finished.items()}  # fmt: skip
    return {"summary": summary, "peers": peers, "targets": targets(summary, peers, configs), "runs": runs}


# -- merging split runs -------------------------------------------------------------------------
def merge(paths: list[str]) -> dict[str, Any]:
    """One result from the JSON of runs split over seeds (``--first-seed``, other processes or machines).

    The runs are pooled and summarised and the targets judged over all their seeds, as one run of
    those seeds would. Refused, naming the file: one that is not this benchmark's JSON, a run in it
    lacking what `summarize` reads, a mode, episode budget or learner config that differs between
    files, a (task, learner, seed) run twice, peers measured for one task in two files.
    """
    results = []
    for path in paths:
        try:
            result = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"--merge: cannot read {path} as JSON: {e}") from None
        missing = {"benchmark", "mode", "episodes", "learner_configs", "peers", "runs"} - set(
            result if isinstance(result, dict) else ())
        if not isinstance(result, dict) or result.get("benchmark") != "learners" or missing:
            raise ValueError(f"--merge: {path} is not the JSON benchmarks/learners.py writes "
                             f"(benchmark 'learners'{', missing ' + ', '.join(sorted(missing)) if missing else ''})")  # fmt: skip
        results.append((path, result))
    first_path, first = results[0]
    episodes: dict[str, int] = {}
    configs: dict[str, dict[str, Any]] = {}
    peers: dict[str, Any] = {}
    peers_from: dict[str, str] = {}
    runs: list[dict[str, Any]] = []
    run_from: dict[tuple[str, str, int], str] = {}
    for path, result in results:
        if result["mode"] != first["mode"]:
            raise ValueError(f"--merge: {path} is a {result['mode']!r} run, {first_path} a {first['mode']!r} one")
        for task, n in result["episodes"].items():
            if episodes.setdefault(task, n) != n:
                raise ValueError(f"--merge: {path} ran {n} episodes on {task}, an earlier file {episodes[task]}")
        for name, config in result["learner_configs"].items():
            if configs.setdefault(name, config) != config:
                raise ValueError(f"--merge: learner {name!r} has another config in {path} than in an earlier file "
                                 "(rerun the seeds with the same code)")  # fmt: skip
        for task, p in result["peers"].items():
            p = {k: _renamed(v) if isinstance(v, dict) else v for k, v in p.items()}  # "ours" and each peer
            if "error" in p:  # kept only where no file has the peers on this task
                if task not in peers_from:
                    peers.setdefault(task, p)
                continue
            if task in peers_from:
                raise ValueError(f"--merge: peers on {task} were measured in both {peers_from[task]} and {path}")
            peers[task], peers_from[task] = p, path
        for r in result["runs"]:
            r = _renamed(r)
            lacking = sorted(({"task", "learner", "seed"} | (set() if "error" in r else set(SUMMARIZED_RUN_KEYS))) - set(r))
            if lacking:
                raise ValueError(f"--merge: a run in {path} lacks {', '.join(lacking)}")
            key = (r["task"], r["learner"], r["seed"])
            if key in run_from:
                raise ValueError(f"--merge: {key} is in both {run_from[key]} and {path}")
            run_from[key] = path
            runs.append(r)
    return {
        "benchmark": "learners", "mode": first["mode"], "seeds": sorted({r["seed"] for r in runs}),
        "episodes": episodes, "learner_configs": configs,
        "merged_from": [{"path": path, "seeds": result.get("seeds"), "machine": result.get("machine"),
                         "wall_s": result.get("wall_s")} for path, result in results],
        **report(runs, peers, configs),
        "skipped_for_budget": [job for _, result in results for job in result.get("skipped_for_budget", [])],
    }  # fmt: skip


def _renamed(record: dict[str, Any]) -> dict[str, Any]:
    """A run's or peer's record with `OLD_KEYS` under their current names (its ``ungated`` part too)."""
    out = {OLD_KEYS.get(k, k): v for k, v in record.items()}
    if isinstance(out.get("ungated"), dict):
        out["ungated"] = {OLD_KEYS.get(k, k): v for k, v in out["ungated"].items()}
    return out


# -- peers --------------------------------------------------------------------------------------
class PeerClient:
    """The peers' Q-function server (``benchmarks/peers/server.py``) in its own interpreter.

    Frames are an 8-byte little-endian length and a ``.npy`` payload (no pickle); commands and
    replies are JSON in 0-d unicode arrays (the server's docstring has the protocol).
    """

    def __init__(self, python: str, log_path: str):
        self._log = open(log_path, "ab")  # noqa: SIM115  (lives as long as the server)
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        self.proc = subprocess.Popen([python, str(PEER_SERVER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self._log, env=env)  # fmt: skip
        self._in: BinaryIO = self.proc.stdin  # type: ignore[assignment]
        self._out: BinaryIO = self.proc.stdout  # type: ignore[assignment]

    def _send(self, array: np.ndarray) -> None:
        import io

        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.asarray(array), allow_pickle=False)
        self._in.write(struct.pack("<Q", buf.tell()))
        self._in.write(buf.getvalue())
        self._in.flush()

    def _recv(self) -> np.ndarray:
        import io

        head = self._out.read(8)
        if len(head) < 8:
            raise RuntimeError(f"peer server exited (code {self.proc.poll()}); see its log {self._log.name}")
        (n,) = struct.unpack("<Q", head)
        return np.lib.format.read_array(io.BytesIO(self._out.read(n)), allow_pickle=False)

    def call(self, request: dict[str, Any], payload: np.ndarray | None = None) -> dict[str, Any]:
        self._send(np.array(json.dumps(request)))
        if payload is not None:
            self._send(payload)
        reply = json.loads(str(self._recv()))
        if not reply.get("ok"):
            raise RuntimeError(f"peer server: {request['cmd']}: {reply.get('error')}")
        return reply

    def q_costs(self, obs: np.ndarray) -> np.ndarray:
        """Q as costs (the server's are rewards) for our cost-minimising `GreedyPolicy`."""
        self._send(np.array(json.dumps({"cmd": "q"})))
        self._send(np.asarray(obs, dtype=np.float64))
        q = self._recv()
        if q.ndim == 0:  # an error reply
            raise RuntimeError(f"peer server: q: {json.loads(str(q)).get('error')}")
        return -q

    def close(self) -> None:
        try:
            self.call({"cmd": "quit"})
        except (RuntimeError, OSError):
            pass
        self.proc.wait(timeout=30)
        self._log.close()


def peer_params(learner: str, quick: bool, episodes: int) -> dict[str, Any]:
    """The peers' settings for a batch of `episodes` episodes (documented in peers/README.md; ours not copied)."""
    from brl_mujoco.experiment import LEARNERS

    if learner == "mushroom-fqi":
        # The policy size of our `trees` learner (read at run time), so evaluation times compare, and
        # as many fitted-Q iterations as that learner has run by episode k of its growing batch: with
        # a fixed 20 (MushroomRL's car-on-hill figure) the value of the goal cannot reach states more
        # than 20 steps from it, and measured here MushroomRL then never solved (best success 0.38).
        trees = LEARNERS["trees"]
        params = {k: v for k, v in trees.regressor_params.items() if k not in ("n_jobs", "random_state")}
        return {"n_iterations": trees.iterations_per_episode * episodes, "trees": {"n_jobs": 1, **params}}
    steps = 1000 if quick else 10000
    config: dict[str, Any] = {"learning_rate": 1e-3, "batch_size": 256}
    if learner == "d3rlpy-dqn":
        config["target_update_interval"] = 500
    return {"n_steps": steps, "config": config, "standardize": True, "threads": 1}


def run_peers(task: str, ours: dict[str, Any], python: str, args: argparse.Namespace, workdir: str,
              ours_trees_eval_s: float | None) -> dict[str, Any]:  # fmt: skip
    """Train every peer on the first k episodes of our saved batch for each k (up to ``args.peer_episodes``);
    evaluate each policy here."""
    from brl_mujoco.agents import GreedyPolicy
    from brl_mujoco.data import load_batch
    from brl_mujoco.evaluate import Evaluator
    from brl_mujoco.experiment import LEARNERS

    batch, header = load_batch(ours["saved_batch"], expect_task_id=task)
    lengths = batch.episode_lengths()
    gamma = LEARNERS[learner_config_name(task, ours["learner"])].gamma
    evaluator = Evaluator(task, seed=ours["seed"])
    period = evaluator.spec.control_period
    client = PeerClient(python, os.path.join(workdir, "peers-server.log"))
    prefixes = min(int(batch.n_episodes), args.peer_episodes or int(batch.n_episodes))
    out: dict[str, Any] = {"batch": {"learner": ours["learner"], "seed": ours["seed"], "episodes": int(batch.n_episodes),
                                     "transitions": len(batch), "sha256_obs": header["arrays"]["obs"]["sha256"]},
                           "prefixes_trained": prefixes}  # fmt: skip
    try:
        out["versions"] = client.call({"cmd": "load", "path": ours["saved_batch"]})["versions"]
        policy = GreedyPolicy(client.q_costs)
        for learner in args.peers:
            rows = []
            for k in range(1, prefixes + 1):
                params = peer_params(learner, args.quick, k)
                reply = client.call({"cmd": "train", "learner": learner, "episodes": k, "gamma": gamma,
                                     "seed": ours["seed"], "params": params})  # fmt: skip
                t = time.perf_counter()
                res = evaluator(policy)
                rows.append({"episode": k, "interaction_s": float(lengths[:k].sum() * period),
                             "train_wall_s": reply["train_seconds"], "evaluation_wall_s": time.perf_counter() - t,
                             "mean_test_cost": res.mean_test_cost, "success_rate": res.success_rate,
                             "solved": res.solved})  # fmt: skip
                print(f"[learners] peer {learner} on {k} episodes: success {res.success_rate:.3f}, "
                      f"cost {res.mean_test_cost:.2f}, trained in {reply['train_seconds']:.1f} s", file=sys.stderr,
                      flush=True)  # fmt: skip
            solved = next((r for r in rows if r["solved"]), None)
            costs = [r["mean_test_cost"] for r in rows]
            deg = later_degradation(costs)
            best = rows[deg["best_index"]]
            entry = {
                "params": params, "episodes_to_solve": None if solved is None else solved["episode"],
                "solved_interaction_s": None if solved is None else solved["interaction_s"],
                "best_mean_test_cost": best["mean_test_cost"], "best_episode": best["episode"],
                "best_success_rate": best["success_rate"], "final_success_rate": rows[-1]["success_rate"],
                "max_later_degradation": deg["max_later_degradation"],
                "train_wall_s_full_batch": rows[-1]["train_wall_s"],
                "train_wall_s_all_prefixes": sum(r["train_wall_s"] for r in rows),
                "evaluation_wall_s_1000_via_server": rows[-1]["evaluation_wall_s"], "curve": rows,
            }  # fmt: skip
            if learner == "mushroom-fqi" and "MountainCar" in task:  # the model trained on the full batch
                n = min(args.mushroom_starts, len(evaluator.start_states))
                m = client.call({"cmd": "mushroom_evaluate", "horizon": int(evaluator.horizon)},
                                evaluator.start_states[:n])  # fmt: skip
                per_1000 = m["seconds"] / m["n_episodes"] * len(evaluator.start_states)
                entry["mushroom_core_evaluate"] = {
                    **m, "starts_measured": n, "seconds_per_all_starts": per_1000,
                    "scaled_from_subset": n < len(evaluator.start_states),
                    "note": "MushroomRL Core.evaluate on peers/mushroom_env.CLS2MountainCar (numpy ODE), one episode "
                            "at a time; test costs there need not match ours exactly (MuJoCo vs numpy RK4)",
                }  # fmt: skip
                if ours_trees_eval_s is not None:
                    entry["mushroom_core_evaluate"]["ours_trees_evaluation_wall_s"] = ours_trees_eval_s
                    entry["mushroom_core_evaluate"]["ratio_ours_over_mushroom"] = ours_trees_eval_s / per_1000
            out[learner] = entry
            # The peers' part runs for about an hour on 2 cores: what is done survives an interruption.
            Path(workdir, "peers-partial.json").write_text(json.dumps(out, indent=2, default=_json_default))
    finally:
        client.close()
        evaluator.close()
    return out


# -- targets ------------------------------------------------------------------------------------
def is_nfq_qbatch(config: dict[str, Any]) -> bool:
    """Whether a learner config (`LearnerConfig` as a dict) is NFQ + q_batch: a neural regressor, Q-Batch's rule."""
    return config.get("regressor") == "neural" and config.get("update_rule") == "q_batch"


def targets(summary: dict[str, Any], peers: dict[str, Any], configs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Pass/fail of issue 3's targets on what was measured (None where it was not measured).

    Args:
        summary: `summarize` per task and learner. peers: `run_peers` per task.
        configs: the learners' configs (`LearnerConfig` as dicts) by `LEARNERS` name; the
            episodes target applies to every NFQ + q_batch learner (`is_nfq_qbatch`).
    """
    mc = summary.get("brl/MountainCar-v0", {})
    out: dict[str, Any] = {}
    if mc:
        out["every_learner_solves_mountain_car"] = {
            name: s["solved_seeds"] == len(s["seeds"]) for name, s in mc.items()}  # fmt: skip
        out["nfq_qbatch_median_episodes_le_3"] = {
            name: {"median": s["episodes_to_solve"]["median"],
                   "pass": s["episodes_to_solve"]["median"] is not None and s["episodes_to_solve"]["median"] <= 3}
            for name, s in mc.items() if is_nfq_qbatch(configs.get(name, {}))}  # fmt: skip
        out["best_mean_test_cost_le_27.5"] = {
            name: {"median": s["best_mean_test_cost"]["median"],
                   "pass": (s["best_mean_test_cost"]["median"] or np.inf) <= 27.5} for name, s in mc.items()}  # fmt: skip
        out["later_degradation_le_1pct"] = {
            name: {"worst": s["worst_later_degradation"], "evaluations_after_best": s["evaluations_after_best"],
                   "pass": s["worst_later_degradation"] <= 0.01 if any(s["evaluations_after_best"]) else None}
            for name, s in mc.items()}  # fmt: skip
    for task, p in peers.items():
        if "error" in p:
            continue
        ours_ep = p["ours"]["episodes_to_solve"]
        peer_eps = {name: p[name]["episodes_to_solve"] for name in PEERS if name in p}
        # A peer that never solved within the prefixes it was trained on is beaten only if we solved within them.
        beaten = [(ours_ep <= p["prefixes_trained"]) if e is None else (ours_ep < e)
                  for e in peer_eps.values()] if ours_ep is not None else [False]  # fmt: skip
        out[f"fewer_episodes_than_every_peer[{task}]"] = {
            "ours": ours_ep, "peers": peer_eps, "peer_prefixes_trained": p["prefixes_trained"], "pass": all(beaten)}  # fmt: skip
        ev = p.get("mushroom-fqi", {}).get("mushroom_core_evaluate", {})
        if "ratio_ours_over_mushroom" in ev:
            out[f"evaluation_le_tenth_of_mushroom[{task}]"] = {"ratio": ev["ratio_ours_over_mushroom"],
                                                                "pass": ev["ratio_ours_over_mushroom"] <= 0.1}  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 seeds, 5 episodes, shorter peer training")
    parser.add_argument("--seeds", type=int, help="number of seeds; default 5, quick 2")
    parser.add_argument("--first-seed", type=int, default=0, help="seeds first..first+n-1 (to split runs across machines)")
    parser.add_argument("--episodes", type=int, help="episodes per run; default 20 (TASK_EPISODES: 60 on the "
                        "cart-pole), quick 5")  # fmt: skip
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--learners", nargs="+", default=list(OURS))
    parser.add_argument("--peers", nargs="*", default=list(PEERS), help="peer learners (none: skip the peers)")
    parser.add_argument("--peer-tasks", nargs="*", default=["brl/MountainCar-v0"])
    parser.add_argument("--batch-learner", default="nfq-qbatch", help="whose final batch (first seed) the peers get")
    parser.add_argument("--peers-python", default=DEFAULT_PEERS_PYTHON, help="the peers' virtualenv's python")
    parser.add_argument("--peer-episodes", type=int, help="train the peers on the first k episodes for k <= this "
                        "only (default: every k; the episodes-to-solve target needs k up to our solve)")  # fmt: skip
    # One episode at a time, MushroomRL needs about 0.2 s a start here: all 1000 would add half an hour.
    parser.add_argument("--mushroom-starts", type=int, default=100,
                        help="starts for MushroomRL's Core.evaluate, its time scaled to all of them (default 100)")  # fmt: skip
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel processes")
    parser.add_argument("--budget-s", type=float, help="start no new run of ours after this many seconds")
    parser.add_argument("--workdir", help="where batches and the peer log go (default: a temporary folder)")
    parser.add_argument("--out", help="also write the JSON here")
    parser.add_argument("--curves", action="store_true", help="keep per-run learning curves in the JSON")
    parser.add_argument("--merge", nargs="+", metavar="JSON", help="run nothing: pool these results of runs split "
                        "over seeds into one (summary and targets over all their seeds); only --out applies")  # fmt: skip
    args = parser.parse_args(argv)
    if args.merge:
        try:
            return emit(merge(args.merge), args.out)
        except ValueError as e:
            parser.error(str(e))
    if args.peer_episodes is not None and args.peer_episodes < 1:
        parser.error(f"--peer-episodes must be at least 1, got {args.peer_episodes}")
    n_seeds = args.seeds or (2 if args.quick else 5)
    budget = {task: args.episodes or (5 if args.quick else TASK_EPISODES.get(task, 20)) for task in args.tasks}
    workdir = args.workdir or tempfile.mkdtemp(prefix="brl-learners-")
    os.makedirs(workdir, exist_ok=True)
    started = time.perf_counter()

    # Seed-major order: with a budget, every (task, learner) gets its first seeds before any its later ones.
    seeds = range(args.first_seed, args.first_seed + n_seeds)
    jobs = [(task, learner, seed) for seed in seeds for task in args.tasks for learner in args.learners]
    runs: list[dict[str, Any]] = []
    skipped: list[list[Any]] = []
    saving = {(t, args.batch_learner, seeds[0]) for t in args.peer_tasks}

    def save_path(job: tuple[str, str, int]) -> str | None:
        return (
            os.path.join(workdir, job[0].replace("/", "_") + f"-{job[1]}-seed{job[2]}.npz") if job in saving else None
        )

    started_jobs: list[tuple[str, str, int]] = []

    def to_run() -> Any:  # read as a worker frees: the budget is checked when a run would start
        for job in jobs:
            if args.budget_s is not None and time.perf_counter() - started > args.budget_s:
                skipped.append(list(job))
                continue
            started_jobs.append(job)
            yield (*job, budget[job[0]], save_path(job))

    def record(done: JobResult[dict[str, Any]]) -> None:
        job = started_jobs[done.index]
        if done.ok:  # one failed run must not lose the others
            r = done.get()
            runs.append(r)
            print(f"[learners] {job}: solved at {r['episodes_to_solve']}, best {r['best_mean_test_cost']}, "
                  f"{r['wall_s']:.0f} s", file=sys.stderr, flush=True)  # fmt: skip
        else:
            runs.append({"task": job[0], "learner": job[1], "seed": job[2],
                         "error": f"{type(done.error).__name__}: {done.error}"})  # fmt: skip

    run_in_processes(run_ours, to_run(), args.jobs, record, unpack=True)

    ok = [r for r in runs if "error" not in r]

    def first_seed_run(task: str, learner: str) -> dict[str, Any] | None:
        return next((r for r in ok if (r["task"], r["learner"], r["seed"]) == (task, learner, seeds[0])), None)

    peers: dict[str, Any] = {}
    for task in args.peer_tasks if args.peers else []:
        ours = first_seed_run(task, args.batch_learner)
        if ours is None:
            peers[task] = {"error": f"no finished {args.batch_learner} seed-{seeds[0]} run on {task} to take the batch from"}
            continue
        if not Path(args.peers_python).exists():
            peers[task] = {"error": f"no peers interpreter at {args.peers_python}; run benchmarks/peers/setup.sh"}
            continue
        trees = first_seed_run(task, "trees")
        try:
            p = run_peers(task, ours, args.peers_python, args, workdir, trees and trees["one_evaluation_wall_s"])
        except Exception as e:  # noqa: BLE001
            p = {"error": f"{type(e).__name__}: {e}"}
        p["ours"] = {k: ours[k] for k in ("learner", "seed", "episodes_to_solve", "solved_interaction_s",
                                          "best_mean_test_cost", "best_success_rate", "max_later_degradation",
                                          "learn_and_collect_wall_s", "one_evaluation_wall_s")}  # fmt: skip
        peers[task] = p

    from brl_mujoco import experiment

    if not args.curves:
        for r in ok:
            r.pop("curve", None)
    configs = {name: dataclasses.asdict(experiment.LEARNERS[name])
               for name in sorted({learner_config_name(t, n) for t in args.tasks for n in args.learners})}  # fmt: skip
    result = {
        "benchmark": "learners", "mode": "quick" if args.quick else "full", "seeds": list(seeds), "episodes": budget,
        "learner_configs": configs,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                    "load_average_at_end": list(os.getloadavg())},
        **report(runs, peers, configs),
        "skipped_for_budget": skipped, "wall_s": time.perf_counter() - started, "workdir": workdir,
    }  # fmt: skip
    return emit(result, args.out)


def emit(result: dict[str, Any], out: str | None) -> dict[str, Any]:
    """Prints `result` as JSON, and writes it to `out` if given."""
    text = json.dumps(result, indent=2, default=_json_default)
    if out:
        Path(out).write_text(text)
    print(text)
    return result


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, tuple):
        return list(x)
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


if __name__ == "__main__":
    main()
