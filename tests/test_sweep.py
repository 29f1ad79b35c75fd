"""brl_mujoco.sweep: sweep files, local pool and Ray runs, failures, resume, tables, reproduce."""

from __future__ import annotations

import csv
import json
import math
import subprocess
from pathlib import Path

import pytest

from brl_mujoco.config import ExperimentConfig, shipped_learners
from brl_mujoco.experiment import best_episode
from brl_mujoco.metrics_file import METRIC_COLUMNS, read_metrics_csv
from brl_mujoco.report import results_section
from brl_mujoco.results import read_results
from brl_mujoco.sweep import (
    SweepFileError,
    config_hash,
    load_sweep,
    parse_sweep,
    reproduce,
    run_sweep,
    sweeps_dir,
)

# Tiny budgets: 2 episodes of CartPoleBalance, 5 trees, 2 fitted-Q iterations; a grid point with
# min_samples_leaf = -1 makes scikit-learn refuse to fit, so those cells fail (in the worker).
TINY = """
tasks = ["CartPoleBalance"]
seeds = [0, 1]
episodes = 2

[learners.trees]
iterations_per_episode = 2
regressor = { n_estimators = 5 }
grid = { "regressor.min_samples_leaf" = [2, -1] }
"""
OK_LABEL, BAD_LABEL = "trees[min_samples_leaf=2]", "trees[min_samples_leaf=-1]"


def metric_rows(out: Path, cell_path: str) -> list[dict[str, float]]:
    """A cell's learning curve without wall time (the one column that depends on the machine)."""
    return [{k: v for k, v in row.items() if k != "wall_seconds"}
            for row in read_metrics_csv(out / "runs" / cell_path / "metrics.csv")]  # fmt: skip


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, object, object]:
    sweep = parse_sweep(TINY, "tiny.toml")
    out = tmp_path_factory.mktemp("sweep-local")
    report = run_sweep(sweep, out, workers=2)
    return out, sweep, report


# -- the sweep file --------------------------------------------------------------------------------
def test_parse_expands_the_grid_into_independent_cells():
    sweep = parse_sweep(TINY, "tiny.toml")
    assert len(sweep.cells) == 4
    assert sorted({c.learner for c in sweep.cells}) == sorted([OK_LABEL, BAD_LABEL])
    cell = next(c for c in sweep.cells if c.learner == OK_LABEL and c.seed == 1)
    assert cell.config.task == "brl/CartPoleBalance-v0" and cell.config.episodes == 2 and cell.config.seed == 1
    assert cell.config.learner.regressor.params == {"n_estimators": 5, "min_samples_leaf": 2}
    assert cell.config.learner.iterations_per_episode == 2
    assert cell.config.learner.update_rule == shipped_learners()["trees"].update_rule  # the preset's other keys stay
    assert len({c.path for c in sweep.cells}) == 4 and len({c.hash for c in sweep.cells}) == 4


def test_parse_variants_episodes_table_and_optional_learners():
    text = """
    tasks = ["CartPoleBalance", "PendulumSwingup"]
    variants = ["deterministic", "stochastic"]
    seeds = 3
    episodes = { default = 4, PendulumSwingup = 7 }
    [learners.nfq]
    grid = { "exploration.epsilon" = [0.1, 0.5] }
    [learners.later]
    base = "not-yet-a-learner"
    if_available = true
    """
    sweep = parse_sweep(text)
    assert sweep.unavailable == ("later",)
    assert len(sweep.cells) == 2 * 2 * 2 * 3
    only = parse_sweep(text + '[learners.trees]\ntasks = ["PendulumSwingup"]\n')  # a learner on some tasks only
    trees = [c for c in only.cells if c.learner == "trees"]
    assert len(only.cells) == len(sweep.cells) + 2 * 3 and {c.task for c in trees} == {"PendulumSwingup"}
    tasks = {c.config.task for c in sweep.cells}
    assert tasks == {"brl/CartPoleBalance-v0", "brl/CartPoleBalanceStochastic-v0", "brl/PendulumSwingup-v0",
                     "brl/PendulumSwingupStochastic-v0"}  # fmt: skip
    assert {c.config.episodes for c in sweep.cells if c.task == "PendulumSwingup"} == {7}
    assert {c.config.episodes for c in sweep.cells if c.task == "CartPoleBalance"} == {4}
    assert {c.config.learner.exploration.params["epsilon"] for c in sweep.cells} == {0.1, 0.5}
    # The TOML list and the preset's tuple are one run: same hash, same config after JSON.
    c = sweep.cells[0]
    assert c.hash == config_hash(ExperimentConfig.from_json(c.config.to_json()))


