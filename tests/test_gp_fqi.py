"""GP-FQI and Local-GP-FQI learning, GP optimism exploration, the hyperparameter grid search, bad input.

Learning budgets (seeded, deterministic): each learning test trains a fixed number of episodes
without evaluating, then evaluates the greedy policy once on all of the task's fixed evaluation
start states (1000 for the mountain car, 100 for the pendulum). Evaluating only at the end keeps
the test cheap: a mountain-car evaluation of a policy that never reaches the goal simulates
1000 x 300 steps.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning
from threadpoolctl import threadpool_limits

from brl_mujoco.agents import GPOptimismPolicy, StateActionCounts
from brl_mujoco.build import make_regressor
from brl_mujoco.config import ExperimentConfig, LearnerConfig, LearnerFileError, RegressorConfig, shipped_learners
from brl_mujoco.data import Batch
from brl_mujoco.experiment import Experiment
from brl_mujoco.grid_search import GridResult, GridSpec, markdown_table, rank, run_grid, write_csv
from brl_mujoco.learn import gp as gp_module
from brl_mujoco.learn.fqi import FittedQIteration
from brl_mujoco.learn.gp import LocalGPRegressor, gp_regressor_params, set_hyperparameter_bounds

MC, PENDULUM = "brl/MountainCar-v0", "brl/PendulumSwingup-v0"


@pytest.fixture(autouse=True)
def _single_blas_thread():
    # Small GP solves: BLAS threads cost more than they give on a busy 2-core machine.
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def train_then_evaluate(task: str, learner: LearnerConfig, episodes: int, seed: int = 0) -> tuple[Experiment, float]:
    experiment = Experiment(ExperimentConfig(task, learner, episodes=episodes, seed=seed))
    try:
        for k in range(episodes):
            metrics = experiment.run_episode(evaluate=k + 1 == episodes)
    finally:
        experiment.close()
    return experiment, metrics.success_rate


# ------------------------------------------------------------------ learning


# (learner, task, episodes): the stated budget of each seeded learning test.
LEARNING_CASES = [
    ("gp", MC, 8),
    ("gp", PENDULUM, 12),
    ("local-gp", MC, 8),
    ("local-gp", PENDULUM, 12),
]


@pytest.mark.parametrize(("name", "task", "episodes"), LEARNING_CASES)
def test_gp_fqi_solves(name, task, episodes):
    _, success = train_then_evaluate(task, shipped_learners()[name], episodes)
    assert success >= 0.95


# ------------------------------------------------------------------ hyperparameter modes


def test_fixed_and_marginal_likelihood_modes_are_selectable():
    params = {"kernel": "C(1.0) * Matern(length_scale=0.5, nu=2.5) + WhiteKernel(0.01)"}
    fixed = make_regressor(RegressorConfig("gp", {**params, "hyperparameters": "fixed"}), 0, 2)
    assert fixed.optimizer is None and all(h.fixed for h in fixed.kernel.hyperparameters)
    ml = make_regressor(RegressorConfig("gp", {**params, "hyperparameters": "marginal_likelihood"}), 0, 2)
    assert ml.optimizer == "fmin_l_bfgs_b" and not any(h.fixed for h in ml.kernel.hyperparameters)
    # A spec that fixes its bounds still gets them freed for the marginal likelihood...
    freed = set_hyperparameter_bounds(fixed.kernel, "marginal_likelihood")
    assert not any(h.fixed for h in freed.hyperparameters)
    # ... and the fitted kernel moves away from the given values on data that asks for it.
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (60, 2))
    y = np.sin(6 * X[:, 0])
    with pytest.warns(ConvergenceWarning):  # noise-free data: the noise level goes to its lower bound
        fitted = ml.fit(X, y).kernel_
    assert fitted.get_params()["k1__k2__length_scale"] != pytest.approx(0.5)
    assert fixed.fit(X, y).kernel_.get_params()["k1__k2__length_scale"] == pytest.approx(0.5)


def test_range_units_scale_length_scales_per_input():
    params = gp_regressor_params(
        {"kernel": "Matern(length_scale=0.1, nu=2.5)", "length_scale_units": "range"}, 2, np.array([2.0, 10.0])
    )
    assert np.allclose(params["kernel"].length_scale, [0.2, 1.0])
    # The experiment feeds the observation box (and the action range with input encoding).
    gp = shipped_learners()["gp"]
    ranged = {"kernel": "Matern(0.1)", "length_scale_units": "range"}
    learner = gp.replace(regressor={**gp.to_dict()["regressor"], **ranged}, action_encoding="input")
    experiment = Experiment(ExperimentConfig(MC, learner, episodes=1))
    try:
        scales = experiment.fqi.regressor.kernel.length_scale
        assert np.allclose(scales, [0.22, 1.2, 0.8])  # position, velocity, force ranges x 0.1
    finally:
        experiment.close()


@pytest.mark.parametrize(("task", "scales"), [(MC, [0.3, 1.0]), ("brl/CartPoleBalance-v0", [0.628, 2.0, 0.48, 2.0])])
def test_task_units_take_the_tasks_length_scales(task, scales):
    """"task" units: the mountain car's [learning] length scales; elsewhere a tenth of each feature's range."""
    experiment = Experiment(ExperimentConfig(task, shipped_learners()["gp"], episodes=1))
    try:
        assert np.allclose(experiment.fqi.regressor.kernel.k1.k2.length_scale, scales, atol=1e-3)
    finally:
        experiment.close()


# ------------------------------------------------------------------ factor reuse across FQI iterations


def _episodes_batch(n_episodes: int = 6, length: int = 40, n_actions: int = 3) -> Batch:
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (n_episodes, length + 1, 3)).cumsum(axis=1) * 0.1
    n = n_episodes * length
    return Batch(obs=obs[:, :-1].reshape(n, 3), action=rng.integers(0, n_actions, n), cost=rng.uniform(0, 1, n),
                 next_obs=obs[:, 1:].reshape(n, 3), terminal=np.zeros(n, bool),
                 truncated=np.tile(np.arange(length) == length - 1, n_episodes),
                 episode_id=np.repeat(np.arange(n_episodes), length), step=np.tile(np.arange(length), n_episodes))  # fmt: skip


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize(("name", "reused"), [("gp", True), ("local-gp", True), ("gp-ml", False)])
def test_fqi_reuses_gp_factors_with_the_same_bits(monkeypatch, name, reused):
    """One FQI update with factor reuse gives the bits of fitting every GP from scratch (the ``gp``
    and ``gp-optimism`` means and stds, Local-GP); the marginal-likelihood learner reuses nothing."""
    learner = shipped_learners()[name]
    params = {**learner.regressor.params, "max_region_size": 50} if name == "local-gp" else learner.regressor.params
    regressor = make_regressor(dataclasses.replace(learner.regressor, params=params), 0, 3, np.array([0.5, 0.5, 1.0]))
    batch = _episodes_batch()
    queries = batch.obs[:25]

    def update(reuse: bool) -> tuple[FittedQIteration, dict[str, int] | None]:
        monkeypatch.setattr(gp_module, "REUSE_FACTORISATIONS", reuse)
        fqi = FittedQIteration(regressor, 3, objective="cost", gamma=0.9, n_iterations=3, action_encoding="per_action")
        with gp_module.reuse_factorisations() as scope:  # FQI's own scope joins this one: its hits show
            fqi.update(batch)
        return fqi, None if scope is None else dict(scope.hits)

    (fresh, _), (cached, hits) = update(False), update(True)
    assert cached.losses_ == fresh.losses_
    assert np.array_equal(cached.q_values(queries), fresh.q_values(queries))
    assert np.array_equal(cached.q_std(queries), fresh.q_std(queries))
    assert (hits["factor"] > 0 and hits["cross_kernel"] > 0) if reused else hits == {"factor": 0, "cross_kernel": 0}


# ------------------------------------------------------------------ exploration


def test_gp_optimism_exploration_uses_counts_and_std():
    learner = shipped_learners()["gp"].replace(exploration={"type": "gp_optimism", "c": 0.5})
    experiment = Experiment(ExperimentConfig(MC, learner, episodes=3))
    try:
        assert isinstance(experiment.exploration, GPOptimismPolicy)
        assert isinstance(experiment.counts, StateActionCounts)
        experiment.run_episode(evaluate=False)
        experiment.run_episode(evaluate=False)
        # Every collected transition is counted once.
        assert experiment.counts.table.sum() == len(experiment.batch)
        obs = experiment.batch.obs[:50]
        mu, sigma = experiment.exploration.q_mean_std(obs)
        assert mu.shape == sigma.shape == (50, 2) and np.all(sigma >= 0)
        # Cost form: argmin of Q_mu - c Q_sigma / N.
        expected = np.argmin(mu - 0.5 * sigma / np.maximum(experiment.counts(obs), 1.0), axis=1)
        assert np.array_equal(experiment.exploration(obs), expected)
    finally:
        experiment.close()


@pytest.mark.parametrize("name", ["boltzmann", "ucb1"])
def test_other_explorations_run(name):
    learner = shipped_learners()["gp"].replace(exploration={"type": name})
    experiment = Experiment(ExperimentConfig(PENDULUM, learner, episodes=2))
    try:
        experiment.run_episode(evaluate=False)
        experiment.run_episode(evaluate=False)
        assert len(experiment.batch) > 0
    finally:
        experiment.close()


def test_exploration_config_round_trips_through_json():
    learner = shipped_learners()["gp-optimism"]
    config = ExperimentConfig(MC, learner)
    assert ExperimentConfig.from_json(config.to_json()) == config


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"exploration": {"type": "curiosity"}}, r"\[exploration.type\] expected one of \['boltzmann'"),
        ({"exploration": {"type": "gp_optimism", "temperature": 1.0}},
         r"\[exploration.temperature\] not a parameter of exploration 'gp_optimism'; allowed: \['bins', 'c'\]"),
        ({"exploration": {"type": "epsilon_greedy", "epsilon": 2}}, r"\[exploration.epsilon\] expected a finite number"),
        ({"regressor": {"type": "extra_trees"}, "exploration": {"type": "gp_optimism"}}, "needs a GP regressor"),
    ],
)
def test_bad_exploration_is_a_clear_error(changes, match):
    with pytest.raises(LearnerFileError, match=match):
        shipped_learners()["gp"].replace(**changes)


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"kernel": "Matern(length_scale=0.5"}, "invalid kernel spec.*syntax error"),
        ({"kernel": "Gabor(1.0)"}, "unknown kernel 'Gabor'"),
        ({"kernel": "Matern(length_scale=[1.0, 2.0, 3.0])"}, "3 length scales for 2 GP inputs"),
        ({"hyperparameters": "bayesian"}, "hyperparameters must be one of"),
        ({"hyperparameters": "marginal_likelihood", "optimizer": None}, "needs an optimizer"),
        ({"length_scale_units": "range"}, "needs the width of each"),
    ],
)
def test_bad_gp_params_are_clear_errors(params, match):
    with pytest.raises(ValueError, match=match):
        make_regressor(RegressorConfig("gp", params), 0, 2)


def _tiny_batch(actions: list[int]) -> Batch:
    n = len(actions)
    obs = np.linspace(-1, 1, 2 * n).reshape(n, 2)
    # One-step episodes, each ending in a terminal state.
    return Batch(obs=obs, action=np.array(actions), cost=np.full(n, 0.01), next_obs=obs, terminal=np.ones(n, bool),
                 truncated=np.zeros(n, bool), episode_id=np.arange(n), step=np.zeros(n, np.int64))  # fmt: skip


def test_an_action_too_rare_for_a_gp_is_valued_past_every_target_and_a_one_sample_gp_is_a_clear_error():
    regressor = make_regressor(shipped_learners()["gp"].regressor, 0, 2, np.array([0.3, 1.0]))
    fqi = FittedQIteration(regressor, 2, objective="cost", action_encoding="per_action")
    fqi.fit(_tiny_batch([0, 0, 0, 1]))  # action 1 has one sample: no GP of its own, valued past every target
    np.testing.assert_allclose(fqi.q_values(np.zeros((3, 2)))[:, 1], 1.01)  # targets all 0.01: spread taken as 1
    with pytest.raises(ValueError, match="at least 2 samples"):
        LocalGPRegressor(optimizer=None).fit(np.zeros((1, 2)), np.zeros(1))


# ------------------------------------------------------------------ grid search


def test_grid_spec_validation():
    base = {"task": MC, "length_scales": [0.1, 0.2], "signals": [1.0], "noises": [0.03]}
    spec = GridSpec.from_dict(base)
    assert spec.length_scales == (0.1, 0.2) and len(spec.points()) == 2
    assert GridSpec.from_dict({**base, "length_scales": [[0.1, 0.2]]}).length_scales == ((0.1, 0.2),)
    with pytest.raises(ValueError, match="grid axis 'signals' is empty"):
        GridSpec.from_dict({**base, "signals": []})
    with pytest.raises(ValueError, match=r"unknown grid spec key\(s\) \['length_scale'\]"):
        GridSpec.from_dict({**base, "length_scale": [0.1]})
    with pytest.raises(ValueError, match="missing"):
        GridSpec.from_dict({"task": MC, "signals": [1.0], "noises": [0.1]})
    with pytest.raises(ValueError, match="positive finite"):
        GridSpec.from_dict({**base, "noises": [0.0]})
    with pytest.raises(ValueError, match="GP learner"):
        GridSpec.from_dict({**base, "learner": "nfq"})


def test_grid_point_config_has_fixed_hyperparameters():
    spec = GridSpec(MC, length_scales=(0.2,), signals=(2.0,), noises=(0.1,), episodes=3, seeds=(4,))
    config = spec.config(0.2, 2.0, 0.1, seed=4)
    assert config.seed == 4 and config.episodes == 3
    regressor = make_regressor(config.learner.regressor, 0, 2, np.array([1.0, 1.0]))
    assert regressor.optimizer is None
    assert regressor.kernel.get_params()["k1__k1__constant_value"] == pytest.approx(4.0)
    assert regressor.kernel.get_params()["k2__noise_level"] == pytest.approx(0.01)
    # Plain values only: the config crosses the process boundary as JSON.
    assert ExperimentConfig.from_json(config.to_json()) == config


def test_tiny_grid_runs_in_processes_and_ranks(tmp_path):
    # 2 x 1 x 1 grid, 2 episodes each, on the cheap pendulum; spawn pool of 2 processes.
    spec = GridSpec(PENDULUM, length_scales=(0.08, 0.5), signals=(1.0,), noises=(0.03,), episodes=2)
    results = run_grid(spec, workers=2)
    assert [r.length_scale for r in results] != [] and {r.length_scale for r in results} == {0.08, 0.5}
    assert all(r.runs == 1 and 0.0 <= r.success_rate <= 1.0 and r.best_mean_test_cost > 0 for r in results)
    assert results == rank(results)
    # In-process run gives the same numbers (runs are pure functions of their config).
    serial = run_grid(spec, workers=1)
    strip = [dataclasses.replace(r, wall_seconds=0.0) for r in results]
    assert strip == [dataclasses.replace(r, wall_seconds=0.0) for r in serial]
    write_csv(results, tmp_path / "grid.csv")
    lines = (tmp_path / "grid.csv").read_text().splitlines()
    assert lines[0].startswith("rank,length_scale,signal,noise,episodes_to_solve") and len(lines) == 3
    table = markdown_table(results)
    assert table.splitlines()[0].startswith("| rank | length scale | signal | noise | episodes to solve")
    assert len(table.splitlines()) == 4


def test_rank_orders_by_success_then_cost_then_episodes():
    def result(success: float, cost: float, episodes: float | None) -> GridResult:
        return GridResult(0.1, 1.0, 0.1, episodes, int(episodes is not None), cost, success, 1, 0.0)

    a, b, c, d = result(1.0, 30.0, 5), result(1.0, 30.0, 3), result(1.0, 28.0, 9), result(0.5, 20.0, None)
    assert rank([a, b, c, d]) == [c, b, a, d]
    assert json.loads(json.dumps(dataclasses.asdict(d)))["episodes_to_solve"] is None  # plain values
