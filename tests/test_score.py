"""brl_mujoco.score: the normalized score, its published references, and `brl evaluate --score`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import brl_mujoco
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.envs.spec import fresh_evaluation_starts
from brl_mujoco.evaluate import Evaluator
from brl_mujoco.oracles import oracle_cost
from brl_mujoco.score import normalized_score, read_score_refs, reference_costs, score

TASK = "brl/PendulumSwingup-v0"


def always(action: int):
    return lambda obs: np.full(len(obs), action)


def cost_of(policy, starts=None) -> float:
    evaluator = Evaluator(TASK, start_states=starts)
    try:
        return evaluator(policy).mean_test_cost
    finally:
        evaluator.close()


@pytest.fixture
def refs(tmp_path) -> Path:
    """A references file for TASK alone, with fresh ones (figures of our choosing: the maths is what is tested)."""
    path = tmp_path / "score_refs.json"
    entry = {"random": {"mean_cost": 200.0}, "oracle": {"mean_cost": 25.0},
             "fresh": {"random": {"mean_cost": 190.0}, "oracle": {"mean_cost": 20.0}}}  # fmt: skip
    path.write_text(json.dumps({"tasks": {TASK: entry}}))
    return path


def test_normalized_score_is_0_at_random_and_100_at_the_oracle_and_refuses_a_flat_scale():
    assert normalized_score(200.0, 200.0, 25.0) == 0.0
    assert normalized_score(25.0, 200.0, 25.0) == 100.0
    assert normalized_score(112.5, 200.0, 25.0) == pytest.approx(50.0)
    assert normalized_score(300.0, 200.0, 25.0) < 0
    assert normalized_score(10.0, 200.0, 25.0) > 100
    with pytest.raises(ValueError, match="must exceed the oracle's"):
        normalized_score(10.0, 25.0, 25.0)
    with pytest.raises(ValueError, match="cost must be finite"):
        normalized_score(float("nan"), 200.0, 25.0)


def test_score_is_the_evaluators_cost_on_the_published_scale_fixed_and_fresh(refs):
    policy = always(2)
    s = score(TASK, policy, fresh=12, seed=4, path=refs)
    assert s.task == TASK and s.n_starts == len(get_spec(TASK).evaluation.start_states)
    assert s.mean_test_cost == cost_of(policy)
    assert s.score == pytest.approx(100 * (200 - s.mean_test_cost) / 175)
    fresh_cost = cost_of(policy, fresh_evaluation_starts(get_spec(TASK), 12, 4))
    assert s.fresh_starts == 12 and s.fresh_mean_test_cost == fresh_cost
    assert s.fresh_score == pytest.approx(100 * (190 - fresh_cost) / 170)
    assert brl_mujoco.score is score  # the package exports it
    plain = score("PendulumSwingup", policy, path=refs)  # a name works as well as an id
    assert plain.score == s.score and plain.fresh_score is None and plain.as_dict()["fresh_starts"] is None


def test_a_task_without_references_and_a_task_without_fresh_ones_are_named(refs, tmp_path):
    with pytest.raises(
        ValueError, match=r"no published score references for brl/MountainCar-v0 .*score_refs.py --tasks MountainCar"
    ):
        score("MountainCar", always(0), path=refs)
    data = json.loads(refs.read_text())
    del data["tasks"][TASK]["fresh"]["oracle"]
    refs.write_text(json.dumps(data))
    assert reference_costs(TASK, path=refs) == (200.0, 25.0)
    with pytest.raises(
        ValueError, match="no published oracle reference cost on fresh evaluation starts.*--fresh-oracle"
    ):
        score(TASK, always(0), fresh=5, path=refs)
    with pytest.raises(ValueError, match="fresh must be None or an integer >= 1"):
        score(TASK, always(0), fresh=0, path=refs)
    with pytest.raises(ValueError, match="unknown task 'Nope'"):
        score("Nope", always(0), path=refs)
    bad = tmp_path / "bad.json"
    bad.write_text("[1]")
    with pytest.raises(ValueError, match="bad.json: a score references file needs a 'tasks' table"):
        score(TASK, always(0), path=bad)


def test_the_published_references_cover_every_task_and_match_the_oracles():
    """benchmarks/results/score_refs.json against limits.json: a stale copy of an oracle fails here."""
    published = read_score_refs()
    ids = sorted(t.env_id for t in brl_mujoco.list_tasks())
    assert sorted(published) == ids
    for task in ids:
        random_cost, oracle = reference_costs(task)
        assert oracle == oracle_cost(task), task
        assert random_cost > oracle, task
        fresh = published[task]["fresh"]
        assert fresh["random"]["n_starts"] == fresh["n_starts"] and fresh["random"]["mean_cost"] > 0
        # every task's oracle re-run on the fresh starts too (planners by score_refs.py --fresh-planner)
        assert fresh["oracle"]["n_starts"] == fresh["n_starts"] and fresh["random"]["mean_cost"] > fresh["oracle"]["mean_cost"], task


def test_brl_evaluate_score_prints_the_normalized_score_of_the_runs_policy(pendulum_run, brl_in_process):
    code, out, err = brl_in_process("evaluate", pendulum_run, "--score", "--fresh", "10")
    assert code == 0, err
    printed = json.loads(out)
    random_cost, oracle = reference_costs(TASK)
    assert printed["score"] == pytest.approx(normalized_score(printed["mean_test_cost"], random_cost, oracle))
    assert (printed["random_cost"], printed["oracle_cost"]) == (random_cost, oracle)
    assert printed["fresh_starts"] == 10 and "fresh_score" in printed
    code, out, err = brl_in_process("evaluate", pendulum_run, "--score", "--starts", "3")
    assert code == 2 and out == "" and "leave out --starts" in err
    code, out, err = brl_in_process("evaluate", pendulum_run, "--fresh", "3")  # the fresh-starts check alone
    assert code == 0, err
    printed = json.loads(out)
    assert printed["fresh_starts"] == 3 and "score" not in printed and "fresh_score" not in printed
    assert printed["fresh_over_fixed"] == pytest.approx(printed["fresh_mean_test_cost"] / printed["mean_test_cost"] - 1)