GOOD = {"tasks": '["PendulumSwingup"]', "seeds": "2", "episodes": "2"}


@pytest.mark.parametrize(("top", "learner", "key", "allowed"), [
    ({"tasks": '["NoSuchTask"]'}, "", "'tasks'", "known: ["),
    ({"variants": '["noisy"]'}, "", "'variants'", "allowed: ['deterministic', 'stochastic']"),
    ({"seeds": "0"}, "", "'seeds'", "integer >= 1"),
    ({"episodes": '"many"'}, "", "'episodes'", "integer >= 1"),
    ({"episodes": "{ CartPoleBalance = 3 }"}, "", "'episodes.CartPoleBalance'", "allowed: ['default'"),
    ({"colour": '"blue"'}, "", "'colour'", "allowed: ["),
    ({}, "[learners.nosuch]", "'learners.nosuch'", "shipped: ['gp'"),
    ({}, "[learners.trees]\ngrid = { wings = [1, 2] }", "[learners.trees]: [wings]", "allowed: ["),
    ({}, "[learners.trees]\ngrid = { epsilon = 0.1 }", "'learners.trees.grid.epsilon'", "non-empty list"),
    ({}, "[learners.trees]\ncolour = 1", "[learners.trees]: [colour]", "allowed: ["),
    ({}, "[learners.trees]\nregressor = 3", "[learners.trees]: [regressor]", "expected a table"),
    ({}, "[learners.trees]\nregressor = { n_trees = 3 }", "[learners.trees]: [regressor.n_trees]", "n_estimators"),
    ({}, '[learners.t]\nbase = "nosuch"', "'learners.t.base'", "shipped: ['gp'"),
    ({}, "[learners.t]\nbase = 3", "'learners.t.base'", "a learner name or a learner file"),
    ({}, '[learners.trees]\ntasks = ["MountainCar"]', "'learners.trees.tasks'", "allowed: ['PendulumSwingup']"),
])  # fmt: skip
def test_parse_errors_name_the_file_the_key_and_what_is_allowed(top, learner, key, allowed):
    lines = [f"{k} = {v}" for k, v in {**GOOD, **top}.items()]
    text = "\n".join(lines) + "\n" + (learner or "[learners.trees]") + "\n"
    with pytest.raises(SweepFileError) as e:
        parse_sweep(text, "bad.toml")
    msg = str(e.value)
    assert msg.startswith("bad.toml") and key in msg and allowed in msg, msg


def test_one_learner_serves_every_task_of_a_sweep():
    text = """
    tasks = ["CartPoleBalance", "PendulumSwingup"]
    seeds = 1
    [learners.nfq-qbatch]
    regressor = { n_epochs = 30 }
    """
    cells = {c.task: c for c in parse_sweep(text, "one.toml").cells}
    assert {c.learner for c in cells.values()} == {"nfq-qbatch"}  # one label, one row of the table
    cart, pendulum = cells["CartPoleBalance"].config, cells["PendulumSwingup"].config
    assert cart.learner == pendulum.learner and cart.learner.regressor.params["n_epochs"] == 30
    # Its seconds resolve with each task's control period (20 ms and 100 ms).
    assert (cart.action_repeat, cart.gamma) == (3, pytest.approx(0.98))
    assert (pendulum.action_repeat, pendulum.gamma) == (1, pytest.approx(0.9))


