"""Learner files (`learners/*.toml`): every one builds on every task, and bad files are one-line errors."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from sklearn.base import clone

from brl_mujoco import list_tasks
from brl_mujoco.build import build_learner
from brl_mujoco.config import ExperimentConfig, LearnerFileError, learner_names, load_learner, shipped_learners
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.learn.acceptance import AcceptanceGatedFQI
from brl_mujoco.learn.fqi import FittedQIteration
from brl_mujoco.learn.model_based import ModelBasedFQI
from brl_mujoco.paths import learners_dir

TASKS = sorted(t.env_id for t in list_tasks() if not t.stochastic)


def test_the_shipped_learners_span_the_thesis_families():
    learners = shipped_learners()
    assert 12 <= len(learners) <= 16 and learner_names() == sorted(learners)
    assert {lc.regressor.type for lc in learners.values()} == {"neural", "extra_trees", "gp", "local_gp"}
    neural_rules = {lc.update_rule.type for lc in learners.values() if lc.regressor.type == "neural"}
    assert neural_rules == {"q_learning", "q_batch", "n_step", "watkins_q_lambda"}
    assert {lc.model.type for lc in learners.values() if lc.model} == {"gp", "ensemble"}
    for name, lc in learners.items():
        assert lc.name == name and lc.description, name


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")  # 8 random points
@pytest.mark.parametrize("name", learner_names())
def test_every_learner_file_builds_on_every_task_and_its_regressor_fits(name):
    """The builder resolves the file's seconds on each task and its regressor takes its settings."""
    learner = load_learner(name)
    rng = np.random.default_rng(0)
    for task in TASKS:
        spec = get_spec(task)
        config = ExperimentConfig(task, learner)
        built = build_learner(config, spec)
        fqi = built.fqi
        inner = fqi.fqi if isinstance(fqi, ModelBasedFQI) else fqi
        inner = inner.fqi if isinstance(inner, AcceptanceGatedFQI) else inner
        assert isinstance(inner, FittedQIteration) and inner.n_actions == spec.n_actions, task
        assert inner.gamma == pytest.approx(config.gamma**config.action_repeat)
        assert (inner.hint_states is not None) == (learner.hint_to_goal > 0), task
        n_inputs = spec.n_features + (spec.actions.shape[1] if learner.action_encoding == "input" else 0)
        clone(inner.regressor).fit(rng.uniform(-1, 1, (8, n_inputs)), rng.uniform(0, 1, 8))


def test_a_child_file_merges_into_its_parent_key_by_key(tmp_path):
    child = tmp_path / "wide.toml"
    child.write_text('extends = "nfq-qbatch"\ndescription = "wider"\n[regressor]\nhidden_layer_sizes = [64, 64]\n')
    learner = load_learner(child)
    parent = load_learner("nfq-qbatch")
    assert learner.name == "wide" and learner.description == "wider"
    assert learner.regressor.params == {**parent.regressor.params, "hidden_layer_sizes": (64, 64)}
    assert learner.update_rule == parent.update_rule and learner.exploration == parent.exploration
    # A parent beside the child is found before a shipped one of the same name.
    (tmp_path / "nfq-qbatch.toml").write_text('extends = "nfq"\niterations_per_episode = 9\n')
    assert load_learner(child).iterations_per_episode == 9
    # Another regressor type starts its parameters afresh instead of inheriting the network's.
    trees = tmp_path / "trees-child.toml"
    trees.write_text('extends = "nfq"\n[regressor]\ntype = "extra_trees"\nn_estimators = 3\n')
    assert load_learner(trees).regressor.params == {"n_estimators": 3}


BAD_FILES = {
    "unknown-key": ('extends = "nfq"\nepsilon = 0.2\n', "[epsilon] unknown key; allowed: ["),
    "unknown-section-key": ('extends = "nfq"\n[regressor]\nn_epoch = 5\n', "[regressor.n_epoch] not a parameter of"),
    "wrong-type": ('extends = "nfq"\niterations_per_episode = "many"\n',
                   "[iterations_per_episode] expected an integer >= 1, got 'many'"),
    "out-of-range": ('extends = "nfq"\ndiscount_horizon = -1.0\n', "[discount_horizon] expected a finite number > 0"),
    "bad-choice": ('extends = "nfq"\n[model]\ntype = "oracle"\n', "[model.type] expected one of ['gp', 'ensemble']"),
    "missing-parent": ('extends = "no-such-learner"\n', "[extends] no learner 'no-such-learner'"),
    "cycle": ('extends = "cycle"\n', "[extends] cycle: cycle -> cycle"),
    "not-toml": ("discount_horizon = \n", "[file] not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_a_bad_learner_file_names_the_file_and_the_key(tmp_path, case):
    text, message = BAD_FILES[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    with pytest.raises(LearnerFileError) as e:
        load_learner(path)
    assert str(e.value).startswith(f"{path}: [") and message in str(e.value) and "\n" not in str(e.value)


def test_an_indirect_cycle_is_named_with_its_chain(tmp_path):
    (tmp_path / "a.toml").write_text('extends = "b"\n')
    (tmp_path / "b.toml").write_text('extends = "a"\n')
    with pytest.raises(LearnerFileError, match=r"\[extends\] cycle: a -> b -> a"):
        load_learner(tmp_path / "a.toml")


def test_an_unknown_learner_name_lists_the_shipped_ones():
    with pytest.raises(LearnerFileError, match=r"unknown learner; shipped: \['gp'"):
        load_learner("sarsa")


def test_learner_files_state_no_measured_figures():
    """A comment says what a key does: no percentages, costs or 'measured' in the shipped files."""
    for path in sorted(learners_dir().glob("*.toml")):
        text = path.read_text()
        assert "%" not in text and "measured" not in text.lower(), path.name


ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def test_the_cli_runs_a_users_learner_file_and_refuses_bad_ones_writing_nothing(tmp_path):
    """`brl train --learner my.toml` trains with it; each bad file exits 2 with one line and no run directory."""
    mine = tmp_path / "mine.toml"
    mine.write_text('extends = "nfq-qbatch"\ndescription = "tiny"\n[regressor]\nn_epochs = 5\n')
    bad = {}
    for case, (text, message) in BAD_FILES.items():
        (tmp_path / f"{case}.toml").write_text(text)
        bad[case] = message
    cli = [sys.executable, "-m", "brl_mujoco.cli", "train", "brl/PendulumSwingup-v0", "--episodes", "1"]
    procs = {case: subprocess.Popen([*cli, "--learner", str(tmp_path / f"{case}.toml"), "--out", str(tmp_path / case)],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
             for case in bad}  # fmt: skip
    good = subprocess.run([*cli, "--learner", str(mine), "--out", str(tmp_path / "run")], capture_output=True, text=True,
                          env=ENV, timeout=300, check=False)  # fmt: skip
    assert good.returncode == 0, good.stderr
    saved = ExperimentConfig.from_json((tmp_path / "run" / "config.json").read_text())
    assert saved.learner == load_learner(mine) and saved.learner.regressor.params["n_epochs"] == 5
    for case, proc in procs.items():
        _, stderr = proc.communicate(timeout=120)
        lines = stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, (case, stderr)
        assert lines[0].startswith(f"brl train: error: {tmp_path / case}.toml: [") and bad[case] in lines[0], lines
        assert not Path(tmp_path / case).exists(), case
