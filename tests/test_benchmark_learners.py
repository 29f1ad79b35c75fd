"""`benchmarks/learners.py --merge`: results of runs split over seeds pooled into one.

The per-run records are made by hand here (a real run of the benchmark takes minutes); what is
tested is the pooling: the seeds' statistics and targets over the union, and the refusals.
"""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

from brl_mujoco.experiment import LEARNERS

_spec = importlib.util.spec_from_file_location(
    "learners_benchmark", Path(__file__).parents[1] / "benchmarks" / "learners.py"
)
learners = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(learners)

TASK = "brl/MountainCar-v0"
CONFIGS = {name: {"regressor": LEARNERS[name].regressor, "update_rule": LEARNERS[name].update_rule}
           for name in ("nfq-qbatch", "trees")}  # fmt: skip


def run(learner: str, seed: int, solved: int | None, costs: list[float]) -> dict:
    """A per-run record as `run_ours` writes it, for a run whose evaluations cost `costs`."""
    best = min(costs)
    return {
        "task": TASK, "learner": learner, "seed": seed, "episodes": len(costs),
        "episodes_to_solve": solved, "solved_interaction_s": None if solved is None else 15.0 * solved,
        "best_mean_test_cost": best, "best_episode": costs.index(best) + 1, "best_success_rate": 1.0,
        "final_success_rate": 1.0, "final_mean_test_cost": costs[-1], **learners.later_degradation(costs),
        "wall_s": 10.0, "one_evaluation_wall_s": 1.0,
    }  # fmt: skip


def result(runs: list[dict], peers: dict | None = None, episodes: int = 3, configs: dict = CONFIGS) -> dict:
    """A benchmark result around `runs`, as `main` writes it."""
    return {"benchmark": "learners", "mode": "full", "seeds": sorted({r["seed"] for r in runs}),
            "episodes": {TASK: episodes}, "learner_configs": configs, "machine": {"cpus": 2},
            "peers": peers or {}, "runs": runs, "skipped_for_budget": [], "wall_s": 30.0}  # fmt: skip


PEERS = {TASK: {"prefixes_trained": 3, "mushroom-fqi": {"episodes_to_solve": None},
                "d3rlpy-nfq": {"episodes_to_solve": 3}, "d3rlpy-dqn": {"episodes_to_solve": 2},
                "ours": {"episodes_to_solve": 1}}}  # fmt: skip


def write(tmp_path: Path, name: str, content: object) -> str:
    """`content` as the file's text if a string, else as JSON."""
    path = tmp_path / name
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return str(path)


def merged(capsys: pytest.CaptureFixture[str], *paths: str) -> dict:
    out = learners.main(["--merge", *paths])
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(out))  # what it printed is what it returned
    return out


def test_merge_pools_the_seeds_of_split_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    first = write(tmp_path, "seeds01.json", result(
        [run("nfq-qbatch", 0, 1, [30.0, 27.0, 27.5]), run("trees", 0, None, [40.0, 35.0, 36.0]),
         run("nfq-qbatch", 1, 5, [90.0, 29.0, 28.0])], PEERS))  # fmt: skip
    second = write(tmp_path, "seed2.json", result(
        [run("nfq-qbatch", 2, 2, [28.0, 27.4, 27.4]), run("trees", 2, 3, [50.0, 29.0, 28.5])]))  # fmt: skip
    out = merged(capsys, first, second)

    assert out["seeds"] == [0, 1, 2]
    assert [(r["seed"], r["learner"]) for r in out["runs"]] == [
        (0, "nfq-qbatch"), (0, "trees"), (1, "nfq-qbatch"), (2, "nfq-qbatch"), (2, "trees")]  # fmt: skip
    qbatch, trees = out["summary"][TASK]["nfq-qbatch"], out["summary"][TASK]["trees"]
    assert qbatch["seeds"] == [0, 1, 2] and trees["seeds"] == [0, 2]
    assert qbatch["episodes_to_solve"]["median"] == 2.0  # of 1, 5, 2: over both files, not either alone
    assert qbatch["best_mean_test_cost"]["median"] == 27.4
    assert trees["episodes_to_solve"]["median"] is None  # one of two seeds never solved
    targets = out["targets"]
    assert targets["every_learner_solves_mountain_car"] == {"nfq-qbatch": True, "trees": False}
    assert targets["nfq_qbatch_median_episodes_le_3"] == {"nfq-qbatch": {"median": 2.0, "pass": True}}  # not trees
    assert targets["later_degradation_le_1pct"]["nfq-qbatch"]["worst"] == pytest.approx(0.5 / 27.0)  # seed 0: 27.5 after 27.0
    assert targets["later_degradation_le_1pct"]["nfq-qbatch"]["pass"] is False
    assert targets[f"fewer_episodes_than_every_peer[{TASK}]"]["pass"] is True  # the peers, from the first file
    assert [m["path"] for m in out["merged_from"]] == [first, second]
    assert merged(capsys, second, first)["summary"] == out["summary"]  # the files' order does not matter