def test_bad_toml_and_missing_file():
    with pytest.raises(SweepFileError, match=r"^x\.toml: not valid TOML"):
        parse_sweep("tasks = [", "x.toml")
    with pytest.raises(SweepFileError, match=r"nope\.toml: cannot read"):
        load_sweep("/nonexistent/nope.toml")
    with pytest.raises(SweepFileError, match=r"'learners': missing"):
        parse_sweep('tasks = ["PendulumSwingup"]\nseeds = 1\n', "x.toml")


def test_shipped_sweeps_parse_and_the_full_one_can_decide_every_claim():
    from brl_mujoco.envs.spec import shipped_specs

    full = load_sweep(sweeps_dir() / "full.toml")
    families = {shipped_learners()[c.learner].regressor.type for c in full.cells}
    assert families == {"neural", "extra_trees", "gp"} and any(shipped_learners()[c.learner].model for c in full.cells)
    assert {c.task for c in full.cells} == {spec.name for spec in shipped_specs()}  # every task, classic and robot
    assert {c.variant for c in full.cells} == {"deterministic", "stochastic"}
    assert {c.seed for c in full.cells} == set(range(10))
    assert len(load_sweep(sweeps_dir() / "quick.toml").cells) < len(full.cells) / 5
    # Each claim of brl_mujoco.claims has a task where all of its learners run (robots: vs the hand-coded controller).
    learners = {}
    for c in full.cells:
        learners.setdefault(c.task, set()).add(c.learner)
    for needed in ({"nfq-qbatch", "nfq", "nfq-watkins"}, {"gp", "nfq-qbatch"}, {"model-based-gp", "trees"}):
        assert any(needed <= have for have in learners.values()), needed
    assert all(learners[t] for t in ("RobotRotate", "RobotDribble", "RobotReceivePass"))


# -- running ----------------------------------------------------------------------------------------
def test_local_pool_writes_each_cell_and_records_failures(tiny):
    out, sweep, report = tiny
    assert (report.ran, report.skipped, report.failed) == (4, 0, 2)
    for cell in sweep.cells:
        d = out / "runs" / cell.path
        assert ExperimentConfig.from_json((d / "config.json").read_text()) == cell.config
        result = json.loads((d / "result.json").read_text())
        assert result["config_hash"] == cell.hash and result["learner"] == cell.learner
        if cell.learner == OK_LABEL:
            assert result["status"] == "ok", result.get("traceback")
            rows = read_metrics_csv(d / "metrics.csv")
            assert [r["episode"] for r in rows] == [1, 2] and list(rows[0]) == list(METRIC_COLUMNS)
            # The best is the one rule's pick (validated: lowest validation cost), reported by its test cost.
            chosen = best_episode(rows)
            assert all(math.isfinite(r["validation_cost"]) for r in rows)
            assert chosen["validation_cost"] == min(r["validation_cost"] for r in rows)
            assert (result["best_episode"], result["best_mean_test_cost"]) == (chosen["episode"], chosen["mean_test_cost"])
        else:
            assert result["status"] == "failed"
            assert "min_samples_leaf" in result["error"] and "Traceback" in result["traceback"]
    seed0, seed1 = (metric_rows(out, c.path) for c in sweep.cells if c.learner == OK_LABEL)
    assert seed0 != seed1  # the seed reaches the run
    assert not list(out.rglob(".tmp-*")), "temporary files left behind"


def test_ray_gives_the_same_metrics_as_the_local_pool(tiny, tmp_path):
    pytest.importorskip("ray")
    out, sweep, _ = tiny
    report = run_sweep(sweep, tmp_path, ray_address="local", workers=2)  # loopback head, 2 CPUs, no dashboard
    assert (report.ran, report.failed) == (4, 2)
    for cell in sweep.cells:
        if cell.learner == OK_LABEL:
            assert metric_rows(tmp_path, cell.path) == metric_rows(out, cell.path)
        else:
            assert json.loads((tmp_path / "runs" / cell.path / "result.json").read_text())["status"] == "failed"


