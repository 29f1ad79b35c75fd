"""Does a sweep on Ray give the same numbers as the local process pool? A slice of the full sweep, run both ways.

The slice: every (task, variant, learner) cell of ``benchmarks/sweeps/full.toml`` with seeds 0 and
1 and a tiny episode budget (``--episodes``, default 2), run once with the local process pool and
once on a private Ray head on loopback (``ray_address="local"``), each with ``--workers`` (default
2), into two temporary folders (``--keep DIR``: into ``DIR/pool`` and ``DIR/ray`` instead, kept).
A run is a pure function of its config, so every cell's ``metrics.csv`` must be the same text in
both folders except its wall-clock column, and its ``result.json`` the same except its wall and
CPU seconds. The figures: cells compared, cells identical, the first differences (cell, file,
what differs, both values), and each runner's wall time with the Ray/pool ratio (both measured
in this run, on this machine). The result goes to ``benchmarks/results/ray_slice.json`` (``--out``:
elsewhere) with its provenance (`brl_mujoco.results.write_result`), and to stdout.

    python benchmarks/ray_slice.py                                    # the slice: all cells, 2 episodes
    python benchmarks/ray_slice.py --episodes 1 --tasks PendulumSwingup  # a quick look
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from brl_mujoco.metrics_file import METRIC_COLUMNS
from brl_mujoco.results import provenance, write_result
from brl_mujoco.sweep import Sweep, load_sweep, read_cell_result, run_sweep, sweeps_dir

TITLE = "A sweep on Ray against the local process pool: a slice of the full sweep (2 seeds, every cell)"
SEEDS = [0, 1]
#: What depends on the machine and its load rather than on the run: left out of the comparison.
WALL_COLUMNS = tuple(c for c in METRIC_COLUMNS if c.startswith("wall"))
WALL_RESULT_KEYS = ("wall_seconds", "cpu_seconds")
MAX_DIFFERENCES = 10  # the first ones listed; all are counted


def slice_sweep(episodes: int, tasks: list[str] | None) -> Sweep:
    """The full sweep with seeds 0 and 1 and `episodes` per run, only `tasks`' cells if given.

    Raises:
        ValueError: a task of `tasks` that is not a task of the full sweep (the message lists them).
    """
    sweep = load_sweep(sweeps_dir() / "full.toml", {"seeds": SEEDS, "episodes": episodes})
    if tasks is None:
        return sweep
    known = list(dict.fromkeys(c.task for c in sweep.cells))
    bad = [t for t in tasks if t not in known]
    if bad:
        raise ValueError(f"--tasks: {bad} not a task of full.toml; allowed: {known}")
    # Filtered here, not through the `tasks` override: the file's per-learner `tasks` keys name tasks it would drop.
    return dataclasses.replace(sweep, cells=tuple(c for c in sweep.cells if c.task in tasks))


def _metrics_text(path: Path) -> list[dict[str, str]] | None:
    """A metrics.csv's rows as the text written (repr: exact), wall-clock columns dropped; None if missing."""
    if not path.is_file():
        return None
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: v for k, v in row.items() if k not in WALL_COLUMNS} for row in csv.DictReader(fh)]


def compare_cell(pool_dir: Path, ray_dir: Path) -> list[dict[str, Any]]:
    """Every difference between one cell's files in the two folders (empty: identical but for wall time)."""
    diffs: list[dict[str, Any]] = []
    results = [read_cell_result(d / "result.json") for d in (pool_dir, ray_dir)]
    if None in results:
        return [{"file": "result.json", "what": "missing or unreadable", "pool": results[0] is not None,
                 "ray": results[1] is not None}]  # fmt: skip
    a, b = ({k: v for k, v in r.items() if k not in WALL_RESULT_KEYS} for r in results)
    for key in sorted(set(a) | set(b)):
        if a.get(key) != b.get(key):
            diffs.append({"file": "result.json", "what": key, "pool": a.get(key), "ray": b.get(key)})
    rows = [_metrics_text(d / "metrics.csv") for d in (pool_dir, ray_dir)]
    if rows[0] is None or rows[1] is None:
        if rows[0] != rows[1]:
            diffs.append({"file": "metrics.csv", "what": "missing", "pool": rows[0] is not None,
                          "ray": rows[1] is not None})  # fmt: skip
    elif len(rows[0]) != len(rows[1]):
        diffs.append({"file": "metrics.csv", "what": "rows", "pool": len(rows[0]), "ray": len(rows[1])})
    else:
        for pool_row, ray_row in zip(*rows):
            for key in pool_row:
                if pool_row[key] != ray_row.get(key):
                    diffs.append({"file": "metrics.csv", "what": f"episode {pool_row.get('episode')}: {key}",
                                  "pool": pool_row[key], "ray": ray_row.get(key)})  # fmt: skip
    return diffs