def test_merge_reads_the_old_solved_episode_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def old(record: dict) -> dict:  # as results saved before the key was renamed episodes_to_solve
        return {("solved_episode" if k == "episodes_to_solve" else k): v for k, v in record.items()}

    runs = [run("nfq-qbatch", 0, 1, [30.0, 27.0, 27.5]), run("nfq-qbatch", 1, 5, [90.0, 29.0, 28.0])]
    peers = {TASK: {k: old(v) if isinstance(v, dict) else v for k, v in PEERS[TASK].items()}}
    new = merged(capsys, write(tmp_path, "new.json", result(runs, PEERS)))
    out = merged(capsys, write(tmp_path, "old.json", result([old(r) for r in runs], peers)))
    assert out["summary"] == new["summary"] and out["targets"] == new["targets"]
    assert all("solved_episode" not in r for r in out["runs"])


@pytest.mark.parametrize(
    ("second", "message"),
    [
        (result([run("nfq-qbatch", 0, 2, [29.0])]), r"\('brl/MountainCar-v0', 'nfq-qbatch', 0\) is in both"),
        (result([run("nfq-qbatch", 1, 2, [29.0])], episodes=5), "ran 5 episodes on brl/MountainCar-v0, an earlier file 3"),
        (result([run("nfq-qbatch", 1, 2, [29.0])], configs={**CONFIGS, "trees": {"regressor": "gp"}}),
         "learner 'trees' has another config"),
        (result([run("nfq-qbatch", 1, 2, [29.0])], PEERS), "peers on brl/MountainCar-v0 were measured in both"),
        ({**result([run("nfq-qbatch", 1, 2, [29.0])]), "mode": "quick"}, "is a 'quick' run"),
        ({"benchmark": "model_based", "runs": []}, "is not the JSON benchmarks/learners.py writes"),
        ([1, 2], "is not the JSON benchmarks/learners.py writes"),
        (result([{k: v for k, v in run("trees", 1, 2, [29.0]).items() if k != "best_mean_test_cost"}]),
         "a run in .*second.json lacks best_mean_test_cost"),
        ('{"benchmark": "learners", "runs": [', "cannot read .* as JSON"),
    ],
)  # fmt: skip
def test_merge_refuses_files_that_do_not_pool(tmp_path: Path, capsys: pytest.CaptureFixture[str], second: object,
                                              message: str) -> None:  # fmt: skip
    first = write(tmp_path, "first.json", result([run("nfq-qbatch", 0, 1, [30.0, 27.0, 27.1])], PEERS))
    second_path = write(tmp_path, "second.json", second)
    with pytest.raises(SystemExit) as exit_info:
        learners.main(["--merge", first, second_path])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--merge:" in err
    assert re.search(message, err), err
