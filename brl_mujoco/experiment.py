"""The growing-batch experiment: the one place that wires envs, data, learn, agents, evaluate.

Protocol (BENCHMARKS.md section 3): collect an episode with the exploring policy, append it
to the batch, run fitted-Q iterations on the whole batch, evaluate the greedy policy on the
task's fixed evaluation start states, keep the best policy; repeat.

Determinism: episode k is collected with the environment reset to seed ``[seed, k]`` and a
policy generator from the same pair, and every regressor gets ``random_state = seed``, so a
run is a pure function of its config.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from brl_mujoco.agents import EpsilonGreedyPolicy, GreedyPolicy
from brl_mujoco.data import Batch, collect_episodes
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.evaluate import EvaluationResult, Evaluator
from brl_mujoco.learn.fqi import FittedQIteration
from brl_mujoco.learn.update_rules import make_update_rule

__all__ = ["LEARNERS", "EpisodeMetrics", "Experiment", "ExperimentConfig", "LearnerConfig", "make_regressor"]


@dataclass(frozen=True)
class LearnerConfig:
    """A fitted-Q learner: regressor, update rule, action encoding, exploration.

    Attributes:
        regressor: ``"neural"`` (NFQ), ``"extra_trees"`` (Ernst 2005), ``"gp"`` or ``"local_gp"``.
        regressor_params: keyword arguments of that regressor.
        update_rule: a name in `brl_mujoco.learn.update_rules.UPDATE_RULES`; `update_params` its arguments.
        action_encoding: ``"input"`` (the action's command as an extra input) or ``"per_action"``.
        gamma, iterations_per_episode: discount and fitted-Q iterations after each episode.
        epsilon, epsilon_decay, min_epsilon: epsilon-greedy exploration, decayed per episode.
        hint_to_goal: number of goal states sampled for NFQ's hint-to-goal (0: off).
        random_episodes: episodes collected with uniformly random actions before learning.
    """

    regressor: str = "neural"
    regressor_params: dict[str, Any] = field(default_factory=dict)
    update_rule: str = "q_batch"
    update_params: dict[str, Any] = field(default_factory=dict)
    action_encoding: str = "input"
    gamma: float = 0.95
    iterations_per_episode: int = 5
    epsilon: float = 0.3
    epsilon_decay: float = 1.0
    min_epsilon: float = 0.0
    hint_to_goal: int = 0
    random_episodes: int = 1


_NFQ = {"hidden_layer_sizes": (20, 20), "n_epochs": 200, "n_threads": 1}
LEARNERS: dict[str, LearnerConfig] = {
    "nfq": LearnerConfig("neural", _NFQ, "q_learning", hint_to_goal=100),
    "nfq-qbatch": LearnerConfig("neural", _NFQ, "q_batch", hint_to_goal=100),
    "nfq-watkins": LearnerConfig("neural", _NFQ, "watkins_q_lambda", {"lam": 0.8}, hint_to_goal=100),
    "trees": LearnerConfig(
        "extra_trees", {"n_estimators": 50, "min_samples_leaf": 2}, "q_learning", action_encoding="per_action"
    ),
    # CLS2's GP controller: one GP per action, Matern-5/2 + noise with fixed log-hyperparameters
    # (0.7, 0.9, 0.05), 10 fitted-Q cycles after every episode, epsilon 0.5.
    "gp": LearnerConfig(
        "gp", {"kernel": "cls2", "optimizer": None}, "q_learning", action_encoding="per_action",
        iterations_per_episode=10, epsilon=0.5,
    ),
    "local-gp": LearnerConfig(
        "local_gp", {"kernel": "cls2", "optimizer": None, "max_region_size": 300}, "q_learning",
        action_encoding="per_action", iterations_per_episode=10, epsilon=0.5,
    ),
}


@dataclass(frozen=True)
class ExperimentConfig:
    """One run: a task, a learner, a budget and a seed; round-trips through JSON."""

    task: str
    learner: LearnerConfig = field(default_factory=lambda: LEARNERS["nfq-qbatch"])
    episodes: int = 20
    seed: int = 0
    eval_every: int = 1
    stop_when_solved: bool = False

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> ExperimentConfig:
        raw = json.loads(text)
        learner = raw.pop("learner")
        params = learner.get("regressor_params", {})
        if "hidden_layer_sizes" in params:  # JSON has lists only; the regressor takes a tuple
            params["hidden_layer_sizes"] = tuple(params["hidden_layer_sizes"])
        return cls(learner=LearnerConfig(**learner), **raw)


@dataclass(frozen=True)
class EpisodeMetrics:
    """One row of the learning curve."""

    episode: int
    transitions: int
    interaction_seconds: float  # simulated seconds of real (non-synthetic) interaction so far
    episode_cost: float
    fqi_loss: float
    mean_test_cost: float
    success_rate: float
    failure_rate: float
    wall_seconds: float


def _kernel(spec: Any, n_features: int) -> Any:
    from brl_mujoco.learn.gp import cls2_kernel, parse_kernel

    return cls2_kernel(n_features) if spec == "cls2" else parse_kernel(spec)


def make_regressor(config: LearnerConfig, seed: int, n_features: int) -> Any:
    """The unfitted regressor a learner config names (`n_features`: the regressor's inputs).

    A GP ``kernel`` is a `brl_mujoco.learn.gp.parse_kernel` spec, or ``"cls2"`` for CLS2's.
    """
    params = dict(config.regressor_params)
    if "kernel" in params:
        params["kernel"] = _kernel(params["kernel"], n_features)
    if config.regressor == "neural":
        from brl_mujoco.learn.neural import NeuralQRegressor  # torch only when asked for

        return NeuralQRegressor(**{"random_state": seed, **params})
    if config.regressor == "extra_trees":
        from sklearn.ensemble import ExtraTreesRegressor

        return ExtraTreesRegressor(**{"random_state": seed, "n_jobs": 1, **params})
    if config.regressor == "gp":
        from sklearn.gaussian_process import GaussianProcessRegressor

        return GaussianProcessRegressor(**{"random_state": seed, **params})
    if config.regressor == "local_gp":
        from brl_mujoco.learn.gp import LocalGPRegressor

        return LocalGPRegressor(**{"random_state": seed, **params})
    raise ValueError(f"unknown regressor {config.regressor!r}; allowed: ['extra_trees', 'gp', 'local_gp', 'neural']")


def episode_seed(seed: int, k: int) -> int:
    """The environment and policy seed of episode `k` (0-based) of a run with `seed` (`brl replay` resets with it)."""
    return int(np.random.SeedSequence([seed, k]).generate_state(1)[0])


class Experiment:
    """A growing-batch run, one episode at a time (`run_episode`), or to its budget (`run`)."""

    def __init__(self, config: ExperimentConfig):
        self.config = config
        learner = config.learner
        self.spec = spec = get_spec(config.task)
        self.env = gym.make(config.task)
        self.evaluator = Evaluator(config.task, seed=config.seed)
        hints = None
        if learner.hint_to_goal:
            rng = np.random.default_rng([config.seed, 2**31])
            low = np.maximum(spec.goal.low, spec.observation_low)
            high = np.minimum(spec.goal.high, spec.observation_high)
            hints = rng.uniform(low, high, size=(learner.hint_to_goal, spec.n_features))
        n_inputs = spec.n_features + (spec.actions.shape[1] if learner.action_encoding == "input" else 0)
        self.fqi = FittedQIteration(
            make_regressor(learner, config.seed, n_inputs), spec.n_actions, objective="cost",
            update_rule=make_update_rule(learner.update_rule, **learner.update_params), gamma=learner.gamma,
            n_iterations=learner.iterations_per_episode, action_encoding=learner.action_encoding,
            action_features=spec.actions, hint_states=hints,
        )  # fmt: skip
        self.exploration = EpsilonGreedyPolicy(self.fqi, learner.epsilon, decay_rate=learner.epsilon_decay,
                                               min_epsilon=learner.min_epsilon)  # fmt: skip
        self.batch = Batch.empty(spec.n_features)
        self.metrics: list[EpisodeMetrics] = []
        self.best: EpisodeMetrics | None = None
        self.best_state: Any = None  # what `snapshot` returned for the best policy
        self.solved_at: EpisodeMetrics | None = None
        self._wall = 0.0
        self._replayed: list[Batch] = []  # saved episodes that `restore` feeds to `run_episode`

    @property
    def episode(self) -> int:
        return len(self.metrics)

    def _collect(self, k: int) -> Batch:
        if k < len(self._replayed):
            return self._replayed[k]
        random = k < self.config.learner.random_episodes
        if random:
            def policy(obs, rng):
                return rng.integers(0, self.spec.n_actions, len(obs))
        else:
            policy = self.exploration
        return collect_episodes(self.env, policy, 1, seed=episode_seed(self.config.seed, k))

    def run_episode(self, snapshot: Callable[[FittedQIteration], Any] | None = None,
                    evaluate: bool | None = None) -> EpisodeMetrics:  # fmt: skip
        """Collect one episode, refit, evaluate; returns (and keeps) the episode's metrics.

        Args:
            snapshot: called with the learner when it becomes the best policy; its result is
                kept as `best_state` (the CLI saves the policy's weights there).
            evaluate: evaluate this episode (default: every `eval_every` episodes and the last).
        """
        start = time.perf_counter()
        k = self.episode
        episode = self._collect(k)
        self.batch = self.batch.append(episode)
        if k >= self.config.learner.random_episodes:
            self.exploration.decay()
        self.fqi.update(self.batch)
        if evaluate is None:
            evaluate = (k + 1) % self.config.eval_every == 0 or k + 1 == self.config.episodes
        result = self.evaluator(GreedyPolicy(self.fqi)) if evaluate else None
        self._wall += time.perf_counter() - start
        real = int(len(self.batch) - self.batch.n_synthetic)
        m = EpisodeMetrics(
            episode=k + 1, transitions=len(self.batch), interaction_seconds=real * self.spec.control_period,
            episode_cost=float(episode.cost.sum()), fqi_loss=self.fqi.losses_[-1],
            mean_test_cost=result.mean_test_cost if result else float("nan"),
            success_rate=result.success_rate if result else float("nan"),
            failure_rate=result.failure_rate if result else float("nan"), wall_seconds=self._wall,
        )  # fmt: skip
        self.metrics.append(m)
        if result is not None:
            self._keep_best(m, result, snapshot)
        return m

    def _keep_best(self, m: EpisodeMetrics, result: EvaluationResult, snapshot) -> None:
        if result.solved and self.solved_at is None:
            self.solved_at = m
        if self.best is None or m.mean_test_cost < self.best.mean_test_cost:
            self.best = m
            self.best_state = snapshot(self.fqi) if snapshot is not None else None

    def restore(self, batch: Batch, metrics: Sequence[EpisodeMetrics], *, regressors: list[Any] | None = None,
                losses: Sequence[float] = (), snapshot: Callable[[FittedQIteration], Any] | None = None,
                best_state: Any = None) -> None:  # fmt: skip
        """Put a fresh experiment where a saved run stood after ``len(metrics)`` episodes (``--resume``).

        With `regressors` (the saved fitted Q-function of a plain `FittedQIteration`, and `losses`
        its FQI losses) the learner is set back as saved. Without, the learning steps are replayed:
        `run_episode` runs once per saved episode, fed that episode instead of collecting one and
        not evaluating. A run being a pure function of its config, this rebuilds the identical
        Q-function (and model, for a model-based learner), so regressors with no pickle-free state
        (extra trees, GPs) resume exactly; `snapshot` is then called on the learner at the best
        episode (its result becomes `best_state`).

        Args:
            batch: the run's batch after those episodes (only its real episodes are replayed).
            metrics: the saved metrics, one per episode, in order.
            regressors, losses: the saved ``fqi.regressors_`` and ``fqi.losses_``.
            snapshot, best_state: the best policy's state, or how to take it during a replay.
        """
        if self.metrics:
            raise RuntimeError("restore needs a fresh Experiment (no episode run yet)")
        episodes = list(batch.real().episodes())
        if len(episodes) != len(metrics):
            raise ValueError(f"restore: the batch holds {len(episodes)} episodes but there are {len(metrics)} metrics")
        evaluated = [m for m in metrics if not np.isnan(m.mean_test_cost)]
        best = None
        for m in evaluated:  # the same rule as `_keep_best`
            if best is None or m.mean_test_cost < best.mean_test_cost:
                best = m
        if regressors is None:
            self._replayed = episodes
            try:
                for m in metrics:
                    self.run_episode(evaluate=False)
                    if best is not None and m.episode == best.episode and snapshot is not None:
                        best_state = snapshot(self.fqi)
            finally:
                self._replayed = []
        else:
            self.batch = batch
            self.fqi.regressors_, self.fqi.losses_ = list(regressors), list(losses)
            self.fqi.n_updates_ = len(self.fqi.losses_)
            counts = getattr(self, "counts", None)  # visit counts, where the exploration keeps them
            for k, episode in enumerate(episodes):  # the exploration state of `run_episode`
                if counts is not None:
                    counts.add(episode.obs, episode.action)
                if k >= self.config.learner.random_episodes and hasattr(self.exploration, "decay"):
                    self.exploration.decay()
        self.metrics = list(metrics)
        self.best, self.best_state = best, best_state
        self.solved_at = next((m for m in evaluated if m.success_rate == 1.0), None)
        self._wall = metrics[-1].wall_seconds if metrics else 0.0

    def run(self, on_episode: Callable[[EpisodeMetrics], None] | None = None) -> list[EpisodeMetrics]:
        """Run the remaining episodes of the budget (stopping early if solved and asked to)."""
        while self.episode < self.config.episodes:
            m = self.run_episode()
            if on_episode is not None:
                on_episode(m)
            if self.config.stop_when_solved and self.solved_at is not None:
                break
        return self.metrics

    def close(self) -> None:
        self.env.close()
        self.evaluator.close()
