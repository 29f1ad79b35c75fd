"""brl_mujoco.sweep_estimate and `brl reproduce --estimate`: a sweep's projected cost from per-episode timings."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from brl_mujoco.cli import main
from brl_mujoco.config import load_learner
from brl_mujoco.results import results_dir
from brl_mujoco.sweep import parse_sweep
from brl_mujoco.sweep_estimate import estimate_sweep, load_timings, timing_key

TASK = "brl/PendulumSwingup-v0"
# 2 variants x 2 seeds of each learner, 4 episodes, evaluated at episodes 2 and 4.
SWEEP = """
tasks = ["PendulumSwingup"]
variants = ["deterministic", "stochastic"]
seeds = 2
episodes = 4
eval_every = 2

[learners.trees]
[learners.nfq-qbatch]
[learners.gp]
[learners.local-gp]
"""


def point(learner: str, episodes: int, cpu: float | None, evaluate: float | None = None, **extra) -> dict:
    entry = {"task": TASK, "learner": learner, "learner_key": timing_key(load_learner(learner)), "episodes": episodes}
    if cpu is None:
        return {**entry, **extra}
    return {**entry, "status": "measured", "cpu_seconds": cpu, "evaluate_cpu_seconds": evaluate, **extra}


@pytest.fixture
def timings(tmp_path: Path) -> Path:
    """trees: training k^2 / 100 s and evaluation k / 20 s at episode k; nfq: 2 s and 1 s at every
    episode; gp: episode 50 over the limit; local-gp: not timed."""
    points = [
        point("trees", 10, 1.0 + 0.5, 0.5),
        point("trees", 50, 25.0 + 2.5, 2.5),
        point("nfq", 10, 3.0, 1.0),
        point("nfq", 50, 3.0, 1.0),
        point("gp", 10, 5.0, 1.0),
        point("gp", 50, None, status="over_limit", reason="ran past the measuring limit of 150 CPU s"),
    ]
    path = tmp_path / "speed.json"
    record = {"benchmark": "speed", "date": "2026-12-25T00:00:00+00:00", "git_commit": "abc", "d": {"points": points}}
    path.write_text(json.dumps(record), encoding="utf-8")
    return path


def test_learners_that_differ_only_in_the_update_rule_share_a_timing():
    nfq = timing_key(load_learner("nfq"))
    assert nfq == timing_key(load_learner("nfq-qbatch")) == timing_key(load_learner("nfq-watkins"))
    assert nfq != timing_key(load_learner("nfq-qbatch-averaged"))
    assert nfq != timing_key(load_learner("nfq").replace(iterations_per_episode=6))


def test_the_estimate_is_the_hand_computed_sum(timings: Path):
    estimate = estimate_sweep(parse_sweep(SWEEP, "tiny.toml"), timings, workers=2)
    trees = (1 + 4 + 9 + 16) / 100 + (2 + 4) / 20  # training every episode, evaluation at 2 and 4
    nfq = 4 * 2.0 + 2 * 1.0
    by_learner = {}
    for c in estimate.cells:
        by_learner.setdefault(c.cell.learner, []).append(c.core_seconds)
    assert by_learner["trees"] == pytest.approx([trees] * 4)  # the stochastic twin costs its task's timing
    assert by_learner["nfq-qbatch"] == pytest.approx([nfq] * 4)  # nfq's timing
    assert estimate.core_hours == pytest.approx(4 * (trees + nfq) / 3600)
    # In the sweep's order on 2 workers: trees, trees, nfq, nfq per variant (the untimed cells count 0).
    assert estimate.wall_hours == pytest.approx(2 * (trees + nfq) / 3600)


def test_a_cell_without_timing_is_named_with_the_reason(timings: Path):
    report = estimate_sweep(parse_sweep(SWEEP, "tiny.toml"), timings, workers=2).to_dict()
    missing = {(m["variant"], m["learner"]): m for m in report["no_timing"]}
    assert set(missing) == {(v, lr) for v in ("deterministic", "stochastic") for lr in ("gp", "local-gp")}
    assert all(m["cells"] == 2 for m in missing.values())
    assert "episode 10: measured" in missing["deterministic", "gp"]["reason"]
    assert "episode 50: ran past the measuring limit" in missing["deterministic", "gp"]["reason"]
    assert "not timed" in missing["stochastic", "local-gp"]["reason"]
    assert not report["complete"] and report["timed_cells"] == 8 and report["cells"] == 16
    assert [g["learner"] for g in report["largest"]][:2] == ["nfq-qbatch", "nfq-qbatch"]
    assert math.isclose(sum(g["share"] for g in report["largest"]), 1.0, rel_tol=1e-3)


def test_a_started_sweep_counts_its_finished_cells_and_projects_the_rest_from_them(timings: Path, tmp_path: Path):
    """A sweep resumed (or split over machines): finished cells at their own CPU time, the rest of their group
    at its median, other groups from the timings; a cell of an older config does not count."""
    sweep = parse_sweep(SWEEP, "tiny.toml")
    gp = [c for c in sweep.cells if c.learner == "gp" and c.variant == "deterministic"]
    trees = next(c for c in sweep.cells if c.learner == "trees")
    for cell, cpu, config_hash in ((gp[0], 30.0, gp[0].hash), (trees, 99.0, "0" * 64)):
        folder = tmp_path / "runs" / cell.path
        folder.mkdir(parents=True)
        (folder / "result.json").write_text(json.dumps({"format": "brl_mujoco.sweep.cell", "status": "ok",
                                                         "config_hash": config_hash, "cpu_seconds": cpu}))  # fmt: skip
    estimate = estimate_sweep(sweep, timings, workers=1, folder=tmp_path)
    got = {c.cell.path: (c.source, c.core_seconds) for c in estimate.cells}
    assert got[gp[0].path] == ("done", 30.0) and got[gp[1].path] == ("sweep", 30.0)
    assert got[trees.path][0] == "timings"  # a result of an older config: not this cell's
    report = estimate.to_dict()
    assert (report["done_cells"], report["from_sweep_cells"]) == (1, 1)
    assert report["done_core_hours"] == pytest.approx(30.0 / 3600, abs=1e-4)
    assert report["remaining_core_hours"] == pytest.approx(estimate.core_hours - 30.0 / 3600, abs=1e-4)


def test_timings_without_section_d_are_refused_naming_the_file(tmp_path: Path):
    bad = tmp_path / "speed.json"
    bad.write_text(json.dumps({"benchmark": "speed", "a": {}}), encoding="utf-8")
    with pytest.raises(ValueError, match=r"speed\.json: no section 'd'"):
        load_timings(bad)


def test_cli_prints_the_estimate_and_runs_nothing(timings: Path, tmp_path: Path, monkeypatch, capsys):
    sweep_file = tmp_path / "tiny.toml"
    sweep_file.write_text(SWEEP, encoding="utf-8")
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    before = sorted(results_dir().glob("reproduce-*.json"))
    with pytest.raises(SystemExit) as done:
        main(["reproduce", "--estimate", "--sweep-file", str(sweep_file), "--timings", str(timings), "--workers", "1"])
    assert done.value.code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["sweep"] == str(sweep_file) and report["workers"] == 1
    assert report["wall_hours"] == pytest.approx(report["core_hours"], rel=1e-3)  # one worker: the sum
    assert len(report["no_timing"]) == 4 and report["timings"]["git_commit"] == "abc"
    assert list(work.iterdir()) == []  # no run folder (default runs/reproduce)
    assert sorted(results_dir().glob("reproduce-*.json")) == before  # no results file written


def test_cli_refuses_unreadable_timings(tmp_path: Path, capsys):
    with pytest.raises(SystemExit) as done:
        main(["reproduce", "--estimate", "--quick", "--timings", str(tmp_path / "none.json")])
    assert done.value.code == 2
    assert "none.json: cannot read the timings" in capsys.readouterr().err
