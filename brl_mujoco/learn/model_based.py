"""Model learning and planning Fitted Q Iteration (thesis Alg. 10).

`ModelBasedFQI` wraps a `FittedQIteration` and adds two phases before every update: learn a
transition model from the real transitions of the batch, then plan in it from visited states
to generate synthetic transitions (`brl_mujoco.learn.planners`); FQI then runs on real +
synthetic. Synthetic transitions are regenerated on every update from the newest model (never
accumulated: an old model's mistakes would stay in the batch) and carry ``synthetic=True``.
The caller's batch is never changed, so whatever counts real interaction keeps counting it.

It offers the interface the growing-batch experiment uses (`update`, `fit`, `q_values`,
`q_std`, `greedy_actions`, `__call__`, `losses_`, `n_updates_`, `regressors_`); other
attributes are read from the wrapped FQI.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from sklearn.base import clone

from brl_mujoco.data import Batch
from brl_mujoco.learn.fqi import FittedQIteration
from brl_mujoco.learn.planners import PLANNERS, Outcome, imagine, lookahead_q
from brl_mujoco.validation import check_integer, check_number

if TYPE_CHECKING:
    from brl_mujoco.learn.acceptance import AcceptanceGatedFQI

__all__ = ["MODELS", "ModelBasedFQI", "make_transition_model"]

MODELS = ("gp", "ensemble")
SEARCH_KEYS = {"horizon", "n_candidates", "n_elites", "n_iterations", "smoothing", "tau", "particles", "guided",
               "guide_horizon"}
LOOKAHEAD_KEYS = SEARCH_KEYS | {"optimism", "greedy", "policies"}
IMAGINATION_DEFAULTS: dict[str, Any] = {"n_episodes": 100, "horizon": 150, "branch": True, "search": {},
                                        "starts": "visited", "max_real_episodes": None}
IMAGINATION_STARTS = ("visited", "visited_box")
_IMAGINATION_STREAM = 7  # the imagination's generator, apart from the plans' ([random_state, iterations])
PLANNING_POLICIES = ("both", "greedy", "exploring")


def make_transition_model(kind: str, params: dict[str, Any] | None = None, **encoding: Any) -> Any:
    """An unfitted transition model: ``"gp"`` (`GPTransitionModel`) or ``"ensemble"`` (torch)."""
    params = {**(params or {}), **encoding}
    if kind == "gp":
        from brl_mujoco.learn.models import GPTransitionModel

        return GPTransitionModel(**params)
    if kind == "ensemble":
        from brl_mujoco.learn.ensemble import EnsembleTransitionModel  # torch only when asked for

        return EnsembleTransitionModel(**params)
    raise ValueError(f"unknown transition model {kind!r}; allowed: {list(MODELS)}")


class ModelBasedFQI:
    """FQI on real transitions plus synthetic ones planned in a model learned from them.

    Args:
        fqi: the model-free learner to run on real + synthetic transitions, or one behind the
            acceptance gate (`AcceptanceGatedFQI`: see `_fitted_fqi` for which Q each plan reads).
        model: an unfitted transition model (`brl_mujoco.learn.models`), cloned for every fit.
        outcome: ``next_states (m, d) -> (cost (m,), terminal (m,))`` from the task (not learned).
        planner: ``"naive"`` (Alg. 11), ``"shooting"`` or ``"cem"`` (`brl_mujoco.learn.planners`).
        synthetic_ratio: synthetic transitions per real one (the planner runs from about
            ``synthetic_ratio * n_real / horizon`` start states per round, rounds repeat until
            the quota is met or ``max_rounds`` have run).
        horizon: model steps per rollout (decisions, where the batch holds decisions: `Batch.decisions`).
        tau: rollouts stop where the model's normalised std exceeds it (see `planners`).
        observation_low, observation_high: the task's observation box; rollouts stop outside it.
        planner_params: further keyword arguments of the planner (``n_candidates``, ...).
        max_rounds: planning rounds per update at most.
        lookahead: None: policies act on the fitted Q. A dict: they act on Q-values planned at
            decision time in the fitted model (`planners.lookahead_q`, the fitted Q as terminal
            value), with these keyword arguments (``horizon``, ``n_candidates``, ``n_elites``,
            ``n_iterations``, ``smoothing``, ``tau``, ``optimism``, ``particles``, ``guided``,
            ``guide_horizon``); rollouts stop only at the observation box unless ``tau`` is given.
            ``particles`` (True or False; an ensemble model) scores each plan by its mean over the
            members' own rollouts, not in the members' mean. ``guided`` (True or False) scores
            each first action followed by the fitted Q's greedy policy too (`lookahead_q`'s
            ``guide``), so a plan is never rated worse than that policy's own path in the model,
            followed for ``guide_horizon`` steps (default ``horizon``). ``optimism`` (default 0)
            applies to the exploring plans only (`exploring_q_values`; `planners` module
            docstring): they are drawn to where the model is unsure, while the greedy, evaluated
            plans are not. ``greedy``, a dict of the search keys above, overrides them for the
            greedy plans only (`q_values`: evaluation and the saved policy), so a larger search
            where it pays leaves the exploring plans, and so the batch, as they were. ``policies``
            says which policies plan: ``"both"`` (default), ``"greedy"`` (the exploring policy acts
            on the fitted Q, so the batch grows as without plans) or ``"exploring"`` (the greedy
            policy is the fitted Q's own). FQI's targets and the synthetic planning still use the
            fitted Q.
        imagination: None, or a dict: instead of the planner's synthetic transitions, each update
            runs FQI on the real batch, then imagines episodes in the model with that fitted Q's
            decision-time plans acting greedily, closed loop (`planners.imagine`), and runs FQI
            again on real + imagined, afresh from the cost to go's upper bound (the FQI's
            ``value_bounds``: `FittedQIteration.restart`), so that Q-Batch's targets take the
            imagined paths' returns at once. Keys (defaults in `IMAGINATION_DEFAULTS`): ``n_episodes``
            per update; their ``horizon`` (steps at most); ``branch`` (the other actions' one-step
            transitions from every imagined state); ``search`` (`lookahead_q`'s keyword arguments,
            the lookahead's search keys); ``starts``: half the episodes start in the task's start
            box (`start_low`, `start_high`, where given), the rest at states of the real batch
            (``"visited"``) or uniformly in the box those states span (``"visited_box"``);
            ``max_real_episodes`` (None: no limit): imagine only at updates whose real batch
            holds at most this many episodes; later updates run FQI on the real batch alone, one
            fit continuing from the last. Those fits can first lose what the imagined ones
            solved, then relearn it from the real batch (`nfq-qbatch-imagined` puts an
            acceptance gate on them, which holds the imagined policy meanwhile).
            Why: a plan that reaches the goal in the model shows Q-Batch a whole path's costs at
            once, from starts the real batch has never been near. With a gate, only the second
            fit is vetted. Needs ``synthetic_ratio`` 0 (it replaces the planner).
        start_low, start_high: the task's start box, where imagined episodes begin.
        random_state: seed of the planner's generator (start states, action sequences); with
            `lookahead`, the decision-time plans are reseeded from it and the update count, so
            they are a deterministic function of the observations between updates.

    Attributes:
        model_: the transition model fitted at the last update.
        synthetic_: the synthetic transitions of the last update.
    """

    def __init__(self, fqi: FittedQIteration | AcceptanceGatedFQI, model: Any, outcome: Outcome, *,
                 planner: str = "naive", synthetic_ratio: float = 1.0, horizon: int = 10, tau: float = 0.5,
                 observation_low: np.ndarray | None = None, observation_high: np.ndarray | None = None,
                 planner_params: dict[str, Any] | None = None, max_rounds: int = 4,
                 lookahead: dict[str, Any] | None = None, imagination: dict[str, Any] | None = None,
                 start_low: np.ndarray | None = None, start_high: np.ndarray | None = None,
                 random_state: int | None = None):  # fmt: skip
        if planner not in PLANNERS:
            raise ValueError(f"unknown planner {planner!r}; allowed: {sorted(PLANNERS)}")
        if not (isinstance(synthetic_ratio, int | float) and synthetic_ratio >= 0):
            raise ValueError(f"synthetic_ratio must be a number >= 0, got {synthetic_ratio!r}")
        horizon = check_integer(horizon, "horizon")
        if not callable(outcome):
            raise TypeError("outcome must be a callable states -> (cost, terminal)")
        if lookahead is not None and (not isinstance(lookahead, dict) or set(lookahead) - LOOKAHEAD_KEYS):
            raise ValueError(f"lookahead must be None or a dict with keys from {sorted(LOOKAHEAD_KEYS)}, "
                             f"got {lookahead!r}")  # fmt: skip
        check_number((lookahead or {}).get("optimism", 0.0), "optimism", context="lookahead ")
        policies = (lookahead or {}).get("policies", "both")
        if policies not in PLANNING_POLICIES:
            raise ValueError(f"lookahead policies must be one of {list(PLANNING_POLICIES)}, got {policies!r}")
        if policies == "greedy" and lookahead.get("optimism", 0):
            raise ValueError("lookahead optimism shapes the exploring plans; with policies 'greedy' there are none")
        if policies == "exploring" and lookahead.get("greedy"):
            raise ValueError("lookahead greedy sets the greedy plans' search; with policies 'exploring' there are none")
        greedy = (lookahead or {}).get("greedy", {})
        if not isinstance(greedy, dict) or set(greedy) - SEARCH_KEYS:
            raise ValueError(f"lookahead greedy must be a dict with keys from {sorted(SEARCH_KEYS)}, got {greedy!r}")
        imagination = self._check_imagination(imagination, synthetic_ratio, fqi)
        for search in (lookahead or {}, greedy, (imagination or {}).get("search", {})):
            for flag in ("particles", "guided"):
                if not isinstance(search.get(flag, False), bool):
                    raise TypeError(f"lookahead {flag} must be True or False, got {search[flag]!r}")
            if search.get("particles") and not hasattr(model, "predict_member"):
                raise ValueError(f"lookahead particles needs an ensemble model (predict_member), got "
                                 f"{type(model).__name__}")  # fmt: skip
            if "guide_horizon" in search:
                check_integer(search["guide_horizon"], "guide_horizon", context="lookahead: ")
        if lookahead is not None:  # the searches that plan, as `_q` merges them
            searches = {"exploring": lookahead, "greedy": {**lookahead, **greedy}}
            planning = [searches[p] for p in (("exploring", "greedy") if policies == "both" else (policies,))]
            if any("guide_horizon" in x for x in planning) and not any(x.get("guided") for x in planning):
                raise ValueError("lookahead guide_horizon sets the guide's rollout, but no planning search is guided")
        if lookahead is not None and not fqi.minimize:
            raise ValueError("lookahead plans on the task's costs: it needs an FQI with objective='cost'")
        self.fqi = fqi
        self.model = model
        self.outcome = outcome
        self.planner = planner
        self.synthetic_ratio = float(synthetic_ratio)
        self.horizon = horizon
        self.tau = tau
        self.observation_low = None if observation_low is None else np.asarray(observation_low, dtype=float)
        self.observation_high = None if observation_high is None else np.asarray(observation_high, dtype=float)
        self.planner_params = dict(planner_params or {})
        self.max_rounds = max_rounds
        self.lookahead = None if lookahead is None else dict(lookahead)
        self.imagination = imagination
        self.start_low = None if start_low is None else np.asarray(start_low, dtype=float)
        self.start_high = None if start_high is None else np.asarray(start_high, dtype=float)
        self.random_state = random_state
        self.rng = np.random.default_rng(random_state)
        self.model_: Any = None
        self.synthetic_: Batch | None = None

    @classmethod
    def from_config(cls, fqi: FittedQIteration | AcceptanceGatedFQI, config: dict[str, Any], outcome: Outcome, *,
                    periodic: np.ndarray | None = None, observation_low: np.ndarray | None = None,
                    observation_high: np.ndarray | None = None, start_low: np.ndarray | None = None,
                    start_high: np.ndarray | None = None, seed: int | None = None) -> ModelBasedFQI:  # fmt: skip
        """Build from a JSON-style config, as `brl_mujoco.build` makes it from a learner's ``[model]``.

        Keys: ``type`` (``"gp"`` or ``"ensemble"``, default ``"gp"``), ``params`` (the model's
        keyword arguments), and this class's keyword arguments (``planner``, ``synthetic_ratio``,
        ``horizon``, ``tau``, ``planner_params``, ``max_rounds``, ``lookahead``, ``imagination``).
        """
        config = dict(config)
        kind = config.pop("type", "gp")
        params = config.pop("params", {})
        model = make_transition_model(kind, {"random_state": seed, **params}, periodic=periodic,
                                      action_features=fqi.action_features)  # fmt: skip
        try:
            return cls(fqi, model, outcome, observation_low=observation_low, observation_high=observation_high,
                       start_low=start_low, start_high=start_high, random_state=seed, **config)  # fmt: skip
        except TypeError as e:
            raise ValueError(f"model config: {e}") from None

    @staticmethod
    def _check_imagination(imagination: Any, synthetic_ratio: Any, fqi: Any) -> dict[str, Any] | None:
        """`imagination` with its defaults filled in (None stays None); a named error where it is malformed."""
        if imagination is None:
            return None
        if not isinstance(imagination, dict) or set(imagination) - set(IMAGINATION_DEFAULTS):
            raise ValueError(f"imagination must be None or a dict with keys from {sorted(IMAGINATION_DEFAULTS)}, "
                             f"got {imagination!r}")  # fmt: skip
        config = {**IMAGINATION_DEFAULTS, **imagination}
        for key in ("n_episodes", "horizon"):
            check_integer(config[key], key, context="imagination: ")
        if config["max_real_episodes"] is not None:
            check_integer(config["max_real_episodes"], "max_real_episodes", context="imagination: ", note="or None")
        if not isinstance(config["branch"], bool):
            raise TypeError(f"imagination branch must be True or False, got {config['branch']!r}")
        if config["starts"] not in IMAGINATION_STARTS:
            raise ValueError(f"imagination starts must be one of {list(IMAGINATION_STARTS)}, got {config['starts']!r}")
        search = config["search"]
        if not isinstance(search, dict) or set(search) - SEARCH_KEYS:
            raise ValueError(f"imagination search must be a dict with keys from {sorted(SEARCH_KEYS)}, got {search!r}")
        if "guide_horizon" in search and not search.get("guided"):
            raise ValueError("imagination search: guide_horizon sets the guide's rollout, but the search is not guided")
        if synthetic_ratio:
            raise ValueError(f"imagination replaces the planner's synthetic transitions: synthetic_ratio must be 0, "
                             f"got {synthetic_ratio!r}")  # fmt: skip
        if not fqi.minimize:
            raise ValueError("imagination plans on the task's costs: it needs an FQI with objective='cost'")
        if getattr(fqi, "value_bounds", None) is None:
            raise ValueError("imagination restarts its second fit from the cost to go's upper bound: it needs an "
                             "FQI with value_bounds (LearnerConfig.bounded_values)")  # fmt: skip
        return config

    # -- the interface the experiment uses ------------------------------------------------------
    def __getattr__(self, name: str) -> Any:
        if name == "fqi":  # not set yet (e.g. during copy): no recursion
            raise AttributeError(name)
        return getattr(self.fqi, name)

    @property
    def losses_(self) -> list[float]:
        return self.fqi.losses_

    @property
    def n_updates_(self) -> int:
        return self.fqi.n_updates_

    @property
    def regressors_(self) -> list[Any] | None:
        return self.fqi.regressors_

    def imagines(self, n_real_episodes: int) -> bool:
        """Whether the update of a real batch of `n_real_episodes` episodes imagines (`imagination`)."""
        if self.imagination is None:
            return False
        limit = self.imagination["max_real_episodes"]
        return limit is None or n_real_episodes <= limit

    def fits_per_update(self, n_real_episodes: int) -> int:
        """FQI runs in the update of a real batch of `n_real_episodes` episodes: two where it
        `imagines` (on the real batch, then on real + imagined), else one."""
        return 2 if self.imagines(n_real_episodes) else 1

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """The fitted Q, or with `lookahead` (once a model is fitted) the Q-values planned in the model."""
        return self._q(obs, exploring=False)

    def exploring_q_values(self, obs: np.ndarray) -> np.ndarray:
        """What the exploring policies act on: `q_values`, planned with the lookahead's ``optimism``."""
        return self._q(obs, exploring=True)

    @property
    def greedy_plans(self) -> bool:
        """Whether the greedy policy (evaluation, the saved policy) plans, so is more than the fitted Q."""
        return self.lookahead is not None and self.lookahead.get("policies", "both") != "exploring"

    def _plans(self, exploring: bool) -> bool:
        if self.lookahead is None or self.model_ is None:
            return False
        return self.lookahead.get("policies", "both") in ("both", "exploring" if exploring else "greedy")

    def _q(self, obs: np.ndarray, exploring: bool) -> np.ndarray:
        if not self._plans(exploring):
            return self._fitted_q(exploring)(obs)
        params = dict(self.lookahead)
        greedy = params.pop("greedy", {})
        params.pop("policies", None)
        if not exploring:
            params.pop("optimism", None)
            params.update(greedy)
        return self._planned_q(obs, params, exploring)

    def _planned_q(self, obs: np.ndarray, search: dict[str, Any], exploring: bool) -> np.ndarray:
        """`lookahead_q` in the fitted model with the `search` keys, on the `_fitted_q` side `exploring` picks.

        The plans are reseeded from `random_state` and the update count, so between updates they
        are a deterministic function of the observations.
        """
        obs = np.asarray(obs, dtype=float)
        if obs.ndim != 2:
            raise ValueError(f"obs must be a 2-D array (m, n_features), got shape {obs.shape}")
        seed = None if self.random_state is None else [self.random_state, self.fqi.n_updates_]
        params = {"tau": np.inf, "low": self.observation_low, "high": self.observation_high, **search}
        q = self._fitted_q(exploring)
        fitted = self._fitted_fqi(exploring).regressors_ is not None
        guide = (lambda s: q(s).argmin(axis=1)) if params.pop("guided", False) and fitted else None
        return lookahead_q(self.model_, obs, self.fqi.n_actions, self.outcome, np.random.default_rng(seed),
                           gamma=self.fqi.gamma, value=self._fitted_value(exploring), guide=guide,
                           **params)  # fmt: skip

    def _fitted_fqi(self, exploring: bool) -> FittedQIteration | AcceptanceGatedFQI:
        """The FQI whose fitted Q a policy and its plans read (the fitted Q as terminal value and guide).

        A gated learner (`brl_mujoco.learn.acceptance.AcceptanceGatedFQI`) has two: the learner's
        own latest (the gate's ``.fqi``), which the exploring side reads (the exploring policy and
        plans, the synthetic planning, the imagination: so the batch and the fits are as without
        the gate, and it has a fit before the gate has accepted any), and the accepted one (the
        gate), which the greedy policy and plans read. A plain `FittedQIteration` has one.
        """
        return getattr(self.fqi, "fqi", self.fqi) if exploring else self.fqi

    def _fitted_q(self, exploring: bool) -> Callable[[np.ndarray], np.ndarray]:
        """The Q-values of `_fitted_fqi`."""
        return self._fitted_fqi(exploring).q_values

    def _fitted_value(self, exploring: bool) -> Callable[[np.ndarray], np.ndarray] | None:
        """V(s) = best_a of the fitted Q (`_fitted_q`; None before its first fit): the planners' terminal value."""
        if self._fitted_fqi(exploring).regressors_ is None:
            return None
        q = self._fitted_q(exploring)
        best = np.min if self.fqi.minimize else np.max
        return lambda s: best(q(s), axis=1)

    def q_std(self, obs: np.ndarray) -> np.ndarray | None:
        return self.fqi.q_std(obs)

    def greedy_actions(self, obs: np.ndarray) -> np.ndarray:
        q = self.q_values(obs)
        return q.argmin(axis=1) if self.fqi.minimize else q.argmax(axis=1)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.q_values(obs)

    # -- learning -------------------------------------------------------------------------------
    def fit(self, batch: Batch) -> ModelBasedFQI:
        """Start FQI from Q = 0 on `batch` plus planned transitions."""
        self.fqi.reset()
        return self.update(batch)

    def update(self, batch: Batch, n_iterations: int | None = None,
               on_iteration: Callable[[int, float], None] | None = None) -> ModelBasedFQI:  # fmt: skip
        """Refit the model on the real transitions, plan, and run FQI on real + synthetic."""
        real = batch.real()
        if len(real) < 2:
            raise ValueError(f"need at least 2 real transitions to learn a model, got {len(real)}")
        self.model_ = clone(self.model).fit(real.obs, real.action, real.next_obs)
        if not self.imagines(real.n_episodes):
            self.synthetic_ = self.plan(real)
        else:  # the learner's own FQI first (a gate vets the second fit only)
            own = self._fitted_fqi(exploring=True)
            own.update(real, n_iterations, on_iteration)
            self.synthetic_ = self.imagine(real)
            own.restart(own.value_bounds[1])
        self.fqi.update(real.append(self.synthetic_), n_iterations, on_iteration)
        return self

    def imagine(self, real: Batch) -> Batch:
        """`imagination`'s episodes in the fitted model, the fitted Q's greedy plans acting (`planners.imagine`)."""
        config = self.imagination
        n = config["n_episodes"]
        seed = None if self.random_state is None else [self.random_state, self.fqi.n_updates_, _IMAGINATION_STREAM]
        rng = np.random.default_rng(seed)
        in_box = n // 2 if self.start_low is not None else 0
        box = rng.uniform(self.start_low, self.start_high, size=(in_box, real.obs_dim)) if in_box else None
        if config["starts"] == "visited":
            rest = real.obs[rng.integers(0, len(real), n - in_box)]
        else:
            rest = rng.uniform(real.obs.min(axis=0), real.obs.max(axis=0), size=(n - in_box, real.obs_dim))
        starts = rest if box is None else np.concatenate([box, rest])

        def policy(states: np.ndarray) -> np.ndarray:
            return self._planned_q(states, config["search"], exploring=True).argmin(axis=1)

        return imagine(self.model_, starts, policy, self.fqi.n_actions, self.outcome, rng, horizon=config["horizon"],
                       low=self.observation_low, high=self.observation_high, branch=config["branch"])  # fmt: skip

    def plan(self, real: Batch) -> Batch:
        """Synthetic episodes from the fitted model, about ``synthetic_ratio * len(real)`` transitions."""
        quota = round(self.synthetic_ratio * len(real))
        out = Batch.empty(real.obs_dim)
        if quota == 0:
            return out
        kwargs: dict[str, Any] = {"horizon": self.horizon, "tau": self.tau, "low": self.observation_low,
                                  "high": self.observation_high, **self.planner_params}  # fmt: skip
        if self.planner != "naive":
            kwargs.setdefault("gamma", self.fqi.gamma)
            kwargs.setdefault("value", self._fitted_value(exploring=True))
        per_start = self.horizon * (self.fqi.n_actions if self.planner == "naive" else 1)
        planner = PLANNERS[self.planner]
        for _ in range(self.max_rounds):
            n_starts = max(1, int(np.ceil((quota - len(out)) / per_start)))
            starts = real.obs[self.rng.integers(0, len(real), n_starts)]
            out = out.append(planner(self.model_, starts, self.fqi.n_actions, self.outcome, self.rng, **kwargs))
            if len(out) >= quota:
                break
        if len(out) > quota:  # drop whole episodes past the quota
            starts, stops = out.episode_bounds()
            out = out.select_episodes(np.flatnonzero(stops <= quota)) if (stops <= quota).any() else out
        return out
