"""Offline RL on the standard datasets: our learners and the d3rlpy peers, as normalized scores.

For every dataset that ``brl datasets build`` wrote (`brl_mujoco.datasets`, read from its Minari
root through the manifest) of the tasks asked for:

- our learners (``--learners``, learner files of `brl list`) are built as `brl train` builds them
  (`brl_mujoco.build.build_learner`, seed k) and run ``--iterations`` fitted-Q iterations on the
  dataset's fixed batch (no new episodes), one row per decision of the dataset's decision period;
- the peers (``--peers``: d3rlpy 2.8 NFQ, DQN, DiscreteCQL and DiscreteBCQ in their own
  virtualenv, ``benchmarks/peers/``) are trained in their server on the very same HDF5 file
  (read there with h5py, no brl_mujoco), ``--peer-steps`` gradient steps, seed k, and act with
  their own greedy policy (d3rlpy's ``predict``) every control step;

and each trained policy is scored by `brl_mujoco.score` (0 = the random policy, 100 = the oracle)
on the task's fixed evaluation starts (a twin: noise seed k). The table is the median and
interquartile range over seeds ``0 .. --seeds - 1``, written to ``benchmarks/results/offline.json``
(``--out``) with per-seed scores, costs and training times, and rendered into docs/results.md by
`brl docs`. Rows of datasets not run now are kept from an existing file measured with the same
settings (seeds, iterations, steps, learners), so the tasks can be run one at a time or in
parallel processes; each row names the command that measured it and the SHA-256 of the dataset
file it read (``sha256``, as in the catalogue ``benchmarks/results/datasets.json``), ``wall_seconds``
is the rows' sum.

    python benchmarks/offline.py [--tasks NAME ...] [--kinds KIND ...] [--seeds N] [--learners NAME ...]
        [--peers NAME ...] [--iterations N] [--peer-steps N] [--data-path DIR] [--peers-python PY] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # learners.py (the peers' client) beside this file

TITLE = (
    "Offline RL on the standard datasets: normalized score (0 = random policy, 100 = oracle), median [IQR] over seeds"
)
CLASSIC = ["MountainCar", "PendulumSwingup", "CartPoleBalance", "CartPoleSwingup"]
OURS = ["nfq-qbatch", "trees"]
PEERS = ["d3rlpy-nfq", "d3rlpy-dqn", "d3rlpy-cql", "d3rlpy-bcq"]


def quartiles(values: list[float]) -> dict[str, float]:
    q1, median, q3 = np.percentile(values, [25, 50, 75])
    return {"median": float(median), "q1": float(q1), "q3": float(q3)}


def ours(task: str, batch: Any, action_repeat: int, learner: str, seed: int, iterations: int) -> dict[str, Any]:
    """One of our learners fitted offline on `batch`, scored."""
    import torch

    torch.set_num_threads(1)
    from brl_mujoco.agents import GreedyPolicy
    from brl_mujoco.build import build_learner
    from brl_mujoco.config import ExperimentConfig, load_learner
    from brl_mujoco.envs.registry import get_spec
    from brl_mujoco.score import score

    config = ExperimentConfig(task, load_learner(learner), seed=seed)
    if config.action_repeat != action_repeat:
        raise ValueError(f"{learner} decides every {config.action_repeat} steps on {task}; the dataset every "
                         f"{action_repeat}")  # fmt: skip
    fqi = build_learner(config, get_spec(task)).fqi
    t = time.perf_counter()
    fqi.update(batch.decisions(action_repeat, config.gamma), n_iterations=iterations)
    train = time.perf_counter() - t
    s = score(task, GreedyPolicy(fqi), seed=seed, action_repeat=action_repeat)
    return {
        "score": s.score,
        "mean_test_cost": s.mean_test_cost,
        "success_rate": s.success_rate,
        "train_seconds": train,
    }


def peer_params(learner: str, steps: int) -> dict[str, Any]:
    """The peers' settings (benchmarks/peers/README.md): d3rlpy defaults but the learning rate, batch and steps."""
    config: dict[str, Any] = {"learning_rate": 1e-3, "batch_size": 256}
    if learner != "d3rlpy-nfq":
        config["target_update_interval"] = 500
    return {"n_steps": steps, "config": config, "standardize": True, "threads": 1}


def peer(client: Any, task: str, learner: str, seed: int, steps: int, gamma: float) -> dict[str, Any]:
    """A peer trained in its server on the loaded dataset, acting through the server, scored here."""
    from brl_mujoco.score import score

    reply = client.call({"cmd": "train", "learner": learner, "episodes": 10**9, "gamma": gamma, "seed": seed,
                         "params": peer_params(learner, steps)})  # fmt: skip

    def policy(obs: np.ndarray) -> np.ndarray:
        client._send(np.array(json.dumps({"cmd": "act"})))
        client._send(np.asarray(obs, dtype=np.float64))
        actions = client._recv()
        if actions.ndim == 0:
            raise RuntimeError(f"peer server: act: {json.loads(str(actions)).get('error')}")
        return actions

    s = score(task, policy, seed=seed)
    return {"score": s.score, "mean_test_cost": s.mean_test_cost, "success_rate": s.success_rate,
            "train_seconds": reply["train_seconds"], "n_transitions": reply["n_transitions"]}  # fmt: skip


