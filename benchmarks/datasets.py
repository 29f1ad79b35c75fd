"""The standard offline datasets' catalogue: built, verified and timed, as published.

Builds every task id's datasets at the standard sizes (`brl_mujoco.datasets.build_datasets`)
under ``--data-path`` (default: a new directory, so nothing earlier is reused), verifies them
(`brl_mujoco.datasets.verify_datasets`: every file's size and SHA-256, Minari's own loader, the
recovered environment), and writes the catalogue to ``benchmarks/results/datasets.json``: per
dataset its task, kind, episodes, steps, behaviour score, files with SHA-256, the commit that
built it and its build time; the build's and the verification's wall time; the problems verify
found and the ids or kinds not built (a published catalogue has neither: a test checks it).
`brl docs` renders it into docs/results.md.

With ``--skip-build`` it verifies and records a build already at ``--data-path`` (one made by
`brl datasets build`, whose manifest has the build's wall time).

    python benchmarks/datasets.py [--data-path DIR] [--tasks NAME ...] [--skip-build] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

from brl_mujoco.datasets import KINDS, SIZES, build_datasets, read_manifest, task_ids, verify_datasets
from brl_mujoco.results import provenance, write_result

TITLE = (
    "The standard offline datasets: sizes, behaviour scores and SHA-256, with the build's and verification's wall time"
)
#: What the catalogue keeps of each manifest entry.
ENTRY_KEYS = ("task", "kind", "episodes", "steps", "seed", "behaviour", "behaviour_score", "action_repeat", "standard",
              "files", "build_seconds", "git_commit", "built")  # fmt: skip
#: What it keeps of the build as a whole.
BUILD_KEYS = ("command", "git_commit", "git_dirty", "machine", "built", "build_seconds", "epsilon")


def catalogue(root: Path, verify_seconds: float, problems: list[str]) -> dict[str, Any]:
    """The figures of the build at `root`: its manifest's datasets and build, and the verification."""
    manifest = read_manifest(root)
    datasets = {ds: {k: e.get(k) for k in ENTRY_KEYS} for ds, e in manifest["datasets"].items()}
    missing = sorted({f"{t} {k}" for t in task_ids(None) for k in KINDS}
                     - {f"{e['task']} {e['kind']}" for e in datasets.values()})  # fmt: skip
    return {
        "title": TITLE,
        "build": {k: manifest.get(k) for k in BUILD_KEYS},
        "standard_sizes": SIZES,
        "verify_seconds": verify_seconds,
        "problems": problems,
        "missing": missing,
        "total_bytes": sum(f["bytes"] for e in datasets.values() for f in (e["files"] or {}).values()),
        "datasets": datasets,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=TITLE)
    parser.add_argument("--data-path", default=None, help="Minari root to build in (default: a new temporary one)")
    parser.add_argument("--tasks", nargs="+", default=None, help="task names (with twins) or ids; default every one")
    parser.add_argument("--skip-build", action="store_true", help="verify and record the build at --data-path")
    parser.add_argument("--out", default=None, help="results file (default: benchmarks/results/datasets.json)")
    args = parser.parse_args()
    if args.skip_build and args.data_path is None:
        parser.error("--skip-build needs --data-path (the build to record)")
    root = Path(args.data_path or tempfile.mkdtemp(prefix="brl-datasets-"))
    origin = provenance()
    if not args.skip_build:
        try:
            build_datasets(root, args.tasks, log=lambda line: print(line, flush=True))
        except ValueError as e:
            parser.error(str(e))
    t = time.perf_counter()
    problems = verify_datasets(root)
    figures = catalogue(root, time.perf_counter() - t, problems)
    path = write_result("datasets", figures, out=args.out, origin=origin)
    print(json.dumps({"root": str(root), "datasets": len(figures["datasets"]), "missing": figures["missing"],
                      "problems": problems, "build_seconds": figures["build"]["build_seconds"],
                      "verify_seconds": round(figures["verify_seconds"], 1), "out": str(path)}, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
