"""NFQ fit speed, measured in one run: `NeuralQRegressor.fit` against a minimal torch Rprop loop, and 5 networks at once.

One fit is NFQ's: a 3-20-20-1 tanh network in float64, trained full batch by Rprop for 200
epochs, on 1k, 10k and 30k samples of a smooth function of (position, velocity, force), as
the mountain car's Q-function looks. The peer is the plainest torch loop over the same network,
data, epochs and threads: a `torch.nn.Sequential`, `torch.optim.Rprop` with the same steps, the
mean squared error, backward, step. `fit` adds what NFQ needs around it (input checks and
scaling, the target map, sample weights, the loss curve). Five networks at once is
`NeuralQRegressor.fit_many` on five estimators (five seeds, the same 200 or 1k samples, as an
ensemble of seeds or one network per action would be), against one `fit` and five one after
another, all on one torch thread (NFQ's setting), `fit_many` with one Python thread and with one
per core (it shares the models out among them). The fits are compute-bound past a few hundred
samples, so five at once cost about five fits' CPU time shared among the free cores; stacking
saves per-operation overhead on small fits only.

Each figure is the median of ``--repeats`` runs, the contenders interleaved so that they share the
machine's load; ratios are what to read, and seconds are CPU seconds as well as wall seconds (on a
busy machine a single-threaded computation's CPU time is the steadier of the two).

Targets (the issue's): fit / minimal loop <= 1.3 at every size; five at once / one <= 2.
The result goes to ``benchmarks/results/speed_fit.json`` (``--out``: elsewhere) with its
provenance (`brl_mujoco.results.write_result`), and to stdout.

    python benchmarks/speed_fit.py [--repeats N] [--quick] [--out PATH]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from brl_mujoco.learn.neural import NeuralQRegressor
from brl_mujoco.results import write_result

TITLE = "NFQ fit speed: NeuralQRegressor.fit against a minimal torch Rprop loop, and five networks at once"
#: The issue's targets: the most fit / minimal loop and five at once / one may be.
TARGETS = {"fit_over_minimal_max": 1.3, "five_over_one_max": 2.0}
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


def nfq(seed: int, threads: int) -> NeuralQRegressor:
    return NeuralQRegressor(hidden_layer_sizes=HIDDEN, n_epochs=EPOCHS, random_state=seed, n_threads=threads)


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


def one_fit(sizes: list[int], repeats: int, threads: int) -> dict[str, dict]:
    """`fit` against the minimal loop at each size, on `threads` torch threads."""
    out = {}
    torch.set_num_threads(threads)
    for n in sizes:
        X, y = nfq_data(n)
        times = timed({"minimal_loop": lambda X=X, y=y: minimal_rprop(X, y),
                       "fit": lambda X=X, y=y: nfq(0, threads).fit(X, y)}, repeats)  # fmt: skip
        out[str(n)] = {**times, "fit_over_minimal": ratio(times["fit"], times["minimal_loop"])}
        print(f"one fit, {n} samples: {out[str(n)]}", flush=True)
    return out


def five_at_once(n: int, repeats: int, cores: int) -> dict:
    """`fit_many` of five networks on one thread and on every core, against one `fit` and five one by one.

    All on one torch thread (NFQ's setting): `fit_many`'s ``n_jobs`` Python threads each fit a
    share of the models.
    """
    X, y = nfq_data(n)
    torch.set_num_threads(1)

    def together(jobs: int) -> list[NeuralQRegressor]:
        return NeuralQRegressor.fit_many([nfq(seed, 1) for seed in range(5)], [X] * 5, [y] * 5, n_jobs=jobs)

    jobs = sorted({1, cores})
    times = timed({
        "one": lambda: nfq(0, 1).fit(X, y),
        "five_one_by_one": lambda: [nfq(seed, 1).fit(X, y) for seed in range(5)],
        **{f"five_at_once_{j}_threads": lambda j=j: together(j) for j in jobs},
    }, repeats)  # fmt: skip
    alone = [nfq(seed, 1).fit(X, y).predict(X) for seed in range(5)]
    same = all(np.array_equal(m.predict(X), a) for j in jobs for m, a in zip(together(j), alone, strict=True))
    result = {"samples": n, **times, "five_one_by_one_over_one": ratio(times["five_one_by_one"], times["one"]),
              **{f"five_at_once_{j}_threads_over_one": ratio(times[f"five_at_once_{j}_threads"], times["one"])
                 for j in jobs},
              "predictions_equal_to_each_alone": same}  # fmt: skip
    print(f"five networks, {n} samples: {result}", flush=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per figure (median)")
    parser.add_argument("--quick", action="store_true", help="1k samples only, 3 repeats")
    parser.add_argument("--out", default=None, help="results file (default benchmarks/results/speed_fit.json)")
    args = parser.parse_args()
    repeats = 3 if args.quick else args.repeats
    sizes = [1000] if args.quick else [1000, 10000, 30000]
    cores = os.cpu_count() or 1
    previous = torch.get_num_threads()
    try:
        single = one_fit(sizes, repeats, threads=1)
        five = {str(n): five_at_once(n, repeats, cores) for n in (200, 1000)}
    finally:
        torch.set_num_threads(previous)
    worst_fit = max(r["fit_over_minimal"]["wall"] for r in single.values())
    best_five = {n: min(v["wall"] for k, v in r.items() if k.startswith("five_at_once") and k.endswith("_over_one"))
                 for n, r in five.items()}  # fmt: skip
    figures = {
        "title": TITLE, "mode": "quick" if args.quick else "full", "repeats": repeats, "network": [3, *HIDDEN, 1],
        "epochs": EPOCHS, "dtype": "float64", "torch": torch.__version__, "one_fit_threads": 1, "one_fit": single,
        "five_networks": five,
        "targets": {**TARGETS, "fit_over_minimal_worst": worst_fit, "fit_over_minimal_met": worst_fit <= TARGETS["fit_over_minimal_max"],
                    "five_over_one_best": best_five,
                    "five_over_one_met": {n: r <= TARGETS["five_over_one_max"] for n, r in best_five.items()}},
    }  # fmt: skip
    print(write_result("speed_fit", figures, out=args.out).read_text(encoding="utf-8"), end="")


if __name__ == "__main__":
    main()