def test_resume_skips_finished_cells_and_reruns_the_rest(tiny, tmp_path):
    out, sweep, _ = tiny
    work = tmp_path / "sweep"
    subprocess.run(["cp", "-r", str(out), str(work)], check=True)
    ok = [c for c in sweep.cells if c.learner == OK_LABEL]
    kept, interrupted = ok
    (work / "runs" / interrupted.path / "result.json").unlink()  # killed before its commit mark
    stamp = (work / "runs" / kept.path / "metrics.csv").stat().st_mtime_ns
    report = run_sweep(sweep, work, workers=2)
    assert (report.skipped, report.ran, report.failed) == (1, 3, 2)  # failed cells are retried
    assert (work / "runs" / kept.path / "metrics.csv").stat().st_mtime_ns == stamp
    assert metric_rows(work, interrupted.path) == metric_rows(out, interrupted.path)
    # A changed config is not the finished run: its hash differs, so it runs again.
    result = work / "runs" / kept.path / "result.json"
    result.write_text(result.read_text().replace(kept.hash, "0" * 64))
    ok_only = parse_sweep(TINY.replace("[2, -1]", "[2]"), "tiny.toml")
    report = run_sweep(ok_only, work, workers=1)
    assert (report.skipped, report.ran, report.failed) == (1, 1, 0)


# -- aggregation ------------------------------------------------------------------------------------
def test_table_and_plots(tiny):
    out, sweep, report = tiny
    assert report.table_csv == out / "table.csv" and report.table_md == out / "table.md"
    with open(report.table_csv, newline="") as fh:
        rows = {r["learner"]: r for r in csv.DictReader(fh)}
    assert set(rows) == {OK_LABEL, BAD_LABEL}
    ok = rows[OK_LABEL]
    assert (ok["task"], ok["variant"], ok["seeds"], ok["ok"], ok["failed"]) == ("CartPoleBalance", "deterministic",
                                                                               "2", "2", "0")  # fmt: skip
    best = sorted(json.loads((out / "runs" / c.path / "result.json").read_text())["best_mean_test_cost"]
                  for c in sweep.cells if c.learner == OK_LABEL)  # fmt: skip
    assert float(ok["best_mean_test_cost_median"]) == pytest.approx(sum(best) / 2)
    assert float(ok["best_mean_test_cost_q25"]) == pytest.approx(best[0] + 0.25 * (best[1] - best[0]))
    assert rows[BAD_LABEL]["failed"] == "2" and rows[BAD_LABEL]["ok"] == "0"
    md = report.table_md.read_text()
    assert f"| CartPoleBalance | deterministic | {OK_LABEL} | 2/2 |" in md
    assert "0/2 (2 failed)" in md
    assert [p.name for p in report.plots] == ["CartPoleBalance-deterministic.png"]
    assert report.plots[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_reproduce_quick_with_a_tiny_budget(tmp_path):
    tiny = {"tasks": ["CartPoleBalance"], "variants": ["deterministic"], "seeds": [0], "episodes": 2,
            "learners": {"trees": {"iterations_per_episode": 2, "regressor": {"n_estimators": 5}}}}  # fmt: skip
    out, results = tmp_path / "sweep", tmp_path / "results" / "reproduce-quick.json"
    report = reproduce(True, out, workers=1, overrides=tiny, results=results)
    assert (report.ran, report.failed) == (1, 0)
    for name in ("results.md", "table.csv", "table.md", "curves/CartPoleBalance-deterministic.png"):
        assert (out / name).is_file(), name
    text = report.results_md.read_text()
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True,
                          check=False).stdout.strip() or "unknown"  # fmt: skip
    assert f"git commit: `{head}`" in text
    assert "brl reproduce --quick --out" in text and "quick.toml" in text
    assert "| CartPoleBalance | deterministic | trees | 1/1 |" in text
    # The results file: what `brl docs` renders into the README and docs/results.md.
    record = read_results(results.parent)["reproduce-quick"]
    assert report.results_file == results and record["benchmark"] == "reproduce" and record["git_commit"] == head
    assert record["command"].startswith("brl reproduce --quick --out") and record["sweep"] == "quick.toml"
    assert "table_md" not in record  # the table is rendered from the rows (sweep_report.markdown_table)
    (row,) = record["rows"]
    assert (row["task"], row["learner"], row["seeds"], row["ok"]) == ("CartPoleBalance", "trees", 1, 1)
    assert "| CartPoleBalance | deterministic | trees | 1/1 |" in results_section({"q": record})
    (band,) = record["curves"]  # the learning curve's band, which `brl docs` draws
    assert (band["task"], band["learner"], band["runs"], band["episode"]) == ("CartPoleBalance", "trees", 1, [1, 2])
    assert band["cost"]["median"] == band["cost"]["q25"] and len(band["success"]["median"]) == 2
    again = reproduce(True, out, workers=1, overrides=tiny, results=results)  # resumed: nothing to run
    assert (again.ran, again.skipped) == (0, 1)
    invocations = read_results(results.parent)["reproduce-quick"]["invocations"]
    assert [(i["ran"], i["git_commit"], i["finished"]) for i in invocations] == [(1, head, True), (0, head, True)]


