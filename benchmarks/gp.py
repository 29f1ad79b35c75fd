"""GP-FQI benchmark: learning stability against NFQ, and exact GP vs LocalGP scaling.

(a) Stability (``"stability"``): GP-FQI (the ``gp`` learner file, its kernel's length scales the
task's own) and NFQ (``nfq``) on ``brl/MountainCar-v0`` and ``brl/PendulumSwingup-v0``, the same
learner files on both tasks (`brl_mujoco.config.load_learner`), the same seeds (at least 5) and
budget, in the same run. The greedy policy is evaluated on the task's fixed start states after every FQI update
(every episode); "policy degradation" is an update after which the mean test cost got worse than
after the previous one. Reported per task and learner: the fraction of degrading updates (mean and
per seed), the fraction that lost success rate, episodes to the first solving policy (median), the
best and the final policy's mean test cost and success rate (medians), and wall seconds; and each
seed's figures and test-cost curve (``per_seed``). Runs go to a spawn process pool
(``--workers``), one BLAS thread each.

(b) Scaling (``"scaling"``): fit + predict time of the exact scikit-learn GP vs LocalGPRegressor
as the batch grows. Data: a smooth 4-D function on [-3, 3]^4 with Gaussian noise (std 0.1); 2,000
held-out query points (1,000 with ``--quick``), the same at every size. Both models use the same
kernel with fixed hyperparameters (default: the noise-matched ``C(1) * Matern(1.5, nu=2.5) +
White(0.01)``; any `parse_kernel` spec via ``--kernel``), so only the localisation differs, never
the optimiser. Reported per size: fit, predict and total seconds (best of ``--repeats`` runs; the
exact GP runs once where its predicted time exceeds 10 s), the number of regions and the largest
regional training set. The exact GP is skipped, with the reason recorded, where its n x n kernel
matrix would exceed ``--exact-max-gb`` (default 8 GB) or where the cubic extrapolation of its last
measured time exceeds ``--exact-max-s`` (default 600 s: the issue's 10 minutes). Targets (printed with pass/fail): LocalGP
total time at 50k at most 5x its time at 10k (linear scaling), and at 5k the relative RMSE of
LocalGP vs the exact GP's predictions, RMSE(local - exact) / std(exact), at most 5%.

``--quick``: stability over 5 seeds x 6 episodes; scaling at 1k, 2k, 5k and 10k, the scaling
target checked on 10k vs 2k (the same 5x step). Full: 5 seeds x 15 episodes; 1k to 50k.
``--only stability`` or ``--only scaling`` runs one part.

The result goes to ``benchmarks/results/gp.json`` (``--out``: elsewhere) with its provenance
(`brl_mujoco.results.write_result`), and to stdout.

    python benchmarks/gp.py [--quick] [--only stability|scaling] [--workers 2] [--seeds 5] [--episodes N] [--out PATH]
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import sklearn
from sklearn.gaussian_process import GaussianProcessRegressor
from threadpoolctl import threadpool_info, threadpool_limits

from brl_mujoco.learn.gp import LocalGPRegressor, parse_kernel
from brl_mujoco.parallel import JobResult, run_in_processes
from brl_mujoco.results import write_result
from brl_mujoco.summary import median

TITLE = "GP-FQI against NFQ (policy degradation per update), and exact GP against LocalGP (fit and predict time)"
TASKS = ("brl/MountainCar-v0", "brl/PendulumSwingup-v0")
STABILITY_LEARNERS = ("gp", "nfq")  # learner files

# --------------------------------------------------------------------------- (b) scaling

DEFAULT_KERNEL = (
    "C(1.0, 'fixed') * Matern(length_scale=1.5, length_scale_bounds='fixed', nu=2.5) + WhiteKernel(0.01, 'fixed')"
)
NOISE_STD = 0.1


def smooth_4d(X: np.ndarray) -> np.ndarray:
    """The noise-free target: smooth, with structure on the scale of the kernel's length-scale."""
    return np.sin(X[:, 0]) + np.cos(0.7 * X[:, 1]) * np.sin(0.5 * X[:, 2]) + 0.1 * X[:, 3] ** 2


