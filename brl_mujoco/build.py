"""From a config to a learner: the regressor, the FQI, the acceptance gate, the model, the exploration.

`build_learner` is the one place where a learner file's sections meet a task: the learner's
seconds become decisions with the task's control period (`ExperimentConfig`), the task's sets
become the hint states, cost-to-go bounds and planning outcomes, and its angle features the
models' wrapped inputs. The learners in `brl_mujoco.learn` never see an environment.

Determinism: every regressor and model gets ``random_state = seed`` and the hint states come
from generators seeded by ``[seed, 2**31]`` and ``[seed, 2**31 + 1]``, so a built learner is a
pure function of its config.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from brl_mujoco.agents import BoltzmannPolicy, EpsilonGreedyPolicy, GPOptimismPolicy, StateActionCounts, UCB1Policy
from brl_mujoco.config import (
    AcceptanceConfig,
    ExperimentConfig,
    ExplorationConfig,
    ModelConfig,
    RegressorConfig,
    SearchConfig,
)
from brl_mujoco.envs.spec import TaskSpec
from brl_mujoco.envs.task_maths import cost_to_go_bounds, failure_hint_states, goal_hint_states, periodic_features
from brl_mujoco.learn.fqi import FittedQIteration
from brl_mujoco.learn.update_rules import make_update_rule

__all__ = ["Learner", "build_learner", "make_exploration", "make_regressor", "regressor_input_scales"]


@dataclass
class Learner:
    """A built learner: the Q-learner the loop updates, its exploring policy and the visit counts it reads.

    Attributes:
        fqi: a `FittedQIteration`, or an `AcceptanceGatedFQI` / `ModelBasedFQI` around one.
        exploration: the exploring policy ``(obs, rng) -> actions``.
        counts: the state-action visit counts N(s, a) the exploration reads (None if it reads none);
            the caller adds every collected episode.
    """

    fqi: Any
    exploration: Any
    counts: StateActionCounts | None


def regressor_input_scales(spec: TaskSpec, action_encoding: str, units: str) -> np.ndarray:
    """Per regressor input, what a GP kernel's length scales are multiplied by (`RegressorConfig`).

    ``"range"``: each input's range width (the observation box, then the commands' spread);
    ``"task"``: the task's `TaskSpec.feature_scales`, then a tenth of the commands' spread.
    """
    spread = np.ptp(spec.actions, axis=0)
    if units == "range":
        states, actions = spec.observation_high - spec.observation_low, spread
    else:
        states, actions = spec.feature_scales, spread / 10.0
    return np.concatenate([states, actions]) if action_encoding == "input" else states


def make_regressor(regressor: RegressorConfig, seed: int, n_inputs: int, input_scales: np.ndarray | None = None) -> Any:
    """The unfitted regressor a ``[regressor]`` section names (`n_inputs`: the regressor's inputs).

    GP parameters (``kernel`` spec or ``"cls2"``, ``hyperparameters`` ``"fixed"`` or
    ``"marginal_likelihood"``, ``length_scale_units``) are read by `brl_mujoco.learn.gp.gp_regressor_params`;
    `input_scales` (`regressor_input_scales`) is what ``"range"`` and ``"task"`` units scale by.
    """
    params = dict(regressor.params)
    if regressor.type in ("gp", "local_gp"):
        from brl_mujoco.learn.gp import gp_regressor_params

        if params.get("length_scale_units") == "task":  # scaled by the task's own scales, as "range" by widths
            params["length_scale_units"] = "range"
        params = gp_regressor_params(params, n_inputs, input_scales)
    if regressor.type == "neural":
        from brl_mujoco.learn.neural import NeuralQRegressor  # torch only when asked for

        return NeuralQRegressor(**{"random_state": seed, **params})
    if regressor.type == "extra_trees":
        from sklearn.ensemble import ExtraTreesRegressor

        return ExtraTreesRegressor(**{"random_state": seed, "n_jobs": 1, **params})
    if regressor.type == "gp":
        # scikit-learn's GP regressor, reusing factorisations across FQI's iterations (same bits).
        from brl_mujoco.learn.gp import CachedGaussianProcessRegressor

        return CachedGaussianProcessRegressor(**{"random_state": seed, **params})
    if regressor.type == "local_gp":
        from brl_mujoco.learn.gp import LocalGPRegressor

        return LocalGPRegressor(**{"random_state": seed, **params})
    raise ValueError(f"unknown regressor {regressor.type!r}; allowed: ['extra_trees', 'gp', 'local_gp', 'neural']")


def build_learner(config: ExperimentConfig, spec: TaskSpec) -> Learner:
    """The learner of `config` on `spec`'s task: FQI, then the gate and the model around it, then the exploration.

    Raises:
        ValueError: a setting the task cannot serve (hints without goal states, a discount
            horizon shorter than the control period, a model key the learner refuses).
    """
    learner, seed = config.learner, config.seed
    goal = goal_hint_states(spec, learner.hint_to_goal, np.random.default_rng([seed, 2**31]))
    failure = failure_hint_states(spec, learner.hint_to_failure, np.random.default_rng([seed, 2**31 + 1]))
    hints = np.concatenate([goal, failure]) if len(goal) + len(failure) else None
    hint_costs = np.repeat([0.0, spec.failure_cost], [len(goal), len(failure)])
    n_inputs = spec.n_features + (spec.actions.shape[1] if learner.action_encoding == "input" else 0)
    units = learner.regressor.params.get("length_scale_units", "input")
    scales = regressor_input_scales(spec, learner.action_encoding, units) if units in ("range", "task") else None
    gamma = config.gamma
    fqi: Any = FittedQIteration(
        make_regressor(learner.regressor, seed, n_inputs, scales), spec.n_actions, objective="cost",
        update_rule=make_update_rule(learner.update_rule.type, **learner.update_rule.params),
        gamma=gamma**config.action_repeat,
        n_iterations=learner.iterations_per_episode, action_encoding=learner.action_encoding,
        action_features=spec.actions, hint_states=hints, averaged_fits=learner.averaged_fits,
        hint_targets=hint_costs if len(failure) else None,
        value_bounds=cost_to_go_bounds(spec, gamma) if learner.bounded_values else None,
    )  # fmt: skip
    if learner.acceptance is not None:
        fqi = _acceptance_gated(fqi, learner.acceptance, config, spec)
    if learner.model is not None:  # plans in a learned model; the experiment's batch stays real-only
        fqi = _model_based(fqi, learner.model, config, spec)
    exploration, counts = make_exploration(learner.exploration, fqi, spec, gp=learner.regressor.type in ("gp", "local_gp"))
    return Learner(fqi, exploration, counts)


def make_exploration(exploration: ExplorationConfig, fqi: Any, spec: TaskSpec | None,
                     gp: bool = False) -> tuple[Any, StateActionCounts | None]:  # fmt: skip
    """The exploring policy an ``[exploration]`` section names, and the visit counts N(s, a) it reads (or None).

    The policies act on the learner's ``exploring_q_values`` where it has them (a model-based
    learner whose decision-time plans explore optimistically), else on its Q-values. The counts
    (a grid of ``bins`` cells per feature over the observation box) are the caller's to update
    with every collected episode. GP optimism (`gp`: the regressor is a GP) uses the GP's
    predictive std of Q in cost form, argmin_a Q_mu - c Q_sigma / N(s, a); before the first fit
    Q_sigma is taken as 1.
    """
    p = exploration.resolved()
    q_function = getattr(fqi, "exploring_q_values", fqi)
    if exploration.type == "epsilon_greedy":
        return EpsilonGreedyPolicy(q_function, p["epsilon"], decay_rate=p["decay"], min_epsilon=p["min_epsilon"]), None
    if exploration.type == "boltzmann":
        return BoltzmannPolicy(q_function, p["temperature"]), None
    counts = StateActionCounts(spec.observation_low, spec.observation_high, spec.n_actions, bins=int(p["bins"]))
    if exploration.type == "ucb1":
        return UCB1Policy(q_function, counts, c=p["c"]), counts
    if not gp:
        raise ValueError("exploration 'gp_optimism' needs a GP regressor ('gp' or 'local_gp')")

    def q_mean_std(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        std = fqi.q_std(obs)
        return fqi.q_values(obs), (np.ones((len(obs), fqi.n_actions)) if std is None else std)

    return GPOptimismPolicy(q_mean_std, counts, c=p["c"]), counts


def _search(search: SearchConfig | None, config: ExperimentConfig) -> dict[str, Any]:
    """A search section as `lookahead_q`'s keyword arguments: its seconds in decisions, unset keys left out."""
    if search is None:
        return {}
    out = {}
    for key, value in vars(search).items():
        if value is None:
            continue
        if key in ("horizon", "guide_horizon"):
            value = config.decisions(value)
        elif isinstance(value, SearchConfig):
            value = _search(value, config)
        out[key] = value
    return out


