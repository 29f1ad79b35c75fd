"""benchmarks/sb3_rows.py: SB3 DQN and PPO rows for a reproduce table (targets, per-run figures, the file)."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import math
from pathlib import Path

import pytest

from brl_mujoco.sweep import parse_sweep

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "sb3_rows.py"
SWEEP = """
tasks = ["PendulumSwingup"]
variants = ["deterministic"]
seeds = 2
episodes = 4

[learners.trees]
regressor = { n_estimators = 2 }

[learners.gp]
"""


@pytest.fixture(scope="module")
def bench():
    module_spec = importlib.util.spec_from_file_location("sb3_rows_benchmark", SCRIPT)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module


def _row(learner: str, success: float | None, cost: float | None, **extra) -> dict:
    return {"task": "PendulumSwingup", "variant": "deterministic", "learner": learner, "seeds": 2, "ok": 2,
            "failed": 0, "solved": 0, "best_success_rate_median": success, "best_mean_test_cost_median": cost,
            **extra}  # fmt: skip


def _record(rows: list[dict], sweep_text: str = SWEEP) -> dict:
    return {"benchmark": "reproduce", "command": "brl reproduce", "git_commit": "0" * 40, "git_dirty": False,
            "machine": {}, "date": "2026-12-25", "sweep": "tiny.toml",
            "sweep_sha256": hashlib.sha256(sweep_text.encode()).hexdigest(), "rows": rows}  # fmt: skip


def test_the_target_is_the_best_learner_and_the_budget_its_interaction_times_the_factor(bench):
    sweep = parse_sweep(SWEEP, "tiny.toml")
    # A tie on success goes to the lower cost; a row without a success figure is never the reference.
    rows = [_row("trees", 0.9, 50.0), _row("gp", 0.9, 40.0), _row("nfq", None, None)]
    (cell,) = bench.plan(_record(rows), sweep, 2.0)
    assert cell["target_success_rate"] == 0.9 and cell["reference_learner"] == "gp"
    # No interaction_seconds_median: the bound episodes (4) x horizon (200) x control period (0.1 s).
    assert cell["our_interaction_source"] == "budget bound" and cell["our_interaction_seconds"] == pytest.approx(80.0)
    assert cell["budget_steps"] == 1600 and cell["budget_seconds"] == pytest.approx(160.0)
    assert cell["env_id"] == "brl/PendulumSwingup-v0"
    assert cell["seeds"] == [{"seed": 0, "validation_starts": 100}, {"seed": 1, "validation_starts": 100}]
    rows[1]["interaction_seconds_median"] = 12.5  # the measured median wins over the bound
    (cell,) = bench.plan(_record(rows), sweep, 2.0)
    assert cell["our_interaction_source"] == "interaction_seconds_median" and cell["budget_steps"] == 250
    assert bench.evaluation_steps(250, 4) == [62, 125, 188, 250] and bench.evaluation_steps(3, 5) == [1, 2, 3]


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda b, s: b.plan({**_record([_row("gp", 1.0, 1.0)]), "benchmark": "speed"}, s, 1.0),
         "not a `brl reproduce` results file .*allowed: 'reproduce'"),
        (lambda b, s: b.plan({**_record([_row("gp", 1.0, 1.0)]), "rows": []}, s, 1.0), "non-empty 'rows'"),
        (lambda b, s: b.plan(_record([_row("gp", 1.0, 1.0)]), s, 0), "factor must be a finite number > 0"),
        (lambda b, s: b.plan(_record([_row("gp", 1.0, 1.0)]), s, -3.0), "factor must be a finite number > 0"),
        (lambda b, s: b.plan(_record([_row("other", 1.0, 1.0)]), s, 1.0), "no such cells in sweep"),
        (lambda b, s: b.check_algorithms(["DQN", "SAC"]), r"unknown algorithm\(s\) \['SAC'\]; allowed: \['DQN', 'PPO'\]"),
        (lambda b, s: b.evaluation_steps(100, 0), "evals must be an integer >= 1"),
    ],
)  # fmt: skip
def test_bad_input_is_a_clear_error(bench, call, message):
    with pytest.raises(ValueError, match=message):
        call(bench, parse_sweep(SWEEP, "tiny.toml"))


def test_a_results_file_of_another_benchmark_is_refused_by_name(bench, tmp_path):
    path = tmp_path / "speed.json"
    path.write_text(json.dumps({"benchmark": "speed", "rows": []}))
    with pytest.raises(ValueError, match=r"speed\.json: not a `brl reproduce` results file \(benchmark 'speed'"):
        bench.read_reproduce(path)


def _curve(success, validation, cost) -> dict:
    n = len(success)
    return {"steps": [100 * (i + 1) for i in range(n)], "interaction_seconds": [10.0 * (i + 1) for i in range(n)],
            "episodes": [3 * (i + 1) for i in range(n)], "mean_test_cost": cost, "success_rate": success,
            "failure_rate": [0.0] * n, "validation_cost": validation, "validation_success_rate": [0.5] * n,
            "wall_seconds": [float(i) for i in range(n)]}  # fmt: skip


def test_a_run_reduces_to_target_solve_best_by_validation_and_final(bench):
    curve = _curve(success=[0.2, 0.8, 1.0, 0.9], validation=[50.0, 20.0, 20.0, 40.0], cost=[90.0, 60.0, 30.0, 35.0])
    r = bench.reduce_run(curve, 0.8)
    assert r["seconds_to_target"] == 20.0  # the first evaluation at or above the target
    assert (r["seconds_to_solve"], r["episodes_to_solve"]) == (30.0, 9)
    # Best by validation cost, the earlier of equals, and scored on the fixed starts: not the lowest test cost.
    assert (r["best_steps"], r["best_mean_test_cost"], r["best_success_rate"]) == (200, 60.0, 0.8)
    assert (r["final_mean_test_cost"], r["final_success_rate"], r["interaction_seconds"]) == (35.0, 0.9, 40.0)
    never = bench.reduce_run(_curve([0.1, 0.3], [math.nan, math.nan], [80.0, 70.0]), 0.5)
    assert [never[k] for k in ("seconds_to_target", "seconds_to_solve", "episodes_to_solve")] == [None] * 3
    assert never["best_mean_test_cost"] == 70.0  # no validation starts: chosen on the test cost
    assert bench.reduce_run(curve, None)["seconds_to_target"] is None


def test_rows_aggregate_over_seeds_as_the_sweep_does(bench):
    cell = {"task": "PendulumSwingup", "variant": "deterministic", "target_success_rate": 0.8,
            "reference_learner": "gp", "our_interaction_seconds": 80.0, "our_interaction_source": "budget bound",
            "budget_seconds": 160.0}  # fmt: skip
    solved = {**bench.reduce_run(_curve([0.2, 1.0], [5.0, 1.0], [9.0, 1.0]), 0.8), "wall_seconds": 3.0}
    unsolved = {**bench.reduce_run(_curve([0.9, 0.5], [5.0, 9.0], [9.0, 1.0]), 0.8), "wall_seconds": 5.0}
    early = {**bench.reduce_run(_curve([1.0, 1.0], [2.0, 3.0], [4.0, 5.0]), 0.8), "wall_seconds": 4.0}
    row = bench.aggregate_row(cell, "SB3 DQN", [solved, unsolved, None, early])
    assert tuple(row) == bench.ROW_KEYS
    assert (row["seeds"], row["ok"], row["failed"], row["solved"], row["reached_target"]) == (4, 3, 1, 2, 3)
    # Solved at 20 s, 10 s and never (+inf): a quartile that interpolates towards the unsolved run is None.
    assert [row[f"seconds_to_solve_{q}"] for q in ("median", "q25", "q75")] == [20.0, 15.0, None]
    assert (row["episodes_to_solve_median"], row["episodes_to_solve_q25"]) == (6.0, 4.5)
    assert row["seconds_to_target_median"] == 10.0 and row["wall_seconds_median"] == 4.0
    assert row["best_success_rate_median"] == 1.0 and row["best_success_rate_q25"] == pytest.approx(0.95)
    assert row["best_mean_test_cost_median"] == 4.0 and row["final_success_rate_median"] == 1.0
    assert row["interaction_seconds_median"] == 20.0 and row["budget_seconds"] == 160.0


def test_a_tiny_run_writes_rows_and_curves_for_both_algorithms(bench, tmp_path):
    pytest.importorskip("stable_baselines3")
    sweep = SWEEP.replace("seeds = 2", "seeds = 1")
    (tmp_path / "tiny.toml").write_text(sweep)
    source = tmp_path / "reproduce-tiny.json"
    rows = [_row("trees", 0.5, 80.0, interaction_seconds_median=3.0), _row("gp", 0.0, 100.0)]
    source.write_text(json.dumps(_record(rows, sweep)))
    out = tmp_path / "sb3.json"
    # 5 x 3 s at 0.1 s a step: 150 steps, evaluated twice.
    bench.main(["--results", str(source), "--sweep", str(tmp_path / "tiny.toml"), "--factor", "5", "--evals", "2",
                "--workers", "0", "--out", str(out)])  # fmt: skip
    record = json.loads(out.read_text())
    assert record["benchmark"] == "sb3_rows" and record["source"] == "reproduce-tiny.json"
    assert record["sweep"] == "tiny.toml" and record["sweep_matches_source"] and record["factor"] == 5.0
    assert record["dqn_defaults"]["gamma"] == 0.99 and "n_steps" in record["ppo_defaults"]
    assert [r["learner"] for r in record["rows"]] == ["SB3 DQN", "SB3 PPO"]
    for row in record["rows"]:
        assert tuple(row) == bench.ROW_KEYS and row["ok"] == 1 and row["failed"] == 0
        assert row["reference_learner"] == "trees" and row["target_success_rate"] == 0.5
        assert row["budget_seconds"] == pytest.approx(15.0) and row["interaction_seconds_median"] == pytest.approx(15.0)
    for run in record["runs"]:
        assert run["curve"]["steps"] == [75, 150] and run["curve"]["interaction_seconds"] == pytest.approx([7.5, 15.0])
        assert all(0.0 <= s <= 1.0 for s in run["curve"]["success_rate"] + run["curve"]["validation_success_rate"])
