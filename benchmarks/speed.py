"""Speed, measured in one run against references written here: evaluation, fitting, the main job, every learner.

(a) Evaluation: `Evaluator` on the mountain car's 1000 CLS2 evaluation starts against a NumPy
    RK4 of the CLS2 equation written in this file (the car on the hill H(s), 5 ms steps, 10 per
    control step), vectorised over the same starts, with the same policy (push the way the car
    moves) and the same episode ends and test costs; the outcomes of the two are compared too.
(b) Fitting: `NeuralQRegressor.fit` (NFQ's 3-20-20-1 tanh network in float64, full-batch Rprop,
    200 epochs) on 1k, 10k and 30k samples of a smooth cost to go of (position, velocity,
    force) against the plainest torch loop over the same network, data, epochs and threads
    (`torch.nn.Sequential`, `torch.optim.Rprop` with the same steps, MSE, backward, step); and
    five networks at once (`NeuralQRegressor.fit_many`, five seeds on the same 200, 1k or 10k
    samples, one Python thread and one per core) against one `fit` and five one after another,
    all on one torch thread (NFQ's setting), with the floor the cores allow: the largest share
    of the five that one thread fits (3 of 5 on 2 cores), timed alone, against one `fit`.
(c) The README's main job: its first ``brl train`` command, run as a user runs it (a fresh
    process, imports included) into a temporary folder, against (a)'s NumPy evaluation timed
    before each run (the peer that shows a loaded machine; the target is the wall seconds).
(d) Every learner on every task: the CPU (core) and wall seconds of one growing-batch episode
    (collect, refit, evaluate: `Experiment.run_episode`; the evaluation's share apart) at the
    batch it would have at episode 10 and at episode 50, and from the CPU seconds the
    projected core-hours of each shipped sweep (`brl_mujoco.sweep_estimate`,
    which `brl reproduce --estimate` reads from this file). Each point is a fresh `Experiment`
    given k - 1 episodes of uniformly random actions from the task's start distribution
    (seeded), its learner updated on them once with one fitted-Q iteration (a fitted Q for the
    exploring and greedy policies, and for a gate a policy to compare against), then episode k
    and, time allowing, k + 1 run and timed (the median). `Experiment.restore` would replay
    every earlier episode's fits, which costs the whole run. Learners whose configurations
    differ only in name, description and update rule share one timing
    (`brl_mujoco.sweep_estimate.timing_key`); the stochastic twins are timed on their
    deterministic task. The points run in worker processes with one BLAS and torch thread
    each (`brl_mujoco.parallel.run_in_processes`), the shipped sweeps' learners first; a point past
    ``--limit`` CPU seconds is stopped and recorded as such, and points not started within
    ``--budget`` minutes are recorded as left out: the projection names the cells they leave
    without an estimate. Random actions make short episodes where failure comes fast (a
    cart-pole falling) and full-length ones where the goal is far (the mountain car), so a
    run's real batches may be larger or smaller; each point records its transitions. With
    ``--tasks`` only those tasks are timed and the file's points of the other tasks are kept
    (``kept_points_from`` names the run that measured them).

Each (a)-(b) figure is the median of ``--repeats`` runs (3 with ``--quick``), the contenders
interleaved so that they share the machine's load, and (c) the median of 3 runs (1 with ``--quick``); ratios are what to read, and seconds are CPU seconds as well as wall
seconds (on a busy machine a single-threaded computation's CPU time is the steadier of the two).

Targets (the issue's): evaluator / NumPy <= 3; fit / minimal loop <= 1.3 at every size; five at
once / one <= 2; the main job <= 20 s on 2 cores. The result goes to
``benchmarks/results/speed.json`` (``--out``: elsewhere) with its provenance
(`brl_mujoco.results.write_result`), and to stdout; with ``--only`` the sections not run are
kept from the file (each section records its own provenance).

    python benchmarks/speed.py [--only a,b,c,d] [--quick] [--repeats N] [--workers N]
                               [--limit S] [--budget MIN] [--tasks ID,ID] [--out PATH]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shlex
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from brl_mujoco.envs.registry import get_spec, list_tasks
from brl_mujoco.results import provenance, read_results, results_dir, write_result

TITLE = "Speed: the evaluator, NFQ fits, the main job and one episode of every learner, against references"
SECTIONS = ("a", "b", "c", "d")
#: The issue's targets.
TARGETS = {"evaluator_over_numpy_max": 3.0, "fit_over_minimal_max": 1.3, "five_over_one_max": 2.0,
           "main_job_seconds_max": 20.0, "main_job_cores": 2}  # fmt: skip
ROOT = Path(__file__).resolve().parent.parent


def timed(contenders: dict[str, Callable[[], object]], repeats: int) -> dict[str, dict[str, float]]:
    """Median wall and CPU seconds of each contender, the contenders interleaved in every repeat."""
    wall: dict[str, list[float]] = {name: [] for name in contenders}
    cpu: dict[str, list[float]] = {name: [] for name in contenders}
    for _ in range(repeats):
        for name, fn in contenders.items():
            w, c = time.perf_counter(), time.process_time()
            fn()
            wall[name].append(time.perf_counter() - w)
            cpu[name].append(time.process_time() - c)
    return {name: {"wall_s": round(statistics.median(wall[name]), 4), "cpu_s": round(statistics.median(cpu[name]), 4)}
            for name in contenders}  # fmt: skip


def ratio(a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
    return {"wall": round(a["wall_s"] / b["wall_s"], 3), "cpu": round(a["cpu_s"] / b["cpu_s"], 3)}


# -- (a) the evaluator against a NumPy RK4 of the CLS2 mountain car ------------------------------
MOUNTAIN_CAR = "brl/MountainCar-v0"
GRAVITY, RK4_STEP, RK4_STEPS = 9.81, 0.005, 10  # CLS2: RK4 at 5 ms, 10 steps per 0.05 s control period


def cls2_acceleration(s: np.ndarray, v: np.ndarray, force: np.ndarray) -> np.ndarray:
    """d2s/dt2 of a unit mass on the hill H(s) (s^2 + s left of 0, s / sqrt(1 + 5 s^2) right of it)
    under gravity, pushed by a tangential `force`: from the Lagrangian with kinetic energy
    (1 + H'^2) v^2 / 2 and potential g H, ``(1 + H'^2) a = F sqrt(1 + H'^2) - g H' - H' H'' v^2``."""
    left = s < 0
    q = 1 + 5 * s * s
    slope = np.where(left, 2 * s + 1, q**-1.5)
    curvature = np.where(left, 2.0, -15 * s * q**-2.5)
    e = 1 + slope * slope
    return force / np.sqrt(e) - (GRAVITY * slope + slope * curvature * v * v) / e


def numpy_evaluation(starts: np.ndarray, policy: Callable[[np.ndarray], np.ndarray]) -> dict[str, np.ndarray]:
    """The mountain car's evaluation as `Evaluator` runs it, integrated by RK4 in NumPy over every start at once.

    The running episodes decide every control step; the force is held over the RK4 steps of it;
    an episode ends on reaching the goal (s at or past its bound: no step cost), on leaving the
    working set (failure, the failure test cost) or at the evaluation horizon.
    """
    spec = get_spec(MOUNTAIN_CAR)
    forces, goal, edge = spec.actions[:, 0], spec.goal.low[0], spec.working.low[0]
    s, v = starts[:, 0].astype(float), starts[:, 1].astype(float)
    n = len(s)
    active = np.ones(n, dtype=bool)
    cost, steps = np.zeros(n), np.zeros(n, dtype=np.int64)
    success, failure = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    h = RK4_STEP
    for _ in range(spec.evaluation.horizon):
        rows = np.flatnonzero(active)
        if len(rows) == 0:
            break
        x, u = s[rows], v[rows]
        f = forces[np.asarray(policy(np.column_stack([x, u])), dtype=np.int64)]
        for _ in range(RK4_STEPS):
            a1 = cls2_acceleration(x, u, f)
            x2, u2 = x + 0.5 * h * u, u + 0.5 * h * a1
            a2 = cls2_acceleration(x2, u2, f)
            x3, u3 = x + 0.5 * h * u2, u + 0.5 * h * a2
            a3 = cls2_acceleration(x3, u3, f)
            x4, u4 = x + h * u3, u + h * a3
            a4 = cls2_acceleration(x4, u4, f)
            x, u = x + h / 6 * (u + 2 * u2 + 2 * u3 + u4), u + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        s[rows], v[rows] = x, u
        steps[rows] += 1
        reached, fell = x >= goal, x < edge
        cost[rows] += np.where(reached, 0.0, spec.evaluation.step_cost)
        success[rows[reached]], failure[rows[fell]] = True, True
        active[rows[reached | fell]] = False
    cost = np.where(failure, spec.evaluation.failure_cost, cost)
    return {"test_cost": cost, "success": success, "failure": failure, "steps": steps}


def pump(obs: np.ndarray) -> np.ndarray:
    """The policy both evaluations run: push the way the car moves (it pumps energy into the swing)."""
    forces = get_spec(MOUNTAIN_CAR).actions[:, 0]
    return np.where(np.asarray(obs)[:, 1] >= 0, int(forces.argmax()), int(forces.argmin()))


def section_a(repeats: int) -> dict[str, Any]:
    """`Evaluator` against `numpy_evaluation` on the 1000 CLS2 starts."""
    from brl_mujoco.evaluate import Evaluator

    evaluator = Evaluator(MOUNTAIN_CAR)  # built once, as an experiment builds it
    starts = evaluator.start_states
    try:
        ours, ref = evaluator(pump), numpy_evaluation(starts, pump)
        times = timed({"numpy_rk4": lambda: numpy_evaluation(starts, pump), "evaluator": lambda: evaluator(pump)},
                      repeats)  # fmt: skip
    finally:
        evaluator.close()
    steps_apart = np.abs(ours.steps - ref["steps"])
    agreement = {
        "success_rate": {"evaluator": ours.success_rate, "numpy_rk4": float(ref["success"].mean())},
        "mean_test_cost": {"evaluator": ours.mean_test_cost, "numpy_rk4": float(ref["test_cost"].mean())},
        "same_outcome_fraction": float(np.mean((ours.success == ref["success"]) & (ours.failure == ref["failure"]))),
        "steps_apart_max": int(steps_apart.max()), "steps_apart_mean": float(steps_apart.mean()),
    }  # fmt: skip
    worst = ratio(times["evaluator"], times["numpy_rk4"])
    result = {"task": MOUNTAIN_CAR, "starts": len(starts), "repeats": repeats, "policy": "push the way the car moves",
              "rk4": {"step_s": RK4_STEP, "steps_per_control_step": RK4_STEPS}, **times,
              "evaluator_over_numpy": worst, "agreement": agreement,
              "target_met": worst["wall"] <= TARGETS["evaluator_over_numpy_max"]}  # fmt: skip
    print(f"(a) evaluator: {json.dumps(result)}", file=sys.stderr, flush=True)
    return result


# -- (b) NFQ fits against a minimal torch Rprop loop ----------------------------------------------
HIDDEN, EPOCHS = (20, 20), 200


def nfq_data(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """`n` (position, velocity, force) inputs and a smooth cost to go of them."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-1.2, 0.6, n), rng.uniform(-0.07, 0.07, n), rng.choice([-1.0, 0.0, 1.0], n)])
    y = 40 * (0.6 - X[:, 0]) * (1 - 5 * X[:, 1] * X[:, 2]) + 10 * np.sin(3 * X[:, 0])
    return X, y


def minimal_rprop(X: np.ndarray, y: np.ndarray) -> None:
    """The plainest full-batch Rprop loop over NFQ's network (the peer of `fit`)."""
    layers: list[torch.nn.Module] = []
    width = X.shape[1]
    for size in HIDDEN:
        layers += [torch.nn.Linear(width, size, dtype=torch.float64), torch.nn.Tanh()]
        width = size
    net = torch.nn.Sequential(*layers, torch.nn.Linear(width, 1, dtype=torch.float64))
    inputs, targets = torch.tensor(X), torch.tensor(y)
    optimizer = torch.optim.Rprop(net.parameters(), lr=0.1, etas=(0.5, 1.2), step_sizes=(1e-6, 50.0))
    for _ in range(EPOCHS):
        optimizer.zero_grad()
        loss = (net(inputs)[:, 0] - targets).square().mean()
        loss.backward()
        optimizer.step()


def nfq(seed: int, threads: int) -> Any:
    from brl_mujoco.learn.neural import NeuralQRegressor

    return NeuralQRegressor(hidden_layer_sizes=HIDDEN, n_epochs=EPOCHS, random_state=seed, n_threads=threads)


def one_fit(sizes: list[int], repeats: int, threads: int) -> dict[str, dict]:
    """`fit` against the minimal loop at each size, on `threads` torch threads."""
    out = {}
    torch.set_num_threads(threads)
    for n in sizes:
        X, y = nfq_data(n)
        times = timed({"minimal_loop": lambda X=X, y=y: minimal_rprop(X, y),
                       "fit": lambda X=X, y=y: nfq(0, threads).fit(X, y)}, repeats)  # fmt: skip
        out[str(n)] = {**times, "fit_over_minimal": ratio(times["fit"], times["minimal_loop"])}
        print(f"(b) one fit, {n} samples: {out[str(n)]}", file=sys.stderr, flush=True)
    return out


def five_at_once(n: int, repeats: int, cores: int) -> dict:
    """`fit_many` of five networks on one thread and on every core, against one `fit` and five one by one.

    All on one torch thread (NFQ's setting): `fit_many`'s ``n_jobs`` Python threads each fit a
    share of the models. Also timed: the largest of those shares alone on one thread (what one
    core does while the others fit the rest), whose ratio to one fit is the floor of five at
    once on free cores; on a machine busy with other work the threads share cores and the wall
    figures on several threads rise above it, the CPU seconds far less.
    """
    from brl_mujoco.learn.neural import NeuralQRegressor

    X, y = nfq_data(n)
    torch.set_num_threads(1)

    def together(jobs: int) -> list[NeuralQRegressor]:
        return NeuralQRegressor.fit_many([nfq(seed, 1) for seed in range(5)], [X] * 5, [y] * 5, n_jobs=jobs)

    jobs = sorted({1, cores})
    share = -(-5 // cores)  # the largest share of five models among `cores` threads
    times = timed({
        "one": lambda: nfq(0, 1).fit(X, y),
        "five_one_by_one": lambda: [nfq(seed, 1).fit(X, y) for seed in range(5)],
        **{f"five_at_once_{j}_threads": lambda j=j: together(j) for j in jobs},
        "largest_share_alone": lambda: NeuralQRegressor.fit_many([nfq(seed, 1) for seed in range(share)], [X] * share,
                                                                 [y] * share, n_jobs=1),
    }, repeats)  # fmt: skip
    alone = [nfq(seed, 1).fit(X, y).predict(X) for seed in range(5)]
    same = all(np.array_equal(m.predict(X), a) for j in jobs for m, a in zip(together(j), alone, strict=True))
    result = {"samples": n, **times, "five_one_by_one_over_one": ratio(times["five_one_by_one"], times["one"]),
              **{f"five_at_once_{j}_threads_over_one": ratio(times[f"five_at_once_{j}_threads"], times["one"])
                 for j in jobs},
              "largest_share_models": share, "largest_share_over_one": ratio(times["largest_share_alone"], times["one"]),
              "predictions_equal_to_each_alone": same}  # fmt: skip
    print(f"(b) five networks, {n} samples: {result}", file=sys.stderr, flush=True)
    return result


def section_b(repeats: int, quick: bool) -> dict[str, Any]:
    """One NFQ fit against the minimal loop at 1k, 10k and 30k samples (1k with ``--quick``); five at once
    at 200, 1k and 10k samples (200 and 1k with ``--quick``)."""
    cores = os.cpu_count() or 1
    previous = torch.get_num_threads()
    try:
        single = one_fit([1000] if quick else [1000, 10000, 30000], repeats, threads=1)
        five = {str(n): five_at_once(n, repeats, cores) for n in ((200, 1000) if quick else (200, 1000, 10000))}
    finally:
        torch.set_num_threads(previous)
    worst_fit = max(r["fit_over_minimal"]["wall"] for r in single.values())
    best_five = {n: min(v["wall"] for k, v in r.items() if k.startswith("five_at_once") and k.endswith("_over_one"))
                 for n, r in five.items()}  # fmt: skip
    return {"repeats": repeats, "network": [3, *HIDDEN, 1], "epochs": EPOCHS, "dtype": "float64", "torch": torch.__version__,
            "one_fit_threads": 1, "one_fit": single, "five_networks": five,
            "fit_over_minimal_worst": worst_fit, "fit_over_minimal_met": worst_fit <= TARGETS["fit_over_minimal_max"],
            "five_over_one_best": best_five,
            "five_over_one_floor": {n: r["largest_share_over_one"]["cpu"] for n, r in five.items()},
            "five_over_one_met": {n: r <= TARGETS["five_over_one_max"] for n, r in best_five.items()}}  # fmt: skip


# -- (c) the README's main job ----------------------------------------------------------------------
def main_job() -> list[str]:
    """The README's first ``brl train`` command, split into arguments."""
    readme = ROOT / "README.md"
    for line in readme.read_text(encoding="utf-8").splitlines():
        if "brl train " in line:
            return shlex.split(line[line.index("brl train ") :])
    raise SystemExit(f"speed.py: no `brl train` command in {readme}: section (c) times the README's main job")


def section_c(repeats: int) -> dict[str, Any]:
    """Wall (and the child's CPU) seconds of the README's main job, each run into a fresh folder."""
    command = main_job()
    if "--out" not in command[:-1]:
        raise SystemExit(f"speed.py: the README's main job {shlex.join(command)!r} has no --out DIR to redirect")
    brl = shutil.which("brl", path=str(Path(sys.executable).parent)) or shutil.which("brl")
    if brl is None:
        raise SystemExit("speed.py: no `brl` command found (pip install -e . puts it beside this Python)")
    # The peer, timed beside every run: the NumPy evaluation of (a), so that a loaded machine shows in the ratio.
    starts = get_spec(MOUNTAIN_CAR).evaluation.start_states
    wall, cpu, peer = [], [], []
    for _ in range(repeats):
        peer.append(timed({"numpy_rk4": lambda: numpy_evaluation(starts, pump)}, 3)["numpy_rk4"]["wall_s"])
        with tempfile.TemporaryDirectory(prefix="brl-main-job-") as tmp:
            args = list(command)
            args[args.index("--out") + 1] = str(Path(tmp) / "run")
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            start = time.perf_counter()
            done = subprocess.run([brl, *args[1:]], capture_output=True, text=True, check=False)
            wall.append(time.perf_counter() - start)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
            if done.returncode != 0:
                raise SystemExit(f"speed.py: the main job failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
    result = {"command": shlex.join(command), "cores": os.cpu_count(), "runs": repeats,
              "wall_s": round(statistics.median(wall), 3), "cpu_s": round(statistics.median(cpu), 3),
              "wall_s_all": [round(w, 3) for w in wall],
              "numpy_rk4_evaluation_s": round(statistics.median(peer), 4),
              "wall_over_numpy_rk4_evaluation": round(statistics.median(wall) / statistics.median(peer), 1)}  # fmt: skip
    result["target_met"] = result["wall_s"] <= TARGETS["main_job_seconds_max"] if os.cpu_count() == 2 else None
    print(f"(c) main job: {json.dumps(result)}", file=sys.stderr, flush=True)
    return result


# -- (d) one episode of every learner on every task, and the sweeps' projection ----------------------
class _OverLimit(Exception):
    """Raised by the alarm in a point that ran past its limit."""


class _Stopwatch:
    """A callable's total wall and CPU seconds (the evaluation's share of an episode)."""

    def __init__(self, fn: Callable[..., Any]):
        self.fn, self.wall, self.cpu = fn, 0.0, 0.0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        wall, cpu = time.perf_counter(), time.process_time()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.wall += time.perf_counter() - wall
            self.cpu += time.process_time() - cpu


def _over_limit(signum: int, frame: Any) -> None:
    raise _OverLimit


def time_episode(task: str, learner_table: dict[str, Any], episodes: int, limit: float, repeats: int) -> dict:
    """One point of (d), in a worker: episode `episodes` (and the next ones, `repeats` in all) of the learner on `task`.

    CPU seconds are this process's, its threads included (the vector environment's): the core
    time a sweep's cell spends, steadier than wall time on a busy machine. `limit` is in CPU
    seconds of the whole point (batch, warm-up and episodes).

    Returns:
        A plain dict: ``status`` "measured" (``cpu_seconds``, ``evaluate_cpu_seconds`` and their
        ``wall_`` counterparts: medians over the runs), or "over_limit" / "failed" with a
        ``reason``; ``transitions``: the batch's size before the timed episode.
    """
    from brl_mujoco.config import ExperimentConfig, LearnerConfig
    from brl_mujoco.data import collect_episodes
    from brl_mujoco.experiment import EpisodeMetrics, Experiment

    out: dict[str, Any] = {"status": "failed"}
    # Per run: the episode's CPU seconds, its evaluation's, the episode's wall seconds, its evaluation's.
    runs: list[tuple[float, float, float, float]] = []
    start = time.perf_counter()
    signal.signal(signal.SIGPROF, _over_limit)
    signal.setitimer(signal.ITIMER_PROF, limit)
    exp = None
    try:
        config = ExperimentConfig(task, LearnerConfig.from_dict(learner_table), episodes=episodes + repeats, seed=0)
        exp = Experiment(config)
        n_actions = exp.spec.n_actions

        def uniform(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
            return rng.integers(0, n_actions, len(obs))

        batch = collect_episodes(exp.env, uniform, episodes - 1, seed=episodes, action_repeat=config.action_repeat)
        exp.fqi.update(batch.decisions(config.action_repeat, config.gamma), n_iterations=1)
        # Where a run stands after episodes - 1 episodes: its batch, metrics (their count sets the
        # next episode's seed), visit counts and exploration decay, as `Experiment.restore` sets them.
        exp.batch = batch
        nan = float("nan")
        exp.metrics = [EpisodeMetrics(k + 1, 0, 0.0, 0.0, 0.0, nan, nan, nan, 0.0) for k in range(episodes - 1)]
        if exp.counts is not None:
            exp.counts.add(batch.obs, batch.action)
        if hasattr(exp.exploration, "decay"):
            for _ in range(max(0, episodes - 1 - config.learner.random_episodes)):
                exp.exploration.decay()
        out["transitions"] = len(batch)
        out["warm_up_wall_s"] = round(time.perf_counter() - start, 3)
        watch = exp.evaluator = _Stopwatch(exp.evaluator)
        for _ in range(repeats):
            before = watch.cpu, watch.wall
            wall, cpu = time.perf_counter(), time.process_time()
            exp.run_episode(evaluate=True)
            runs.append((time.process_time() - cpu, watch.cpu - before[0], time.perf_counter() - wall,
                         watch.wall - before[1]))  # fmt: skip
    except _OverLimit:
        if not runs:
            out.update(status="over_limit", reason=f"ran past the measuring limit of {limit:g} CPU s")
    except Exception as e:  # noqa: BLE001  (a learner that fails here is reported, the rest go on)
        out.update(reason=f"{type(e).__name__}: {e}")
    finally:
        signal.setitimer(signal.ITIMER_PROF, 0)
        if exp is not None:
            if isinstance(exp.evaluator, _Stopwatch):
                exp.evaluator = exp.evaluator.fn
            exp.close()
    if runs:  # the first run alone where the limit stopped the second
        names = ("cpu_seconds", "evaluate_cpu_seconds", "wall_seconds", "evaluate_wall_seconds")
        out.update(status="measured", runs=len(runs),
                   **{n: round(statistics.median(r[i] for r in runs), 3) for i, n in enumerate(names)})  # fmt: skip
    out["elapsed_wall_s"] = round(time.perf_counter() - start, 3)
    return out


def _pairs() -> list[tuple[str, str, list[str], dict[str, Any]]]:
    """The (task, `timing_key`, learners sharing the timing, learner table) to time, in order.

    First the shipped sweeps' cells (full.toml's, then the others'), each learner on its sweep's
    tasks; then every shipped learner on every deterministic task. A timing's learners are the
    shipped ones with its key, else the sweep labels that have it (``"trees (quick.toml)"``).
    """
    from brl_mujoco.config import shipped_learners
    from brl_mujoco.sweep import load_sweep, sweeps_dir
    from brl_mujoco.sweep_estimate import timing_key

    shipped = shipped_learners()
    names: dict[str, list[str]] = {}
    tables: dict[str, dict[str, Any]] = {}
    for name, learner in shipped.items():
        names.setdefault(timing_key(learner), []).append(name)
        tables.setdefault(timing_key(learner), learner.to_dict())
    shipped_keys = set(names)
    order: dict[tuple[str, str], None] = {}
    for path in sorted(sweeps_dir().glob("*.toml"), key=lambda p: (p.name != "full.toml", p.name)):
        for cell in load_sweep(path).cells:
            key = timing_key(cell.config.learner)
            label = f"{cell.learner} ({path.name})"
            if key not in shipped_keys and label not in names.setdefault(key, []):
                names[key].append(label)
            tables.setdefault(key, cell.config.learner.to_dict())
            order[(get_spec(cell.config.task).env_id(stochastic=False), key)] = None
    for task in (t.env_id for t in list_tasks() if not t.stochastic):
        for key in dict.fromkeys(timing_key(learner) for learner in shipped.values()):
            order[(task, key)] = None
    return [(task, key, names[key], tables[key]) for task, key in order]


def section_d(args: argparse.Namespace) -> dict[str, Any]:
    """Per-episode times of every learner family on every task at two batch sizes, and the sweeps' projection."""
    from brl_mujoco.parallel import run_in_processes
    from brl_mujoco.sweep import load_sweep, sweeps_dir
    from brl_mujoco.sweep_estimate import estimate_sweep, parse_timings, timing_key

    pairs = _pairs()
    if args.tasks:
        pairs = [p for p in pairs if p[0] in args.tasks]
    episodes = (2, 5) if args.quick else (10, 50)
    if args.quick:  # two of quick.toml's learners on the pendulum: the pipeline, not the figures
        quick = {timing_key(c.config.learner) for c in load_sweep(sweeps_dir() / "quick.toml").cells}
        pairs = [p for p in pairs if p[0] == "brl/PendulumSwingup-v0" and p[1] in quick][:2]
    jobs = [(task, key, learners, table, k) for task, key, learners, table in pairs for k in episodes]
    deadline = time.monotonic() + args.budget * 60
    handed: list[int] = []

    def until_deadline() -> Iterator[tuple]:
        for i, (task, _, _, table, k) in enumerate(jobs):
            if time.monotonic() > deadline:
                return
            handed.append(i)
            yield task, table, k, args.limit, 1 if args.quick else 2

    def report(r: Any) -> None:
        task, _, learners, _, k = jobs[handed[r.index]]
        value = r.value if r.ok else {"status": "failed", "reason": f"worker lost: {r.error}"}
        print(f"(d) {task} {learners[0]} at episode {k}: {json.dumps(value)}", file=sys.stderr, flush=True)

    results = run_in_processes(time_episode, until_deadline(), args.workers, report, unpack=True, threads=1)
    measured = {handed[r.index]: (r.value if r.ok else {"status": "failed", "reason": f"worker lost: {r.error}"})
                for r in results}  # fmt: skip
    points = []
    for i, (task, key, learners, _, k) in enumerate(jobs):
        value = measured.get(i, {"status": "left_out", "reason": f"not started within the {args.budget:g} min budget"})
        points.append({"task": task, "learner": learners[0], "learners": learners, "learner_key": key,
                       "episodes": k, **value})  # fmt: skip
    section = {"episodes": list(episodes), "limit_s": args.limit, "budget_min": args.budget, "workers": args.workers,
               "blas_torch_threads_per_worker": 1, "points": points}  # fmt: skip
    if args.tasks and isinstance(args.previous_d, dict):  # the other tasks' points of the last run, kept as they were
        kept = [p for p in args.previous_d.get("points", []) if p.get("task") not in args.tasks]
        section["points"] = kept + points
        section["tasks_measured"] = sorted(args.tasks)
        section["kept_points_from"] = args.previous_d.get("provenance")
    timings = parse_timings({"d": section}, "this run")
    try:
        previous = read_results()
    except ValueError as e:  # a malformed results file costs the comparison, not the measurements
        print(f"(d) no last sweep runs to compare with: {e}", file=sys.stderr)
        previous = {}
    projection: dict[str, Any] = {}
    for path in sorted(sweeps_dir().glob("*.toml")):
        try:
            estimate = estimate_sweep(path, timings, workers=args.workers).to_dict()
        except ValueError as e:  # a sweep file that no longer parses: said, and the points are kept
            projection[path.name] = {"error": str(e)}
            continue
        estimate.pop("timings")
        estimate["sweep"] = path.name
        last = previous.get(f"reproduce-{path.stem}")
        if last is not None and last.get("sweep_sha256") == _sha256(path):
            estimate["last_run"] = {"wall_seconds": last.get("wall_seconds"), "date": last.get("date"),
                                    "cpus": last.get("machine", {}).get("cpus")}  # fmt: skip
        projection[path.name] = estimate
    section["projection"] = projection
    return section


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_text(encoding="utf-8").encode()).hexdigest()


# -- the run ------------------------------------------------------------------------------------------
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=",".join(SECTIONS), help="sections to run, e.g. a,b (default: all)")
    parser.add_argument("--quick", action="store_true", help="a fast check: small sizes, few repeats and points")
    parser.add_argument("--repeats", type=int, default=5, help="runs per (a)-(b) figure, median; (c): 3 (default 5)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="(d) processes (default 2)")
    parser.add_argument(
        "--limit", type=float, default=None, help="(d) CPU seconds a point may take (default 150; quick 60)"
    )
    parser.add_argument(
        "--budget", type=float, default=None, help="(d) minutes to start points in (default 30; quick 3)"
    )
    parser.add_argument("--out", default=None, help="results file (default benchmarks/results/speed.json)")
    parser.add_argument("--tasks", default="", help="(d) only these deterministic task ids, comma-separated; the "
                        "results file's points of the other tasks are kept (default: every task)")  # fmt: skip
    args = parser.parse_args()
    args.tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    known = [t.env_id for t in list_tasks() if not t.stochastic]
    if [t for t in args.tasks if t not in known]:
        parser.error(f"--tasks {args.tasks}: unknown id(s) {[t for t in args.tasks if t not in known]}; allowed: {known}")
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    bad = [s for s in only if s not in SECTIONS]
    if bad or not only:
        parser.error(f"--only {args.only!r}: unknown section(s) {bad}; allowed: {', '.join(SECTIONS)}")
    for name, value in (("repeats", args.repeats), ("workers", args.workers)):
        if value < 1:
            parser.error(f"--{name} must be >= 1, got {value}")
    args.limit = args.limit if args.limit is not None else 60.0 if args.quick else 150.0
    args.budget = args.budget if args.budget is not None else 3.0 if args.quick else 30.0
    if args.limit <= 0 or args.budget <= 0:
        parser.error(f"--limit and --budget must be > 0, got {args.limit} and {args.budget}")
    repeats = 3 if args.quick else args.repeats
    out = Path(args.out) if args.out is not None else results_dir() / "speed.json"
    try:  # (d) with --tasks keeps the other tasks' points of the file's section d
        args.previous_d = json.loads(out.read_text(encoding="utf-8")).get("d") if out.is_file() else None
    except ValueError:
        args.previous_d = None
    runners = {"a": lambda: section_a(repeats), "b": lambda: section_b(repeats, args.quick),
               "c": lambda: section_c(1 if args.quick else 3), "d": lambda: section_d(args)}  # fmt: skip
    measured, failed = {}, []
    for name in only:
        origin, mode = provenance(), "quick" if args.quick else "full"
        try:
            measured[name] = {"mode": mode, **runners[name](), "provenance": origin}
        except (Exception, SystemExit) as e:  # noqa: BLE001  (one section's failure is recorded, the others kept)
            print(f"speed.py: section ({name}) failed: {e}", file=sys.stderr)
            measured[name] = {"mode": mode, "error": f"{type(e).__name__}: {e}", "provenance": origin}
            failed.append(name)
    kept = {}
    if out.is_file():  # the sections this run did not remeasure (read now: another run may have written them)
        try:
            kept = {s: v for s, v in json.loads(out.read_text(encoding="utf-8")).items() if s in SECTIONS}
        except ValueError:
            print(f"speed.py: {out} is not JSON; its sections are not kept", file=sys.stderr)
    figures = {"title": TITLE, "targets": TARGETS, **{s: measured.get(s, kept.get(s)) for s in SECTIONS
                                                      if s in measured or s in kept}}  # fmt: skip
    print(write_result("speed", figures, out=out).read_text(encoding="utf-8"), end="")
    if failed:
        sys.exit(f"speed.py: section(s) {', '.join(failed)} failed; their errors are in {out}")


if __name__ == "__main__":
    main()