def _model_based(fqi: Any, model: ModelConfig, config: ExperimentConfig, spec: TaskSpec) -> Any:
    """`fqi` (or the acceptance gate around it) in model learning and planning, with the task's
    (not learned) cost and terminal sets.

    With a decision period k > 1 the model learns one decision per transition (it is fitted on
    `Batch.decisions`) and only sees where a hold ends; such a transition is costed as if the
    set its end state lies in had held for the whole hold (``sum_{i<k} gamma^i`` step or goal
    costs), and a terminal one pays its terminal cost once.
    """
    from brl_mujoco.envs.task import Outcome
    from brl_mujoco.learn.model_based import ModelBasedFQI

    hold = float(sum(config.gamma**i for i in range(config.action_repeat)))

    def outcome(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        o = Outcome.of(spec, states)
        return np.where(o.terminal, o.cost, hold * o.cost), o.terminal  # hold == 1 without a decision period

    keys: dict[str, Any] = {"type": model.type, "params": dict(model.params), "planner": model.planner,
                            "planner_params": dict(model.planner_params), "synthetic_ratio": model.synthetic_ratio,
                            "horizon": config.decisions(model.horizon), "tau": model.tau,
                            "max_rounds": model.max_rounds}  # fmt: skip
    if model.lookahead is not None:
        keys["lookahead"] = _search(model.lookahead, config)
    if model.imagination is not None:
        imagination = {k: v for k, v in vars(model.imagination).items() if v is not None}
        if "horizon" in imagination:
            imagination["horizon"] = config.decisions(imagination["horizon"])
        imagination["search"] = _search(model.imagination.search, config)
        keys["imagination"] = imagination
    return ModelBasedFQI.from_config(fqi, keys, outcome, periodic=periodic_features(spec),
                                     observation_low=spec.observation_low, observation_high=spec.observation_high,
                                     start_low=spec.start.low, start_high=spec.start.high, seed=config.seed)  # fmt: skip


def _acceptance_gated(fqi: FittedQIteration, acceptance: AcceptanceConfig, config: ExperimentConfig,
                      spec: TaskSpec) -> Any:  # fmt: skip
    """`fqi` behind the acceptance gate, scored by the task's evaluation costs (in decisions, as the
    FQI learns them, where the decision period holds more than one control step)."""
    from brl_mujoco.data import Batch
    from brl_mujoco.envs.task import FAILURE, GOAL, Outcome
    from brl_mujoco.learn.acceptance import AcceptanceGatedFQI
    from brl_mujoco.learn.model_based import make_transition_model

    n_starts, seed = acceptance.n_starts, config.seed
    try:
        model = make_transition_model(acceptance.model, {"random_state": seed, **acceptance.params},
                                      periodic=periodic_features(spec), action_features=spec.actions)  # fmt: skip
    except TypeError as e:
        raise ValueError(f"acceptance params: {e}") from None
    test, hold = spec.evaluation, config.action_repeat

    def outcome(states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # The Evaluator's costs: none in the goal, failure_cost for a failed path. A model step is one
        # decision of `hold` control steps, costed as if its end state's set had held throughout.
        o = Outcome.of(spec, states)
        return np.where(o.entered == GOAL, 0.0, hold * test.step_cost), o.terminal, o.entered == FAILURE

    def visited_starts(batch: Batch, rng: np.random.Generator) -> np.ndarray:
        visited = batch.real().obs
        return np.concatenate([rng.uniform(spec.start.low, spec.start.high, size=(n_starts, spec.n_features)),
                               visited[rng.integers(0, len(visited), n_starts)]])  # fmt: skip

    test_low, test_high = test.start_states.min(axis=0), test.start_states.max(axis=0)

    def evaluation_starts(batch: Batch, rng: np.random.Generator) -> np.ndarray:
        # Fresh draws in the box the evaluation starts span: their distribution, never those states.
        return rng.uniform(test_low, test_high, size=(2 * n_starts, spec.n_features))

    starts = evaluation_starts if acceptance.starts == "evaluation" else visited_starts
    horizon = -(-test.horizon // hold)  # the evaluation's horizon in decisions
    return AcceptanceGatedFQI(fqi, model, outcome, starts, horizon=horizon, failure_cost=test.failure_cost,
                              observation_low=spec.observation_low, observation_high=spec.observation_high,
                              random_state=seed, quorum=acceptance.quorum)  # fmt: skip
