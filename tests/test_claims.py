"""The thesis's claims: each verdict follows from the table's figures by the rule brl_mujoco.claims states."""

from __future__ import annotations

import math

import pytest

from brl_mujoco.claims import CLAIMS, thesis_claims
from brl_mujoco.sweep_report import relapse


def row(task: str, learner: str, *, solve: float | None = None, seconds: float | None = None, relapse: float = 0.0,
        success: float = 1.0, cost: float = 50.0, variant: str = "deterministic", ok: int = 3) -> dict:  # fmt: skip
    return {"task": task, "variant": variant, "learner": learner, "seeds": 3, "ok": ok, "failed": 3 - ok, "solved": 0,
            "episodes_to_solve_median": solve, "seconds_to_solve_median": seconds, "relapse_median": relapse,
            "best_success_rate_median": success, "best_mean_test_cost_median": cost}  # fmt: skip


LIMITS = {"brl/RobotRotate-v0": {"hand_coded": {"mean_cost": 74.0, "success_rate": 1.0}},
          "brl/RobotDribble-v0": {"hand_coded": {"mean_cost": 135.0, "success_rate": 1.0}}}  # fmt: skip


def verdicts(rows: list[dict]) -> dict[str, str]:
    return {v.key: v.verdict for v in thesis_claims(rows, LIMITS)}


def test_an_empty_or_unsolved_table_shows_nothing():
    assert verdicts([]) == dict.fromkeys(CLAIMS, "not shown")
    unsolved = [row("MountainCar", n) for n in ("nfq-qbatch", "nfq", "nfq-watkins", "model-based-gp", "trees")]
    assert verdicts(unsolved)["qbatch_fewer_episodes"] == "not shown"  # nobody solved: no episode count to compare
    assert verdicts(unsolved)["model_saves_interaction"] == "not shown"


def test_qbatch_must_beat_both_rivals_on_most_task_variants():
    mc = [row("MountainCar", "nfq-qbatch", solve=4), row("MountainCar", "nfq", solve=9), row("MountainCar", "nfq-watkins")]
    assert verdicts(mc)["qbatch_fewer_episodes"] == "holds"  # Watkins unsolved: infinitely slow
    tie = [row("PendulumSwingup", "nfq-qbatch", solve=9), row("PendulumSwingup", "nfq", solve=9),
           row("PendulumSwingup", "nfq-watkins", solve=12)]  # fmt: skip
    assert verdicts(mc + tie)["qbatch_fewer_episodes"] == "does not hold"  # 1 of 2: not more than half
    (v,) = [v for v in thesis_claims(mc + tie, LIMITS) if v.key == "qbatch_fewer_episodes"]
    assert v.evidence[0] == "wins 1 of the 2 task-variants that count"
    assert "MountainCar (deterministic): episodes to solve, Q-Batch 4.0, Q-learning 9.0, Watkins unsolved" in v.evidence[1]


def test_gp_stability_compares_late_relapse_with_nfq_else_nfq_qbatch():
    rows = [row("PendulumSwingup", "gp", relapse=0.05), row("PendulumSwingup", "nfq-qbatch", relapse=0.4)]
    assert verdicts(rows)["gp_more_stable"] == "holds"
    rows.append(row("PendulumSwingup", "nfq", relapse=0.01))  # plain NFQ is the comparison where it ran
    assert verdicts(rows)["gp_more_stable"] == "does not hold"
    failing = [row("CartPoleBalance", "gp", relapse=0.0, success=0.0), row("CartPoleBalance", "nfq", relapse=0.3,
                                                                            success=0.0)]  # fmt: skip
    assert verdicts(failing)["gp_more_stable"] == "not shown"  # neither ever succeeded: no stability to compare


def test_model_learning_compares_interaction_to_solve_with_extra_trees():
    rows = [row("CartPoleSwingup", "model-based-gp", seconds=40.0), row("CartPoleSwingup", "trees")]
    assert verdicts(rows)["model_saves_interaction"] == "holds"
    rows += [row("CartPoleBalance", "model-based-gp", seconds=90.0), row("CartPoleBalance", "trees", seconds=30.0),
             row("PendulumSwingup", "model-based-gp", seconds=60.0), row("PendulumSwingup", "trees", seconds=20.0)]
    assert verdicts(rows)["model_saves_interaction"] == "does not hold"


@pytest.mark.parametrize(("success", "cost", "expected"), [(1.0, 70.0, "holds"), (1.0, 74.0, "does not hold"),
                                                           (0.9, 60.0, "does not hold")])  # fmt: skip
def test_a_learner_must_match_the_hand_coded_success_and_be_faster_on_every_robot_task(success, cost, expected):
    rows = [row("RobotRotate", "trees", success=success, cost=cost), row("RobotRotate", "nfq", success=0.5, cost=40.0),
            row("MountainCar", "trees", success=1.0, cost=20.0)]  # fmt: skip
    assert verdicts(rows)["learned_beats_hand_coded"] == expected
    rows.append(row("RobotDribble", "trees", success=1.0, cost=140.0))  # one robot task lost: not every one
    assert verdicts(rows)["learned_beats_hand_coded"] == ("does not hold" if expected == "holds" else expected)


def test_relapse_is_how_far_late_evaluations_sit_above_the_best_so_far():
    def curve(costs):
        return [{"mean_test_cost": c} for c in costs]

    assert relapse(curve([100.0, 50.0, 40.0, 40.0])) == 0.0  # keeps improving
    assert relapse(curve([100.0, 40.0, 80.0, 60.0])) == pytest.approx((1.0 + 0.5) / 2)  # second half vs best 40
    assert relapse(curve([math.nan, 30.0, math.nan, 60.0, 30.0])) == pytest.approx((1.0 + 0.0) / 2)  # unevaluated skipped
    assert math.isnan(relapse(curve([math.nan])))