def sample(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    X = rng.uniform(-3.0, 3.0, size=(n, 4))
    return X, smooth_4d(X) + NOISE_STD * rng.standard_normal(n)


def timed(make: Callable[[], Any], X: np.ndarray, y: np.ndarray, X_test: np.ndarray, repeats: int) -> dict[str, Any]:
    """Fit a fresh model and predict the test set ``repeats`` times; keep the fastest run's times."""
    best: dict[str, Any] = {}
    for _ in range(repeats):
        model = make()
        start = time.perf_counter()
        model.fit(X, y)
        fitted = time.perf_counter()
        prediction = model.predict(X_test)
        done = time.perf_counter()
        if not best or done - start < best["total_s"]:
            best = {"fit_s": fitted - start, "predict_s": done - fitted, "total_s": done - start}
            best["model"], best["prediction"] = model, prediction
    return best


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def scaling(args: argparse.Namespace) -> dict[str, Any]:
    sizes = [1000, 2000, 5000, 10000] if args.quick else [1000, 5000, 10000, 20000, 50000]
    scaling_pair = (2000, 10000) if args.quick else (10000, 50000)
    kernel = parse_kernel(args.kernel)
    rng = np.random.default_rng(args.seed)
    X_test, _ = sample(1000 if args.quick else 2000, rng)
    f_test = smooth_4d(X_test)

    def local() -> LocalGPRegressor:
        return LocalGPRegressor(
            kernel, max_region_size=args.max_region_size, optimizer=None, normalize_y=True, random_state=args.seed
        )

    def exact() -> GaussianProcessRegressor:
        return GaussianProcessRegressor(kernel, optimizer=None, normalize_y=True)

    results: list[dict[str, Any]] = []
    accuracy: dict[str, Any] = {}
    last_exact: tuple[int, float] | None = None
    for n in sizes:
        X, y = sample(n, np.random.default_rng([args.seed, n]))
        row: dict[str, Any] = {"n": n}

        lgp = timed(local, X, y, X_test, args.repeats)
        model = lgp.pop("model")
        local_prediction = lgp.pop("prediction")
        lgp["n_regions"] = len(model.estimators_)
        lgp["largest_region"] = int(model.region_sizes_.max())
        lgp["largest_gp_training_set"] = max(len(gp.X_train_) for gp in model.estimators_)
        row["local_gp"] = lgp

        kernel_gb = n * n * 8 / 1e9
        predicted_s = None if last_exact is None else last_exact[1] * (n / last_exact[0]) ** 3
        if kernel_gb > args.exact_max_gb:
            row["exact_gp"] = {"skipped": f"kernel matrix needs {kernel_gb:.1f} GB > limit {args.exact_max_gb} GB"}
        elif predicted_s is not None and predicted_s > args.exact_max_s:
            row["exact_gp"] = {"skipped": f"cubic extrapolation {predicted_s:.0f} s > time cap {args.exact_max_s} s"}
        else:
            # Repeat the exact GP where it is cheap: one noisy small-n time would skew the extrapolation.
            cheap = predicted_s is None or predicted_s < 10.0
            egp = timed(exact, X, y, X_test, args.repeats if cheap else 1)
            egp.pop("model")
            exact_prediction = egp.pop("prediction")
            row["exact_gp"] = egp
            row["speedup_exact_over_local"] = egp["total_s"] / lgp["total_s"]
            last_exact = (n, egp["total_s"])
            if n == 5000:
                accuracy = {
                    "n": n,
                    "relative_rmse_local_vs_exact": rmse(local_prediction, exact_prediction)
                    / float(np.std(exact_prediction)),
                    "rmse_exact_vs_truth": rmse(exact_prediction, f_test),
                    "rmse_local_vs_truth": rmse(local_prediction, f_test),
                }
                accuracy["rmse_ratio_local_over_exact"] = (
                    accuracy["rmse_local_vs_truth"] / accuracy["rmse_exact_vs_truth"]
                )
        results.append(row)

    times = {row["n"]: row["local_gp"]["total_s"] for row in results}
    small, large = scaling_pair
    ratio = times[large] / times[small]
    targets = {
        f"local_time_{large}_over_{small}": ratio,
        "local_time_ratio_target": 5.0,
        "local_time_ratio_pass": bool(ratio <= 5.0),
    }
    if accuracy:
        targets["relative_rmse_local_vs_exact_5k"] = accuracy["relative_rmse_local_vs_exact"]
        targets["relative_rmse_target"] = 0.05
        targets["relative_rmse_pass"] = bool(accuracy["relative_rmse_local_vs_exact"] <= 0.05)
    return {
        "config": {
            "quick": args.quick,
            "kernel": repr(kernel),
            "noise_std": NOISE_STD,
            "input_dim": 4,
            "n_test": len(X_test),
            "max_region_size": args.max_region_size,
            "n_neighbors_regions": local().n_neighbors_regions,
            "repeats_local": args.repeats,
            "repeats_exact": "repeats where its predicted time is under 10 s, else 1",
            "exact_max_gb": args.exact_max_gb,
            "exact_max_s": args.exact_max_s,
            "seed": args.seed,
        },
        "environment": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "sklearn": sklearn.__version__,
            "machine": platform.machine(),
            "blas_threads": [info["num_threads"] for info in threadpool_info() if info["user_api"] == "blas"],
        },
        "results": results,
        "accuracy_5k": accuracy,
        "targets": targets,
    }


