"""The thesis's qualitative claims, each with a verdict computed from a results table.

The claims (Cunha 2015) and the rule that decides each, over the table's task-variants (one
task, deterministic or stochastic):

1. *Q-Batch learns in fewer episodes than Q-learning and Watkins's Q(lambda)*: ``nfq-qbatch``
   against ``nfq`` and ``nfq-watkins``. A task-variant counts where all three ran and at least
   one solved in more than half its runs; Q-Batch wins it when its median episodes to solve is
   lower than both others' (an unsolved median is infinitely slow).
2. *GP-FQI is more stable than NFQ*: ``gp`` against ``nfq`` (else ``nfq-qbatch``) by the median late relapse
   (`brl_mujoco.sweep_report.relapse`: how far a run's evaluated policies fall back above the
   best it had reached, over the second half of the run). A task-variant counts where both ran and
   one of them reached a median success rate above 0 (a policy that never succeeds has nothing to
   lose); GP-FQI wins it when its median relapse is lower.
3. *Model learning saves real interaction*: ``model-based-gp`` against ``trees``, its
   model-free Extra-Trees FQI, by the median interaction seconds to solve, where at least one
   of the two solved in more than half its runs.
4. *Learned controllers beat hand-coded ones on the robot*: on each robot task-variant, some
   learner's reported policy has a median success rate at least the hand-coded controller's
   and a lower median mean test cost (the mean time to the goal, in steps, where every start
   succeeds), against the hand-coded controller on the same evaluation starts
   (``benchmarks/results/limits.json``'s ``hand_coded``).

A claim *holds* when its side wins more than half the task-variants that count (for 4: every
robot task-variant), *does not hold* otherwise, and is *not shown* where no task-variant counts
(the learners or tasks are missing from the table, or nothing solved).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["CLAIMS", "Claim", "Verdict", "thesis_claims"]

HOLDS, DOES_NOT_HOLD, NOT_SHOWN = "holds", "does not hold", "not shown"
#: NFQ in claim 2: plain NFQ where the table has it, else NFQ with Q-Batch.
NFQ_LEARNERS = ("nfq", "nfq-qbatch")

#: The claims in the thesis's words, by key.
CLAIMS = {
    "qbatch_fewer_episodes": "Q-Batch learns in fewer episodes than Q-learning and Watkins's Q(lambda)",
    "gp_more_stable": "GP-FQI is more stable than NFQ",
    "model_saves_interaction": "Model learning saves real interaction",
    "learned_beats_hand_coded": "Learned controllers beat hand-coded ones on the robot",
}


@dataclass(frozen=True)
class Verdict:
    """One claim's verdict and the figures behind it (a line per task-variant that counted)."""

    key: str
    claim: str
    verdict: str
    evidence: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"key": self.key, "claim": self.claim, "verdict": self.verdict, "evidence": list(self.evidence)}


#: The table by task-variant, then by learner: ``{(task, variant): {learner: row}}``.
Table = Mapping[tuple[str, str], Mapping[str, Mapping[str, Any]]]
#: A claim's rule: the table and the limits file's tasks to its verdict.
Claim = Callable[[Table, Mapping[str, Any]], Verdict]


def _value(row: Mapping[str, Any] | None, key: str, unreached: float = math.inf) -> float:
    """A row's median of `key`: None is `unreached` (unsolved: +inf), a missing row or figure NaN."""
    if row is None or not row.get("ok") or f"{key}_median" not in row:
        return math.nan
    v = row[f"{key}_median"]
    return unreached if v is None else float(v)


def _show(x: float, digits: int = 1) -> str:
    return "n/a" if math.isnan(x) else "unsolved" if math.isinf(x) else f"{x:.{digits}f}"


def _verdict(key: str, wins: int, counted: int, evidence: list[str], *, every: bool = False) -> Verdict:
    if counted == 0:
        return Verdict(key, CLAIMS[key], NOT_SHOWN, evidence)
    holds = wins == counted if every else wins > counted / 2
    summary = f"wins {wins} of the {counted} task-variants that count"
    return Verdict(key, CLAIMS[key], HOLDS if holds else DOES_NOT_HOLD, [summary, *evidence])


def _where(task: str, variant: str) -> str:
    return f"{task} ({variant})"