def run_slice(sweep: Sweep, root: Path, workers: int) -> dict[str, Any]:
    """Run `sweep` into ``root/pool`` (local processes) and ``root/ray`` (a loopback Ray head); compare every cell."""
    runners: dict[str, dict[str, Any]] = {}
    for name, address in (("pool", None), ("ray", "local")):
        start = time.perf_counter()
        report = run_sweep(sweep, root / name, ray_address=address, workers=workers, plots=False)
        runners[name] = {"runner": "local processes" if address is None else "Ray (local head on 127.0.0.1)",
                         "wall_seconds": round(time.perf_counter() - start, 2), "ran": report.ran,
                         "skipped": report.skipped, "failed": report.failed}  # fmt: skip
    differences, identical, failed_both = [], 0, 0
    for cell in sweep.cells:
        diffs = compare_cell(root / "pool" / "runs" / cell.path, root / "ray" / "runs" / cell.path)
        identical += not diffs
        status = read_cell_result(root / "pool" / "runs" / cell.path / "result.json") or {}
        failed_both += not diffs and status.get("status") != "ok"
        differences += [{"cell": cell.path, **d} for d in diffs]
    tasks = list(dict.fromkeys(c.task for c in sweep.cells))
    return {
        "title": TITLE,
        "sweep": "full.toml",
        "seeds": SEEDS,
        "episodes": sorted({c.config.episodes for c in sweep.cells}),
        "tasks": tasks,
        "workers": workers,
        "cells_compared": len(sweep.cells),
        "cells_identical": identical,
        "cells_different": len(sweep.cells) - identical,
        "cells_failed_in_both": failed_both,
        "groups": len({(c.task, c.variant, c.learner) for c in sweep.cells}),
        "differences": len(differences),
        "first_differences": differences[:MAX_DIFFERENCES],
        "ignored": {"metrics.csv": list(WALL_COLUMNS), "result.json": list(WALL_RESULT_KEYS)},
        "runners": runners,
        "ray_over_pool_wall": round(runners["ray"]["wall_seconds"] / max(runners["pool"]["wall_seconds"], 1e-9), 3),
        "same_numbers": identical == len(sweep.cells),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=2, help="episodes per run (default 2)")
    parser.add_argument("--tasks", type=lambda s: [t for t in s.split(",") if t], default=None,
                        help="comma-separated tasks of full.toml (default: all)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=2, help="parallel runs, each way (default 2)")
    parser.add_argument("--keep", type=Path, default=None, help="run into DIR/pool and DIR/ray and keep them")
    parser.add_argument("--out", type=Path, default=None, help="the results file (default: ray_slice.json in "
                        "benchmarks/results/)")  # fmt: skip
    args = parser.parse_args(argv)
    for flag, value in (("--episodes", args.episodes), ("--workers", args.workers)):
        if value < 1:
            parser.error(f"{flag} must be an integer >= 1, got {value}")
    try:
        sweep = slice_sweep(args.episodes, args.tasks)
    except ValueError as e:
        parser.error(str(e))
    origin = provenance()  # the commit the runs start from, not one made while they ran
    if args.keep is not None:
        figures = run_slice(sweep, args.keep, args.workers)
    else:
        with tempfile.TemporaryDirectory(prefix="ray-slice-") as tmp:
            figures = run_slice(sweep, Path(tmp), args.workers)
    path = write_result("ray_slice", figures, out=args.out, origin=origin)
    print(json.dumps({**json.loads(path.read_text(encoding="utf-8")), "file": str(path)}, indent=2))
    return 0 if figures["same_numbers"] else 1


if __name__ == "__main__":
    sys.exit(main())