# --------------------------------------------------------------------------- (a) stability


def learning_curve(config_json: str) -> str:
    """Run one experiment, evaluating after every episode; its test-cost curve as JSON (pool task)."""
    from brl_mujoco.experiment import Experiment, ExperimentConfig

    with threadpool_limits(limits=1, user_api="blas"):
        experiment = Experiment(ExperimentConfig.from_json(config_json))
        try:
            metrics = experiment.run()
        finally:
            experiment.close()
    return json.dumps({
        "cost": [m.mean_test_cost for m in metrics],
        "success": [m.success_rate for m in metrics],
        "episodes_to_solve": None if experiment.solved_at is None else experiment.solved_at.episode,
        "wall_s": metrics[-1].wall_seconds,
    })  # fmt: skip


def degradation(cost: list[float], success: list[float]) -> dict[str, float]:
    """Fractions of updates after which the mean test cost rose, and after which success fell."""
    steps = max(len(cost) - 1, 1)
    worse = sum(b > a for a, b in itertools.pairwise(cost))
    lost = sum(b < a for a, b in itertools.pairwise(success))
    return {"cost_worse": worse / steps, "success_lost": lost / steps}


def stability(args: argparse.Namespace) -> dict[str, Any]:
    from brl_mujoco.config import ExperimentConfig, load_learner

    episodes = args.episodes or (6 if args.quick else 15)
    seeds = list(range(args.seeds))
    jobs = [(task, name, seed) for task in TASKS for name in STABILITY_LEARNERS for seed in seeds]
    learners = {name: load_learner(name) for name in STABILITY_LEARNERS}
    configs = [ExperimentConfig(task, learners[name], episodes=episodes, seed=seed).to_json()
               for task, name, seed in jobs]  # fmt: skip
    start = time.perf_counter()

    def progress(r: JobResult[str]) -> None:  # on stderr as each run ends, so a run cut short leaves its figures
        task, name, seed = jobs[r.index]
        print(json.dumps({"task": task, "learner": name, "seed": seed, **json.loads(r.get())}), file=sys.stderr,
              flush=True)  # fmt: skip

    curves = [json.loads(r.get()) for r in run_in_processes(learning_curve, configs, args.workers, progress)]
    results: dict[str, Any] = {}
    for task in TASKS:
        results[task] = {}
        for name in STABILITY_LEARNERS:
            runs = [c for (t, n, _), c in zip(jobs, curves, strict=True) if (t, n) == (task, name)]
            run_seeds = [s for (t, n, s) in jobs if (t, n) == (task, name)]
            fractions = [degradation(r["cost"], r["success"]) for r in runs]
            median_solved = median(r["episodes_to_solve"] for r in runs)
            results[task][name] = {
                "degradation_fraction_mean": statistics.fmean(f["cost_worse"] for f in fractions),
                "degradation_fraction_per_seed": [round(f["cost_worse"], 3) for f in fractions],
                "success_lost_fraction_mean": statistics.fmean(f["success_lost"] for f in fractions),
                "episodes_to_solve_median": None if np.isinf(median_solved) else median_solved,
                "solved_seeds": sum(r["episodes_to_solve"] is not None for r in runs),
                "best_mean_test_cost_median": median(min(r["cost"]) for r in runs),
                "final_mean_test_cost_median": median(r["cost"][-1] for r in runs),
                "final_success_rate_median": median(r["success"][-1] for r in runs),
                "wall_s_per_run_median": median(r["wall_s"] for r in runs),
                "per_seed": {str(seed): {
                    "episodes_to_solve": r["episodes_to_solve"], "degradation_fraction": f["cost_worse"],
                    "success_lost_fraction": f["success_lost"], "best_mean_test_cost": min(r["cost"]),
                    "final_mean_test_cost": r["cost"][-1], "final_success_rate": r["success"][-1],
                    "wall_s": r["wall_s"], "mean_test_cost_curve": r["cost"], "success_rate_curve": r["success"]}
                    for seed, r, f in zip(run_seeds, runs, fractions, strict=True)},
            }  # fmt: skip
    resolved = {n: {t: {"gamma": ExperimentConfig(t, learners[n]).gamma,
                        "action_repeat": ExperimentConfig(t, learners[n]).action_repeat} for t in TASKS}
                for n in STABILITY_LEARNERS}  # fmt: skip
    return {
        "config": {
            "episodes": episodes,
            "seeds": seeds,
            "learners": {n: learners[n].to_dict() for n in STABILITY_LEARNERS},
            "per_task": resolved,  # each learner's discount and decision period per control step
            "workers": args.workers,
        },
        "results": results,
        "wall_s": time.perf_counter() - start,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short version of both parts")
    parser.add_argument("--only", choices=("stability", "scaling"), default=None, help="run one part")
    parser.add_argument("--workers", type=int, default=2, help="processes for the stability runs")
    parser.add_argument("--seeds", type=int, default=5, help="stability seeds (at least 5 for reported figures)")
    parser.add_argument("--episodes", type=int, default=None, help="stability episodes (default 15, quick 6)")
    parser.add_argument("--kernel", default=DEFAULT_KERNEL, help="scaling: parse_kernel spec (keep it fixed)")
    parser.add_argument("--max-region-size", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3, help="scaling: LocalGP runs per size; the fastest counts")
    parser.add_argument("--exact-max-gb", type=float, default=8.0, help="skip exact GP beyond this kernel matrix size")
    parser.add_argument("--exact-max-s", type=float, default=600.0, help="skip exact GP beyond this predicted time")
    parser.add_argument("--blas-threads", type=int, default=None, help="scaling: limit BLAS threads")
    parser.add_argument("--seed", type=int, default=0, help="scaling data seed")
    parser.add_argument("--out", default=None, help="write the results file here instead of benchmarks/results/gp.json")
    args = parser.parse_args()
    report: dict[str, Any] = {"title": TITLE, "quick": args.quick}
    if args.only in (None, "stability"):
        report["stability"] = stability(args)
    if args.only in (None, "scaling"):
        if args.blas_threads is None:
            report["scaling"] = scaling(args)
        else:
            with threadpool_limits(limits=args.blas_threads, user_api="blas"):
                report["scaling"] = scaling(args)
    print(write_result("gp", report, out=args.out).read_text(encoding="utf-8"), end="")


if __name__ == "__main__":
    main()