def main() -> None:
    from brl_mujoco import datasets
    from brl_mujoco.results import provenance, results_dir

    parser = argparse.ArgumentParser(description=TITLE)
    parser.add_argument("--tasks", nargs="+", default=CLASSIC, help="task names (with twins) or ids (default: classic)")
    parser.add_argument("--kinds", nargs="+", default=list(datasets.KINDS), choices=datasets.KINDS)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--learners", nargs="*", default=OURS, help="our learners (learner files)")
    parser.add_argument("--peers", nargs="*", default=PEERS, choices=PEERS)
    parser.add_argument("--iterations", type=int, default=20, help="fitted-Q iterations of our learners")
    parser.add_argument("--peer-steps", type=int, default=5000, help="gradient steps of each peer")
    parser.add_argument("--data-path", default=None, help="the datasets' Minari root (default: Minari's)")
    parser.add_argument("--peers-python", default="/tmp/peers-venv/bin/python")
    parser.add_argument("--out", default=None, help="results file (default: benchmarks/results/offline.json)")
    args = parser.parse_args()
    if args.seeds < 1 or args.iterations < 1 or args.peer_steps < 1:
        parser.error("--seeds, --iterations and --peer-steps must be >= 1")
    from brl_mujoco.config import ExperimentConfig, load_learner
    from brl_mujoco.data.minari_io import _datasets_root, load_minari

    root = _datasets_root(args.data_path)
    manifest = datasets.read_manifest(root)
    problems = datasets.verify_datasets(root, load=False)
    if problems:
        sys.exit("offline.py: the datasets fail `brl datasets verify`:\n" + "\n".join(problems))
    origin = provenance()
    ids = datasets.task_ids(args.tasks)
    settings = {"seeds": args.seeds, "iterations": args.iterations, "peer_steps": args.peer_steps,
                "ours": args.learners, "peers": args.peers}  # fmt: skip
    out = Path(args.out) if args.out else results_dir() / "offline.json"
    planned = {datasets.dataset_id(t, k) for t in ids for k in args.kinds}
    versions = None
    rows: list[dict[str, Any]] = []
    client = None
    if args.peers:
        from learners import PeerClient

        client = PeerClient(args.peers_python, os.path.join(tempfile.gettempdir(), "offline-peers-server.log"))
    try:
        for task in ids:
            for kind in args.kinds:
                ds = datasets.dataset_id(task, kind)
                entry = manifest["datasets"].get(ds)
                if entry is None:
                    sys.exit(
                        f"offline.py: no dataset {ds} in {root / datasets.MANIFEST}; brl datasets build --tasks {task}"
                    )
                batch, header = load_minari(ds, data_path=root)
                repeat = int(header["extra"]["action_repeat"])
                row = {"task": task, "kind": kind, "dataset": ds, "episodes": entry["episodes"], "steps": entry["steps"],
                       "behaviour_score": entry["behaviour_score"],
                       "sha256": entry["files"]["data/main_data.hdf5"]["sha256"], "learners": {}}  # fmt: skip
                row_start = time.perf_counter()
                for learner in args.learners:
                    runs = [ours(task, batch, repeat, learner, seed, args.iterations) for seed in range(args.seeds)]
                    row["learners"][learner] = {**quartiles([r["score"] for r in runs]), "runs": runs}
                    print(f"[offline] {ds} {learner}: {row['learners'][learner]['median']:.1f}", flush=True)
                if client is not None:
                    reply = client.call({"cmd": "load_minari", "path": str(root / ds / "data" / "main_data.hdf5"),
                                         "n_actions": _n_actions(task)})  # fmt: skip
                    versions = reply["versions"]
                    gamma = ExperimentConfig(task, load_learner(OURS[0])).gamma  # our discount per control step
                    for learner in args.peers:
                        runs = [peer(client, task, learner, seed, args.peer_steps, gamma) for seed in range(args.seeds)]
                        row["learners"][learner] = {**quartiles([r["score"] for r in runs]), "runs": runs}
                        print(f"[offline] {ds} {learner}: {row['learners'][learner]['median']:.1f}", flush=True)
                row.update(wall_seconds=time.perf_counter() - row_start, command=origin["command"])
                rows.append(row)
                path = _write(out, rows, planned, settings, versions, manifest, origin)  # after every dataset
    finally:
        if client is not None:
            client.close()
    print(path.read_text(encoding="utf-8"), end="")


def _write(out: Path, rows: list[dict[str, Any]], planned: set[str], settings: dict[str, Any],
           versions: dict[str, str] | None, manifest: dict[str, Any], origin: dict[str, Any]) -> Path:  # fmt: skip
    """The results file: these rows, and the rows of other datasets already there with the same settings.

    Read again at every write, so runs of different tasks at once (one process each) add up in one file.
    """
    from brl_mujoco.datasets import KINDS
    from brl_mujoco.results import write_result

    kept = []
    if out.is_file():
        previous = json.loads(out.read_text(encoding="utf-8"))
        if all(previous.get(k) == v for k, v in settings.items()):
            kept = [r for r in previous["rows"] if r["dataset"] not in planned]
            versions = versions or previous.get("peer_versions")
    order = {k: i for i, k in enumerate(KINDS)}
    every = sorted(kept + rows, key=lambda r: (r["task"], order[r["kind"]]))
    figures = {"title": TITLE, **settings, "peer_versions": versions,
               "datasets_manifest": {k: manifest.get(k) for k in ("command", "git_commit", "built")},
               "wall_seconds": sum(r["wall_seconds"] for r in every), "rows": every}  # fmt: skip
    return write_result("offline", figures, out=out, origin=origin)


def _n_actions(task: str) -> int:
    from brl_mujoco.envs.registry import get_spec

    return get_spec(task).n_actions


if __name__ == "__main__":
    main()