def test_an_invocation_stopped_before_its_end_stays_recorded(tmp_path, monkeypatch):
    """A sweep killed mid-run (here: its pool raising) leaves its invocation in invocations.json, unfinished."""
    import brl_mujoco.sweep as sweep_module

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_module, "run_sweep", killed)
    tiny = {"tasks": ["CartPoleBalance"], "seeds": [0], "episodes": 1, "learners": {"trees": {}}}
    with pytest.raises(KeyboardInterrupt):
        reproduce(True, tmp_path / "sweep", workers=1, overrides=tiny, results=tmp_path / "r.json")
    (entry,) = json.loads((tmp_path / "sweep" / "invocations.json").read_text())
    assert entry["finished"] is False and entry["command"].startswith("brl reproduce --quick") and "ran" not in entry


@pytest.mark.parametrize("name", ["quick.toml", "full.toml"])
def test_shipped_sweeps_build_every_learner_on_every_task(name):
    """Every (task, learner) of the shipped sweeps builds its Experiment: a preset tuned for one
    task (a kernel with one length scale per mountain-car input, say) would fail its cells."""
    from brl_mujoco.experiment import Experiment

    built = set()
    for cell in load_sweep(sweeps_dir() / name).cells:
        if (cell.config.task, cell.learner) not in built:
            Experiment(cell.config).close()
            built.add((cell.config.task, cell.learner))
    assert len(built) >= 6


# -- split over machines, merged into one table --------------------------------------------------------
def deterministic_table(out: Path) -> list[dict[str, str]]:
    """table.csv's rows without the wall-time columns (what depends on the machine)."""
    with open(out / "table.csv", newline="") as fh:
        return [{k: v for k, v in row.items() if not k.startswith("wall_seconds")} for row in csv.DictReader(fh)]


def test_shards_merged_give_the_unsharded_table(tiny, tmp_path):
    out, _, _ = tiny
    text = TINY.replace("[2, -1]", "[2]")  # the fixture's cells that finish (the same configs: the same hashes)
    (tmp_path / "ok.toml").write_text(text)
    sweep = parse_sweep(text, "ok.toml")
    shards = [tmp_path / "shard-0", tmp_path / "shard-1"]
    for k, folder in enumerate(shards):
        report = run_sweep(sweep, folder, workers=1, shard=(k, 2), plots=False)
        assert (report.ran, report.skipped, report.missing) == (1, 0, 1)
        assert [r["cell"] for r in report.results] == [sweep.cells[k].path]  # index k mod 2
        # The other shard's cell is neither run nor failed: missing from this folder's table.
        (row,) = deterministic_table(folder)
        assert (row["seeds"], row["ok"], row["failed"]) == ("2", "1", "0")
        (folder / "invocations.json").write_text(json.dumps([{"command": f"brl reproduce --shard {k}/2", "ran": 1}]))
    merged = tmp_path / "merged"
    results = tmp_path / "results" / "reproduce-ok.json"
    report = reproduce(False, merged, sweep_file=tmp_path / "ok.toml", merge=shards, plots=False, results=results)
    assert report.merged.copied == {str(shards[0]): 1, str(shards[1]): 1}
    assert (report.skipped, report.ran, report.failed, report.missing) == (2, 0, 0, 0)
    assert deterministic_table(merged) == [r for r in deterministic_table(out) if r["learner"] == OK_LABEL]
    for cell in sweep.cells:
        assert metric_rows(merged, cell.path) == metric_rows(out, cell.path), cell.path
    commands = [i["command"] for i in read_results(results.parent)["reproduce-ok"]["invocations"]]
    assert commands[:2] == ["brl reproduce --shard 0/2", "brl reproduce --shard 1/2"] and "--merge" in commands[2]
    # Merged again: nothing new, and each shard's invocation still once.
    again = reproduce(False, merged, sweep_file=tmp_path / "ok.toml", merge=shards, plots=False, results=results)
    assert again.merged.kept == 2 and sum(again.merged.copied.values()) == 0
    commands = [i["command"] for i in json.loads((merged / "invocations.json").read_text())]
    assert len(commands) == 4 and commands[:2] == ["brl reproduce --shard 0/2", "brl reproduce --shard 1/2"]


