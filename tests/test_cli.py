"""The `brl` command line end to end: real commands in subprocesses, on tiny budgets.

One module fixture trains the same tiny NFQ run three times at once: uninterrupted, stopped
with SIGINT, killed with SIGKILL; the two stopped runs are resumed and must end bit-identical
to the uninterrupted one (metrics, best policy, Q-function weights).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from brl_mujoco.config import ExperimentConfig, LearnerConfig, RegressorConfig, UpdateRuleConfig, shipped_learners
from brl_mujoco.experiment import Experiment
from brl_mujoco.metrics_file import METRIC_COLUMNS, read_metrics_csv
from brl_mujoco.rundir import RunDir, atomic_write_text, best_q_function, snapshot_regressors

BRL = [sys.executable, "-m", "brl_mujoco.cli"]  # the console script's entry point, in this interpreter
TASK = "brl/PendulumSwingup-v0"
TINY = [
    TASK,
    "--learner",
    "nfq",
    "--episodes",
    "3",
    "--seed",
    "0",
    "--record-every",
    "2",
    "--set",
    "learner.regressor.n_epochs=20",
]
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def brl(*args: str | Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*BRL, *map(str, args)], capture_output=True, text=True, timeout=timeout, env=ENV, check=False
    )


def start(*args: str | Path) -> subprocess.Popen[str]:
    return subprocess.Popen([*BRL, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def saved_episodes(run: Path) -> int:
    try:
        return json.loads((run / "checkpoint" / "state.json").read_text())["episodes"]
    except (OSError, ValueError, KeyError):
        return 0


def stop_after_first_episode(proc: subprocess.Popen[str], run: Path, sig: int) -> None:
    deadline = time.monotonic() + 90
    while saved_episodes(run) < 1:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint within 90 s"
        time.sleep(0.05)
    proc.send_signal(sig)


def kill_before_first_checkpoint(proc: subprocess.Popen[str], run: Path) -> None:
    """SIGKILL once the run directory exists, before its first episode is committed."""
    deadline = time.monotonic() + 90
    while not (run / "config.json").is_file():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no run directory within 90 s"
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert saved_episodes(run) == 0, "the kill came after the first checkpoint"


def learning_columns(run: Path) -> list[dict[str, float]]:
    """metrics.csv without the wall-clock column (the one thing a resumed run may differ in)."""
    return [{k: v for k, v in row.items() if k != "wall_seconds"} for row in read_metrics_csv(run / "metrics.csv")]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    paths = {name: root / name for name in ("ref", "sigint", "sigkill", "sigkill-early")}
    procs = {name: start("train", *TINY, "--out", path) for name, path in paths.items()}
    kill_before_first_checkpoint(procs["sigkill-early"], paths["sigkill-early"])  # --record-every must survive it
    stop_after_first_episode(procs["sigint"], paths["sigint"], signal.SIGINT)
    stop_after_first_episode(procs["sigkill"], paths["sigkill"], signal.SIGKILL)
    out = {name: (p.wait(timeout=120), *p.communicate()) for name, p in procs.items()}
    stopped = ("sigint", "sigkill", "sigkill-early")
    resumed = {name: start("train", "--resume", paths[name]) for name in stopped}
    out.update({f"{name}-resumed": (p.wait(timeout=120), *p.communicate()) for name, p in resumed.items()})
    return {**paths, "out": out}


def test_train_writes_a_complete_run_directory(runs):
    ref = runs["ref"]
    rc, stdout, stderr = runs["out"]["ref"]
    assert rc == 0, stderr
    summary = json.loads(stdout)
    assert summary["episodes"] == 3 and summary["run"] == str(ref)
    # Off a terminal: one plain line per episode, no bars (tests/test_progress.py checks what the lines say).
    episodes = [line.split("  ")[0] for line in stderr.splitlines()]
    assert episodes == ["episode 1/3", "episode 2/3", "episode 3/3"], stderr

    text = (ref / "config.json").read_text()
    config = ExperimentConfig.from_json(text)
    assert config.to_json() == text.strip() and ExperimentConfig.from_json(config.to_json()) == config
    assert config.task == TASK and config.episodes == 3 and config.learner.regressor.params["n_epochs"] == 20
    assert config.learner.update_rule == shipped_learners()["nfq"].update_rule

    header = (ref / "metrics.csv").read_text().splitlines()[0].split(",")
    assert (
        header
        == list(METRIC_COLUMNS)
        == [
            "episode",
            "transitions",
            "interaction_seconds",
            "episode_cost",
            "fqi_loss",
            "mean_test_cost",
            "success_rate",
            "failure_rate",
            "wall_seconds",
            "validation_cost",
            "validation_success_rate",
        ]
    )
    rows = read_metrics_csv(ref / "metrics.csv")
    assert [r["episode"] for r in rows] == [1, 2, 3] and all(np.isfinite(r["mean_test_cost"]) for r in rows)

    import matplotlib.image

    image = matplotlib.image.imread(ref / "learning_curve.png")
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 200 and image[..., :3].std() > 0

    files = [p.name for p in ref.rglob("*")]
    assert not [n for n in files if n.startswith(".tmp-") or n.endswith(".tmp")]  # no temporaries left
    assert sorted(p.name for p in (ref / "recordings").glob("*.rrd")) == ["best-policy.rrd", "episode-0002.rrd"]
    assert (ref / "batch.npz").is_file() and (ref / "checkpoint" / "state.json").is_file()


def test_recordings_verify_and_hold_the_expected_entities(runs):
    from brl_mujoco.record import summarize_recording, verify_recording

    recordings = runs["ref"] / "recordings"
    for path in recordings.glob("*.rrd"):
        verify_recording(path)
    best = summarize_recording(recordings / "best-policy.rrd")
    for entity in ("/series/action", "/series/cost", "/world"):
        assert entity in best, sorted(best)
    assert any(e.startswith("/series/q/") for e in best) and "/config" in best
    moving = [e for e, v in best.items() if e.startswith("/world/") and v["rows"] > 0]
    assert moving and all(set(best[e]["timelines"]) == {"step", "sim_time"} for e in moving)
    episode = summarize_recording(recordings / "episode-0002.rrd")
    assert best["/series/cost"]["rows"] > 0 and any(
        e.startswith("/series/q/") and v["rows"] > 0 for e, v in best.items()
    )
    assert not any(e.startswith("/series/q/") and v["rows"] > 0 for e, v in episode.items())  # no Q: not the learner's
    # A training episode replays the saved actions: one cost row per saved transition.
    rows = read_metrics_csv(runs["ref"] / "metrics.csv")
    assert episode["/series/cost"]["rows"] == rows[1]["transitions"] - rows[0]["transitions"]


@pytest.mark.parametrize("name", ["sigint", "sigkill", "sigkill-early"])
def test_resume_after_interrupt_reaches_the_same_result(runs, name):
    """Resumed runs end as the uninterrupted one, options included (sigkill-early: before the first checkpoint)."""
    ref, run = runs["ref"], runs[name]
    rc, _, stderr = runs["out"][name]
    if name == "sigint":
        assert rc == 130 and "--resume" in stderr, (rc, stderr)
    else:
        assert rc == -signal.SIGKILL
    rc, stdout, stderr = runs["out"][f"{name}-resumed"]
    assert rc == 0, stderr
    assert json.loads(stdout)["episodes"] == 3
    assert learning_columns(run) == learning_columns(ref)
    policy = {d: json.loads((d / "best_policy" / "policy.json").read_text()) for d in (ref, run)}
    assert policy[ref]["episode"] == policy[run]["episode"]
    for d in ("best_policy", "checkpoint"):
        names = sorted(p.name for p in (ref / d).glob("*.safetensors"))
        assert names and names == sorted(p.name for p in (run / d).glob("*.safetensors"))
        for n in names:
            assert (ref / d / n).read_bytes() == (run / d / n).read_bytes(), n
    assert sorted(p.name for p in (run / "recordings").glob("*.rrd")) == ["best-policy.rrd", "episode-0002.rrd"]


def test_best_policy_loads_and_reproduces_its_evaluation(runs):
    ref = runs["ref"]
    done = brl("evaluate", ref)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    best = json.loads((ref / "best_policy" / "policy.json").read_text())
    assert result["best_episode"] == best["episode"] and result["starts"] == 100
    assert result["mean_test_cost"] == best["metrics"]["mean_test_cost"]
    # The saved best is the one rule's pick over the run's rows (validation cost, not the test cost).
    from brl_mujoco.experiment import best_episode

    rows = read_metrics_csv(ref / "metrics.csv")
    assert all(np.isfinite(r["validation_cost"]) for r in rows)
    assert best_episode(rows)["episode"] == best["episode"]
    # Loading twice gives the same actions (weights, not a re-fit).
    _, first, _ = RunDir(ref).load_best_policy()
    _, second, _ = RunDir(ref).load_best_policy()
    starts = first.spec.evaluation.start_states
    assert np.array_equal(first.fqi.greedy_actions(starts), second.fqi.greedy_actions(starts))
    assert np.array_equal(first.fqi.q_values(starts), second.fqi.q_values(starts))
    first.close()
    second.close()


def test_a_decision_period_carries_into_evaluate_and_the_best_policy_recording(tmp_path):
    from brl_mujoco.agents import GreedyPolicy
    from brl_mujoco.evaluate import Evaluator
    from brl_mujoco.replay import record_policy

    run = tmp_path / "held"
    done = brl("train", TASK, "--learner", "nfq", "--episodes", "2", "--seed", "0", "--set",
               "learner.regressor.n_epochs=20", "--set", "learner.decision_period=0.3", "--out", run)  # fmt: skip
    assert done.returncode == 0, done.stderr
    evaluated = brl("evaluate", run)
    assert evaluated.returncode == 0, evaluated.stderr
    best = json.loads((run / "best_policy" / "policy.json").read_text())
    assert json.loads(evaluated.stdout)["mean_test_cost"] == best["metrics"]["mean_test_cost"]
    _, exp, _ = RunDir(run).load_best_policy()

    class CountingGreedy:  # the loaded FQI, counting its greedy decisions
        calls = 0

        def greedy_actions(self, obs):
            self.calls += 1
            return exp.fqi.greedy_actions(obs)

        def q_values(self, obs):
            return exp.fqi.q_values(obs)

        def q_std(self, obs):
            return exp.fqi.q_std(obs)

    counting = CountingGreedy()
    try:
        starts = exp.spec.evaluation.start_states[:1]
        held = Evaluator(TASK, start_states=starts, seed=0, action_repeat=3)(GreedyPolicy(exp.fqi))
        recorded = record_policy(exp.config, counting, tmp_path / "best.rrd", start=0)
    finally:
        exp.close()
    assert recorded["steps"] == held.steps[0] and counting.calls == -(-recorded["steps"] // 3)  # one per decision


def test_replay_writes_a_training_episode_recording(runs, tmp_path):
    from brl_mujoco.record import verify_recording

    path = tmp_path / "ep1.rrd"
    done = brl("replay", runs["ref"], "--episode", "1", "--out", path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(path) and "differs" not in done.stderr
    verify_recording(path)


def test_bad_input_fails_with_exit_2_and_touches_nothing(runs, tmp_path):
    ref = runs["ref"]
    corrupt = tmp_path / "corrupt"
    shutil.copytree(ref, corrupt)
    state = corrupt / "checkpoint" / "state.json"
    state.write_text(state.read_text()[:-40])
    bad_weights = tmp_path / "bad_weights"
    shutil.copytree(ref, bad_weights)
    for w in (bad_weights / "checkpoint").glob("q-*.safetensors"):
        w.write_bytes(w.read_bytes()[:-8] + b"garbage!")
    not_a_run = tmp_path / "empty"
    not_a_run.mkdir()
    bench_dir = tmp_path / "benchmarks"
    bench_dir.mkdir()
    (bench_dir / "tiny.py").write_text("import json, sys\nprint(json.dumps({'ok': True, 'args': sys.argv[1:]}))\n")
    def saved(d: Path) -> dict[Path, bytes]:  # the lock file aside, which a `brl train` rewrites with its PID
        return {p: p.read_bytes() for p in d.rglob("*") if p.is_file() and p.name != ".lock"}

    snapshot = {d: saved(d) for d in (ref, corrupt, bad_weights)}
    cases = {
        "task": (["train", "brl/NoSuchTask-v0"], ["unknown task", "brl/MountainCar-v0"]),
        "learner": (["train", TASK, "--learner", "sarsa"], ["unknown learner", "nfq-qbatch"]),
        "episodes": (["train", TASK, "--episodes", "0"], ["--episodes", "greater than or equal to 1"]),
        "set-key": (["train", TASK, "--set", "learner.epsilonn=0.1"], ["epsilonn", "allowed", "exploration"]),
        "set-type": (["train", TASK, "--set", "learner.discount_horizon=high"], ["learner.discount_horizon", "1.0"]),
        "set-param": (["train", TASK, "--set", "learner.regressor.n_epochs=-3"], ["n_epochs"]),
        "set-section": (["train", TASK, "--set", "learner.regressor.n_epoch=3"], ["[regressor.n_epoch]", "n_epochs"]),
        "exists": (["train", *TINY, "--out", str(ref)], ["already exists", "--resume"]),
        "not-a-run": (["train", "--resume", str(not_a_run)], ["not a run directory", "config.json"]),
        "corrupt": (["train", "--resume", str(corrupt)], ["corrupt checkpoint", "state.json"]),
        "weights": (["train", "--resume", str(bad_weights)], ["corrupt checkpoint", "checksum"]),
        "conflict": (["train", "--resume", str(ref), "--episodes", "5"], ["conflict", "episodes"]),
        "record-every": (["train", "--resume", str(ref), "--record-every", "3"], ["conflict", "record_every 3", "2"]),
        "seed-range": (["train", TASK, "--seed", str(10**26)], ["seed", "4294967295", str(10**26)]),
        "episodes-range": (["train", TASK, "--episodes", "9" * 23], ["episodes", "1000000"]),
        "long-out": (["train", *TINY, "--out", str(tmp_path / ("x" * 300))], ["--out", "File name too long", "255"]),
        "evaluate": (["evaluate", str(not_a_run)], ["not a run directory"]),
        "replay": (["replay", str(ref), "--episode", "9"], ["no training episode 9", "1..3"]),
        "bench": (["bench", "nope", "--dir", str(bench_dir)], ["unknown benchmark", "tiny"]),
    }
    procs = {name: start(*args) for name, (args, _) in cases.items()}
    bench_ok = start("bench", "tiny", "--dir", bench_dir, "--", "--quick")
    for name, proc in procs.items():
        _, stderr = proc.communicate(timeout=120)
        lines = stderr.strip().splitlines()
        assert proc.returncode == 2, (name, proc.returncode, stderr)
        assert 1 <= len(lines) <= 2 and lines[0].startswith(f"brl {cases[name][0][0]}: error: "), (name, stderr)
        for needle in cases[name][1]:
            assert needle in stderr, (name, needle, stderr)
    stdout, stderr = bench_ok.communicate(timeout=60)
    assert bench_ok.returncode == 0, stderr
    assert json.loads(stdout) == {"ok": True, "args": ["--quick"]}
    for d, files in snapshot.items():
        assert saved(d) == files, d
    assert not (tmp_path / "runs").exists() and list(not_a_run.iterdir()) == []


def test_reproduce_rejects_a_bad_sweep_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("tasks = 3\n")
    done = brl("reproduce", "--sweep-file", bad, "--out", tmp_path / "out")
    assert done.returncode == 2 and done.stderr.startswith("brl reproduce: error: ") and "bad.toml" in done.stderr
    assert not (tmp_path / "out").exists()


def test_reproduce_off_a_terminal_logs_a_line_per_finished_run(tmp_path):
    sweep = tmp_path / "one.toml"
    sweep.write_text('tasks = ["CartPoleBalance"]\nseeds = [0]\nepisodes = 1\n'
                     "[learners.trees]\nregressor = { n_estimators = 2 }\n")  # fmt: skip
    done = brl("reproduce", "--sweep-file", sweep, "--out", tmp_path / "out", "--workers", "1", "--no-plots",
               "--results", tmp_path / "r.json")  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert re.search(r"^sweep 1/1: CartPoleBalance-v0/trees/seed-0 ok in \d+ s$", done.stderr, re.MULTILINE), done.stderr


def test_list_names_tasks_variants_and_learners():
    done = brl("list", "--json")
    assert done.returncode == 0, done.stderr
    listing = json.loads(done.stdout)
    ids = {t["id"]: t for t in listing["tasks"]}
    assert "brl/MountainCar-v0" in ids and "brl/MountainCarStochastic-v0" in ids["brl/MountainCar-v0"]["variants"]
    learners = listing["learners"]
    assert set(shipped_learners()) == set(learners) and "nfq-qbatch" in learners
    tasks = [t["id"].split("/")[1].rsplit("-v", 1)[0] for t in listing["tasks"]]
    assert not [(n, t) for n in learners for t in tasks if t.lower() in n.replace("-", "").lower()]  # none names a task
    descriptions = [v["description"] for v in learners.values()]
    assert all(descriptions) and len(set(descriptions)) == len(descriptions)  # each its own line


def test_trees_resume_by_replaying_fqi_is_exact(tmp_path):
    """Regressors without pickle-free state resume by replaying the FQI updates over the saved batch."""
    learner = LearnerConfig(
        regressor=RegressorConfig("extra_trees", {"n_estimators": 5, "min_samples_leaf": 2}),
        update_rule=UpdateRuleConfig("q_learning"),
        action_encoding="per_action",
        iterations_per_episode=2,
    )
    config = ExperimentConfig("brl/CartPoleBalance-v0", learner, episodes=3, seed=3, eval_every=1)

    def train(path: Path, episodes: int, exp: Experiment | None = None) -> Experiment:
        run = RunDir(path) if exp is not None else RunDir.create(path, config)
        exp = exp or Experiment(config)
        while exp.episode < episodes:
            exp.run_episode(snapshot=snapshot_regressors)
            run.save_episode(exp)
        return exp

    full = train(tmp_path / "full", 3)
    part = train(tmp_path / "part", 2)
    part.close()
    run = RunDir.open(tmp_path / "part")
    checkpoint = run.load_checkpoint(config)
    assert checkpoint.episodes == 2 and checkpoint.regressors is None  # trees: no weights saved
    resumed = Experiment(config)
    run.restore(resumed, checkpoint)
    train(tmp_path / "part", 3, resumed)
    strip = [{k: v for k, v in vars(m).items() if k != "wall_seconds"} for m in full.metrics]
    assert [{k: v for k, v in vars(m).items() if k != "wall_seconds"} for m in resumed.metrics] == strip
    starts = full.spec.evaluation.start_states
    assert np.array_equal(full.fqi.q_values(starts), resumed.fqi.q_values(starts))
    _, best, _ = run.load_best_policy()  # rebuilt from best_policy/batch-*.npz
    assert best.fqi.regressors_ is not None and full.best is not None
    assert np.array_equal(best.fqi.greedy_actions(starts), best_q_function(full).greedy_actions(starts))
    for exp in (full, resumed, best):
        exp.close()


def test_averaged_nfq_saves_every_averaged_fit_and_loads_the_same_q(tmp_path):
    """With averaged_fits the policy is several networks; the weights file holds them all."""
    learner = LearnerConfig(regressor=RegressorConfig("neural", {"hidden_layer_sizes": (5,), "n_epochs": 5, "n_threads": 1}),
                            iterations_per_episode=2, averaged_fits=3)  # fmt: skip
    config = ExperimentConfig(TASK, learner, episodes=2, seed=0, eval_every=1)
    run, exp = RunDir.create(tmp_path / "run", config), Experiment(config)
    while exp.episode < config.episodes:
        exp.run_episode(snapshot=snapshot_regressors)
        run.save_episode(exp)
    assert len(exp.fqi.regressors_) == 3
    policy = json.loads((tmp_path / "run" / "best_policy" / "policy.json").read_text())
    assert policy["kind"] == "weights" and len(policy["regressors"]) == len(exp.best_state)
    _, loaded, _ = RunDir(tmp_path / "run").load_best_policy()
    starts = exp.spec.evaluation.start_states
    np.testing.assert_array_equal(loaded.fqi.q_values(starts), best_q_function(exp).q_values(starts))
    for e in (exp, loaded):
        e.close()


def test_atomic_writes_leave_the_old_file_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "state.json"
    atomic_write_text(target, "old")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_text(target, "new")
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["state.json"]


def test_settings_overrides_are_checked():
    from brl_mujoco.cli import UserError, apply_settings

    raw = json.loads(ExperimentConfig(TASK).to_json())
    out = apply_settings(
        raw,
        [
            "learner.regressor.n_epochs=20",
            "learner.exploration.epsilon=0.2",
            "stop_when_solved=true",
            "learner.update_rule.type=watkins_q_lambda",
            "learner.update_rule.lam=0.5",
        ],
    )
    config = ExperimentConfig.from_json(json.dumps(out))
    assert config.learner.regressor.params["n_epochs"] == 20 and config.learner.exploration.params["epsilon"] == 0.2
    assert config.stop_when_solved is True and config.learner.update_rule == UpdateRuleConfig("watkins_q_lambda", {"lam": 0.5})
    for bad in ("learner.epsilon=yes", "nope=1", "learner.exploration=3", "episodes=2.5", "novalue", "task=x"):
        with pytest.raises(UserError):
            apply_settings(json.loads(ExperimentConfig(TASK).to_json()), [bad])