def qbatch_fewer_episodes(table: Table, limits: Mapping[str, Any]) -> Verdict:
    wins = counted = 0
    evidence = []
    for (task, variant), rows in table.items():
        ours, *others = (_value(rows.get(name), "episodes_to_solve") for name in ("nfq-qbatch", "nfq", "nfq-watkins"))
        values = [ours, *others]
        if any(math.isnan(v) for v in values) or all(math.isinf(v) for v in values):
            continue
        counted += 1
        won = all(ours < v for v in others)
        wins += won
        evidence.append(f"{_where(task, variant)}: episodes to solve, Q-Batch {_show(ours)}, Q-learning "
                        f"{_show(others[0])}, Watkins {_show(others[1])}" + (" (Q-Batch fewer)" if won else ""))  # fmt: skip
    return _verdict("qbatch_fewer_episodes", wins, counted, evidence)


def gp_more_stable(table: Table, limits: Mapping[str, Any]) -> Verdict:
    wins = counted = 0
    evidence = []
    for (task, variant), rows in table.items():
        name = next((n for n in NFQ_LEARNERS if n in rows), None)
        gp = _value(rows.get("gp"), "relapse", math.nan)
        nfq = _value(rows.get(name) if name else None, "relapse", math.nan)
        learned = max(_value(rows.get(n) if n else None, "best_success_rate", 0.0) for n in ("gp", name))
        if math.isnan(gp) or math.isnan(nfq) or not learned > 0:  # a policy that never succeeds has nothing to lose
            continue
        counted += 1
        wins += gp < nfq
        evidence.append(f"{_where(task, variant)}: late relapse, GP-FQI {gp:.3f}, {name} {nfq:.3f}")
    return _verdict("gp_more_stable", wins, counted, evidence)


def model_saves_interaction(table: Table, limits: Mapping[str, Any]) -> Verdict:
    wins = counted = 0
    evidence = []
    for (task, variant), rows in table.items():
        model, free = (_value(rows.get(name), "seconds_to_solve") for name in ("model-based-gp", "trees"))
        if math.isnan(model) or math.isnan(free) or (math.isinf(model) and math.isinf(free)):
            continue
        counted += 1
        wins += model < free
        evidence.append(f"{_where(task, variant)}: interaction s to solve, model-based {_show(model)}, "
                        f"Extra-Trees {_show(free)}")  # fmt: skip
    return _verdict("model_saves_interaction", wins, counted, evidence)


def learned_beats_hand_coded(table: Table, limits: Mapping[str, Any]) -> Verdict:
    from brl_mujoco.sweep_report import env_id_of

    wins = counted = 0
    evidence = []
    for (task, variant), rows in table.items():
        hand = limits.get(env_id_of({"task": task, "variant": variant}), {}).get("hand_coded")
        if not task.startswith("Robot") or hand is None:
            continue
        learned = [(name, _value(r, "best_success_rate", math.nan), _value(r, "best_mean_test_cost", math.nan))
                   for name, r in rows.items()]  # fmt: skip
        learned = [x for x in learned if not (math.isnan(x[1]) or math.isnan(x[2]))]
        if not learned:
            continue
        counted += 1
        name, success, cost = max(learned, key=lambda x: (x[1], -x[2]))
        won = success >= hand["success_rate"] and cost < hand["mean_cost"]
        wins += won
        evidence.append(f"{_where(task, variant)}: best learner {name}, success {success:.2f} and cost {cost:.1f}; "
                        f"hand-coded success {hand['success_rate']:.2f} and cost {hand['mean_cost']:.1f}")  # fmt: skip
    return _verdict("learned_beats_hand_coded", wins, counted, evidence, every=True)


_RULES: tuple[Claim, ...] = (qbatch_fewer_episodes, gp_more_stable, model_saves_interaction, learned_beats_hand_coded)


def thesis_claims(rows: Sequence[Mapping[str, Any]], limits: Mapping[str, Any] | None = None) -> list[Verdict]:
    """Every claim's verdict from a results table's rows (a `brl reproduce` results file's ``rows``).

    Args:
        rows: one per task, variant and learner, with the sweep table's ``<figure>_median`` keys.
        limits: ``benchmarks/results/limits.json``'s ``tasks`` (default: the committed file's).

    Returns:
        One `Verdict` per claim, in `CLAIMS`'s order.
    """
    if limits is None:
        from brl_mujoco.oracles import read_limits

        limits = read_limits()
    table: dict[tuple[str, str], dict[str, Mapping[str, Any]]] = {}
    for row in rows:
        table.setdefault((row["task"], row["variant"]), {})[row["learner"]] = row
    return [rule(table, limits) for rule in _RULES]