def test_merge_refuses_another_sweep_and_a_different_result(tiny, tmp_path):
    import re

    from brl_mujoco.sweep import SweepMergeError, merge_sweeps

    out, sweep, _ = tiny
    other = tmp_path / "other"
    subprocess.run(["cp", "-r", str(out), str(other)], check=True)
    (other / "sweep.toml").write_text(TINY.replace("episodes = 2", "episodes = 3"))
    into = tmp_path / "into"
    with pytest.raises(SweepMergeError, match=r"other/sweep\.toml differs from tiny\.toml") as e:
        merge_sweeps(into, [other], sweep)
    assert "one sweep file" in str(e.value) and not into.exists()  # refused before anything is written
    with pytest.raises(SweepMergeError, match="into itself"):
        merge_sweeps(out, [out], sweep)
    with pytest.raises(SweepMergeError, match="not a sweep folder"):
        merge_sweeps(into, [tmp_path / "nowhere"], sweep)
    # The same cell finished with other figures: never replaces --out's, names the cell.
    (other / "sweep.toml").write_text(TINY)
    cell = next(c for c in sweep.cells if c.learner == OK_LABEL)
    metrics = other / "runs" / cell.path / "metrics.csv"
    lines = metrics.read_text().splitlines()
    lines[1] = lines[1].replace(lines[1].split(",")[3], "123.0", 1)  # episode 1's cost
    metrics.write_text("\n".join(lines) + "\n")
    before = (out / "runs" / cell.path / "metrics.csv").read_text()
    with pytest.raises(SweepMergeError, match=rf"cell {re.escape(cell.path)}: .* different result"):
        merge_sweeps(out, [other], sweep)
    assert (out / "runs" / cell.path / "metrics.csv").read_text() == before
    # Wall time alone differing is the same result: kept, nothing copied.
    metrics.write_text(before)
    result = other / "runs" / cell.path / "result.json"
    result.write_text(json.dumps({**json.loads(result.read_text()), "wall_seconds": 1e6, "cpu_seconds": 1e6}))
    report = merge_sweeps(tmp_path / "fresh", [out, other], sweep)
    assert report.copied == {str(out): 2, str(other): 0} and report.kept == 2


@pytest.mark.parametrize(("shard", "message"), [
    ("2/2", "--shard 2/2: K must be in 0..1"),
    ("0/0", "--shard 0/0: N, the number of shards, must be an integer >= 1"),
    ("1", "--shard '1': expected K/N"),
])  # fmt: skip
def test_a_bad_shard_is_a_clear_error(shard, message, tmp_path, capsys):
    from brl_mujoco.cli import main

    with pytest.raises(SystemExit) as e:
        main(["reproduce", "--quick", "--shard", shard, "--out", str(tmp_path / "out")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("brl reproduce: error: ") and message in err, err
    assert not (tmp_path / "out").exists()
    with pytest.raises(ValueError, match=r"run_sweep: shard 3/2: K must be in 0\.\.1"):
        run_sweep(parse_sweep(TINY, "tiny.toml"), tmp_path / "x", shard=(3, 2))
    with pytest.raises(ValueError, match=r"shard must be a pair \(K, N\)"):
        run_sweep(parse_sweep(TINY, "tiny.toml"), tmp_path / "x", shard=(True, 2))
