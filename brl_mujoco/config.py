"""The configuration schema: learners as data (`learners/*.toml`) and the experiment around them.

A learner file is TOML, one per learner, beside the task specs::

    description = "NFQ with the Q-Batch update"   # one line for `brl list`
    extends = "nfq"               # optional: start from another learner file and override keys
    discount_horizon = 1.0        # s: the discount's effective horizon, gamma = 1 - dt / horizon
    decision_period = 0.06        # s: each decision holds its action this long (whole control steps)
    iterations_per_episode = 5
    [regressor]                   # type + that regressor's keyword arguments
    type = "neural"
    hidden_layer_sizes = [20, 20]
    [update_rule]                 # type + its parameters (lam for watkins_q_lambda, n for n_step)
    type = "q_batch"
    [exploration]                 # type + its parameters (`EXPLORATIONS`)
    type = "epsilon_greedy"
    epsilon = 0.1
    [model]                       # optional: model learning and planning (ModelConfig)
    [acceptance]                  # optional: the acceptance gate (AcceptanceConfig)

Times are in seconds, so one file serves every task: `ExperimentConfig` resolves them with the
task's control period (`ExperimentConfig.gamma`, `ExperimentConfig.action_repeat`,
`ExperimentConfig.decisions`). A child file's tables merge into its parent's key by key; every
key is checked, and a bad one raises `LearnerFileError` naming the file, the key and what is
allowed. `ExperimentConfig.to_json` writes the learner in the same shape, so a run's
``config.json`` is a learner file's content plus the task, budget and seed.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from brl_mujoco.paths import learners_dir
from brl_mujoco.validation import is_integer

__all__ = [
    "EXPLORATIONS",
    "AcceptanceConfig",
    "ExperimentConfig",
    "ExplorationConfig",
    "ImaginationConfig",
    "LearnerConfig",
    "LearnerFileError",
    "LookaheadConfig",
    "ModelConfig",
    "RegressorConfig",
    "SearchConfig",
    "UpdateRuleConfig",
    "learner_names",
    "load_learner",
    "merge_tables",
    "shipped_learners",
]  # fmt: skip

DEFAULT_LEARNER = "nfq-qbatch"


class LearnerFileError(ValueError):
    """A learner file (or learner table) that does not parse or breaks a rule; names the source and key."""

    def __init__(self, source: str, key: str, problem: str):
        super().__init__(f"{source}: [{key}] {problem}")
        self.source, self.key, self.problem = source, key, problem


# -- value checks: each returns None when the value is allowed, else what is allowed ------------------
Check = Callable[[Any], str | None]


def _integer(low: int = 0) -> Check:
    return lambda v: None if is_integer(v, low) else f"an integer >= {low}"


def _number(low: float | None = None, high: float | None = None, *, above: bool = False) -> Check:
    def check(v: Any) -> str | None:
        real = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        ok = real and (low is None or (v > low if above else v >= low)) and (high is None or v <= high)
        if ok:
            return None
        bounds = [f"{'>' if above else '>='} {low:g}" if low is not None else "", f"<= {high:g}" if high else ""]
        return "a finite number " + " and ".join(b for b in bounds if b)

    return check


def _boolean(v: Any) -> str | None:
    return None if isinstance(v, bool) else "true or false"


def _text(v: Any) -> str | None:
    return None if isinstance(v, str) else "a string"


def _choice(*options: str) -> Check:
    return lambda v: None if v in options else f"one of {list(options)}"


def _table(v: Any) -> str | None:
    return None if isinstance(v, dict) else "a table of keyword arguments"


def _spec(check: Check, doc: str) -> Any:
    """A schema field's metadata: its check and a one-line description (`LearnerConfig` docs)."""
    return {"check": check, "doc": doc}


def _optional(default: Any, check: Check, doc: str) -> Any:
    return field(default=default, metadata=_spec(check, doc))


def _keywords_table(doc: str) -> Any:
    """A field holding another component's keyword arguments (checked by that component when built)."""
    return field(default_factory=dict, metadata=_spec(_table, doc))


def _subsection(section: type, doc: str) -> Any:
    """An optional nested section (None: absent), validated as its own table."""
    return field(default=None, metadata={"section": section, "doc": doc})


# -- sections with a type and that type's free parameters ---------------------------------------------
#: Exploration types and the parameters each takes (with defaults): `build.make_exploration`.
EXPLORATIONS: dict[str, dict[str, Any]] = {
    "epsilon_greedy": {"epsilon": 0.3, "decay": 1.0, "min_epsilon": 0.0},
    "boltzmann": {"temperature": 0.01},
    "ucb1": {"c": 0.01, "bins": 10},
    "gp_optimism": {"c": 0.1, "bins": 10},
}
_EXPLORATION_CHECKS: dict[str, Check] = {"epsilon": _number(0, 1), "decay": _number(0, 1), "min_epsilon": _number(0, 1),
                                         "temperature": _number(0, above=True), "c": _number(0), "bins": _integer(1)}  # fmt: skip
REGRESSORS = ("neural", "extra_trees", "gp", "local_gp")
#: Keys a GP regressor reads besides the scikit-learn ones (`brl_mujoco.learn.gp.gp_regressor_params`).
_GP_KEYS = {"kernel", "hyperparameters", "length_scale_units"}


def _regressor_class(kind: str) -> type:
    if kind == "neural":
        from brl_mujoco.learn.neural import NeuralQRegressor  # torch only for a neural learner

        return NeuralQRegressor
    if kind == "extra_trees":
        from sklearn.ensemble import ExtraTreesRegressor

        return ExtraTreesRegressor
    if kind == "gp":
        from sklearn.gaussian_process import GaussianProcessRegressor

        return GaussianProcessRegressor
    from brl_mujoco.learn.gp import LocalGPRegressor

    return LocalGPRegressor


def _keywords(function: Callable[..., Any], skip: tuple[str, ...] = ()) -> set[str]:
    return {p for p in inspect.signature(function).parameters if p not in skip and p != "self"}


def regressor_keys(kind: str) -> set[str]:
    """The keyword arguments a ``[regressor]`` of `kind` may set (its constructor's, less the seed)."""
    keys = _keywords(_regressor_class(kind), ("random_state",))
    return keys | _GP_KEYS if kind in ("gp", "local_gp") else keys


@dataclass(frozen=True)
class RegressorConfig:
    """The Q-function regressor: ``type`` (`REGRESSORS`) and its constructor's keyword arguments.

    ``neural`` is `brl_mujoco.learn.neural.NeuralQRegressor` (FQI with it is NFQ), ``extra_trees``
    scikit-learn's ExtraTreesRegressor (Ernst 2005), ``gp`` its GaussianProcessRegressor and
    ``local_gp`` `brl_mujoco.learn.gp.LocalGPRegressor`; GP kernels are read by
    `brl_mujoco.learn.gp.gp_regressor_params`, with ``length_scale_units = "task"`` scaling the
    kernel's length scales by the task's own (`TaskSpec.length_scales`). The seed is the run's.
    """

    type: str = "neural"
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class UpdateRuleConfig:
    """How FQI builds its targets: ``type`` (a `brl_mujoco.learn.update_rules.UPDATE_RULES` name) and parameters."""

    type: str = "q_batch"
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ExplorationConfig:
    """The exploring policy: ``type`` (`EXPLORATIONS`) and its parameters (defaults there)."""

    type: str = "epsilon_greedy"
    params: dict[str, Any] = field(default_factory=dict)

    def resolved(self) -> dict[str, Any]:
        """Every parameter of this type, the unset ones at their defaults."""
        return {**EXPLORATIONS[self.type], **self.params}


# -- typed sections ------------------------------------------------------------------------------------
SECONDS = "s"  # the unit of every time below; `ExperimentConfig.decisions` turns it into decisions


@dataclass(frozen=True)
class SearchConfig:
    """A decision-time cross-entropy search in the model (`brl_mujoco.learn.planners.lookahead_q`).

    Unset keys take `lookahead_q`'s defaults.
    """

    horizon: float | None = _optional(None, _number(0, above=True), "s planned ahead")
    n_candidates: int | None = _optional(None, _integer(1), "action sequences a round")
    n_elites: int | None = _optional(None, _integer(1), "best sequences kept a round")
    n_iterations: int | None = _optional(None, _integer(1), "rounds of the search")
    smoothing: float | None = _optional(None, _number(0, 1), "weight of the previous distribution")
    tau: float | None = _optional(None, _number(0, above=True), "stop a rollout where the model's std exceeds it")
    particles: bool | None = _optional(None, _boolean, "score each sequence by its mean over ensemble members")
    guided: bool | None = _optional(None, _boolean, "also score each first action followed by the fitted Q")
    guide_horizon: float | None = _optional(None, _number(0, above=True), "s the guide is followed")


@dataclass(frozen=True)
class LookaheadConfig(SearchConfig):
    """Policies that plan at decision time in the learned model, the fitted Q as terminal value.

    The search keys of `SearchConfig`, plus: ``optimism`` (exploring plans only), ``policies``
    (which policies plan), and ``greedy`` (search keys for the greedy plans only).
    """

    optimism: float | None = _optional(None, _number(0), "exploring plans' bonus where the members disagree")
    policies: str | None = _optional(None, _choice("both", "greedy", "exploring"), "which policies plan")
    greedy: SearchConfig | None = _subsection(SearchConfig, "the greedy plans' own search keys")


@dataclass(frozen=True)
class ImaginationConfig:
    """Episodes imagined in the model by the fitted Q's plans, FQI then on real + imagined (Dyna).

    Unset keys take `brl_mujoco.learn.model_based.IMAGINATION_DEFAULTS`.
    """

    n_episodes: int | None = _optional(None, _integer(1), "imagined episodes an update")
    horizon: float | None = _optional(None, _number(0, above=True), "s an imagined episode lasts at most")
    branch: bool | None = _optional(None, _boolean, "also the other actions' one-step branches")
    starts: str | None = _optional(None, _choice("visited", "visited_box"), "where half the imagined episodes start")
    max_real_episodes: int | None = _optional(None, _integer(0), "imagine only while the batch holds at most this many")
    search: SearchConfig | None = _subsection(SearchConfig, "the plans' search keys")


@dataclass(frozen=True)
class ModelConfig:
    """Model learning and planning around the FQI (thesis Alg. 10; `brl_mujoco.learn.model_based`)."""

    type: str = _optional("gp", _choice("gp", "ensemble"), "the transition model")
    params: dict[str, Any] = _keywords_table("the model's keyword arguments")
    planner: str = _optional("naive", _choice("naive", "shooting", "cem"), "how synthetic transitions are planned")
    planner_params: dict[str, Any] = _keywords_table("the planner's arguments")
    synthetic_ratio: float = _optional(1.0, _number(0), "synthetic transitions per real one")
    horizon: float = _optional(0.5, _number(0, above=True), "s a synthetic rollout lasts at most")
    tau: float = _optional(0.5, _number(0, above=True), "stop a rollout where the model's std exceeds it")
    max_rounds: int = _optional(4, _integer(1), "planning rounds an update at most")
    lookahead: LookaheadConfig | None = _subsection(LookaheadConfig, "decision-time planning")
    imagination: ImaginationConfig | None = _subsection(ImaginationConfig, "imagined episodes")


@dataclass(frozen=True)
class AcceptanceConfig:
    """The acceptance gate: the greedy policy changes only where a learned model rates the new one no worse."""

    model: str = _optional("gp", _choice("gp", "ensemble"), "the gate's transition model")
    params: dict[str, Any] = _keywords_table("the model's keyword arguments")
    n_starts: int = _optional(500, _integer(1), "validation starts (twice this many rollouts)")
    starts: str = _optional("visited", _choice("visited", "evaluation"), "where validation rollouts start")
    quorum: float | None = _optional(None, _number(0, 1, above=True), "fraction of members that must agree")


@dataclass(frozen=True)
class LearnerConfig:
    """A fitted-Q learner, as a learner file states it (times in seconds; see the module docstring).

    Attributes:
        name, description: the learner's id (its file's stem) and one line for `brl list`.
        discount_horizon: the discount's effective horizon in seconds: gamma per control step
            is ``1 - control_period / discount_horizon`` (`ExperimentConfig.gamma`).
        decision_period: seconds each decision holds its action, rounded to whole control steps,
            at least one (`ExperimentConfig.action_repeat`); the FQI learns one row per decision.
        iterations_per_episode: fitted-Q iterations after each episode.
        random_episodes: episodes collected with uniformly random actions before learning.
        averaged_fits: the Q-function is the mean of this many latest fits.
        bounded_values: clip successor values into the task's cost-to-go range.
        hint_to_goal: goal states labelled cost-to-go 0 in every fit (NFQ's hint-to-goal); for a
            goal that does not end the episode, its states at rest
            (`brl_mujoco.envs.task_maths.goal_hint_states`).
        hint_to_failure: failure states just past the working set's edges, labelled the failure cost.
        action_encoding: ``"input"`` (the action's command as extra inputs) or ``"per_action"``.
        regressor, update_rule, exploration: the typed sections above.
        model: model learning and planning (None: model-free).
        acceptance: the acceptance gate (None: none).
    """

    name: str = _optional("", _text, "the learner's id")
    description: str = _optional("", _text, "one line for `brl list`")
    discount_horizon: float = _optional(1.0, _number(0, above=True), "s: gamma = 1 - control period / horizon")
    decision_period: float = _optional(0.06, _number(0), "s each decision holds its action (whole control steps)")
    iterations_per_episode: int = _optional(5, _integer(1), "fitted-Q iterations after each episode")
    random_episodes: int = _optional(1, _integer(0), "episodes of uniformly random actions first")
    averaged_fits: int = _optional(1, _integer(1), "the Q-function is the mean of this many latest fits")
    bounded_values: bool = _optional(False, _boolean, "clip successor values to the cost-to-go range")
    hint_to_goal: int = _optional(0, _integer(0), "goal states labelled cost-to-go 0 (NFQ's hint-to-goal)")
    hint_to_failure: int = _optional(0, _integer(0), "failure states labelled the failure cost")
    action_encoding: str = _optional("input", _choice("input", "per_action"), "how the action reaches the regressor")
    regressor: RegressorConfig = field(default_factory=RegressorConfig)
    update_rule: UpdateRuleConfig = field(default_factory=UpdateRuleConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    model: ModelConfig | None = _subsection(ModelConfig, "model-based")
    acceptance: AcceptanceConfig | None = _subsection(AcceptanceConfig, "acceptance gate")

    def to_dict(self) -> dict[str, Any]:
        """The learner as a learner file's tables (unset keys left out); `from_dict` reads it back."""
        return _section_to_dict(self)

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], source: str = "<learner>") -> LearnerConfig:
        """A validated learner from a learner file's tables (``extends`` already merged in).

        Raises:
            LearnerFileError: an unknown key, a wrong type or an out-of-range value, naming
                `source` and the key.
        """
        return _learner_from_table(dict(table), source)

    def replace(self, **changes: Any) -> LearnerConfig:
        """A copy with top-level keys or whole sections changed, validated like a file."""
        table = self.to_dict()
        for key, value in changes.items():
            table[key] = _section_to_dict(value) if dataclasses.is_dataclass(value) else value
        table = {k: v for k, v in table.items() if v is not None}
        return LearnerConfig.from_dict(table, source=f"{self.name or 'learner'} (replaced)")


_TYPED = {"regressor": RegressorConfig, "update_rule": UpdateRuleConfig, "exploration": ExplorationConfig}


def _section_to_dict(section: Any) -> dict[str, Any]:
    if isinstance(section, RegressorConfig | UpdateRuleConfig | ExplorationConfig):
        return {"type": section.type, **_plain(section.params)}
    out: dict[str, Any] = {}
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        if value is None:
            continue
        out[f.name] = _section_to_dict(value) if dataclasses.is_dataclass(value) else _plain(value)
    return out


def _plain(value: Any) -> Any:
    """TOML/JSON-shaped values: tuples as lists, nested tables copied."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def _fields_from_table(cls: type, table: dict[str, Any], source: str, where: str) -> dict[str, Any]:
    """Check `table`'s keys and values against `cls`'s fields (their metadata) and build nested sections."""
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise LearnerFileError(source, _key(where, unknown[0]), f"unknown key; allowed: {sorted(names)}")
    out: dict[str, Any] = {}
    for key, value in table.items():
        f, at = names[key], _key(where, key)
        section = f.metadata.get("section")
        if section is not None:
            if not isinstance(value, dict):
                raise LearnerFileError(source, at, f"expected a table, got {value!r}")
            out[key] = section(**_fields_from_table(section, value, source, at))
            continue
        problem = f.metadata["check"](value)
        if problem is not None:
            raise LearnerFileError(source, at, f"expected {problem}, got {value!r}")
        out[key] = dict(value) if isinstance(value, dict) else value
    return out


def _key(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _section_types(name: str) -> list[str]:
    """The ``type`` values a typed section allows."""
    if name == "regressor":
        return list(REGRESSORS)
    if name == "update_rule":
        from brl_mujoco.learn.update_rules import UPDATE_RULES

        return sorted(UPDATE_RULES)
    return sorted(EXPLORATIONS)


def _section_parameters(name: str, kind: str) -> set[str]:
    """The parameters a typed section of `kind` takes besides ``type``."""
    if name == "regressor":
        return regressor_keys(kind)
    if name == "update_rule":
        from brl_mujoco.learn.update_rules import UPDATE_RULES

        return _keywords(UPDATE_RULES[kind], ("batch", "next_q", "gamma", "minimize"))
    return set(EXPLORATIONS[kind])


def _typed_section(name: str, table: Any, source: str) -> Any:
    if not isinstance(table, dict):
        raise LearnerFileError(source, name, f"expected a table, got {table!r}")
    table = dict(table)
    cls = _TYPED[name]
    kind = table.pop("type", cls.type)
    allowed = _section_types(name)
    if kind not in allowed:
        raise LearnerFileError(source, f"{name}.type", f"expected one of {allowed}, got {kind!r}")
    keys = _section_parameters(name, kind)
    unknown = sorted(set(table) - keys)
    if unknown:
        raise LearnerFileError(source, f"{name}.{unknown[0]}", f"not a parameter of {name} {kind!r}; allowed: "
                               f"{sorted(keys) or 'none'}")  # fmt: skip
    if name == "exploration":
        for key, value in table.items():
            problem = _EXPLORATION_CHECKS[key](value)
            if problem is not None:
                raise LearnerFileError(source, f"{name}.{key}", f"expected {problem}, got {value!r}")
    if name == "regressor" and "hidden_layer_sizes" in table:  # JSON and TOML have lists; the regressor a tuple
        sizes = table["hidden_layer_sizes"]
        if not isinstance(sizes, list | tuple) or not all(is_integer(s, 1) for s in sizes):
            raise LearnerFileError(source, "regressor.hidden_layer_sizes",
                                   f"expected a list of integers >= 1, got {sizes!r}")  # fmt: skip
        table["hidden_layer_sizes"] = tuple(sizes)
    return cls(kind, table)


def _learner_from_table(table: dict[str, Any], source: str) -> LearnerConfig:
    if "extends" in table:
        raise LearnerFileError(source, "extends", "is resolved by load_learner; from_dict takes merged tables")
    sections = {name: _typed_section(name, table.pop(name), source) for name in _TYPED if name in table}
    config = LearnerConfig(**_fields_from_table(LearnerConfig, table, source, ""), **sections)
    _check_combinations(config, source)
    return config


def _check_combinations(config: LearnerConfig, source: str) -> None:
    """Rules across sections, named in the file's terms (the learners check the rest when built)."""
    if config.exploration.type == "gp_optimism" and config.regressor.type not in ("gp", "local_gp"):
        raise LearnerFileError(source, "exploration.type", "'gp_optimism' needs a GP regressor ('gp' or 'local_gp'), "
                               f"got {config.regressor.type!r}")  # fmt: skip
    model = config.model
    if model is not None and model.imagination is not None:
        if model.synthetic_ratio:
            raise LearnerFileError(source, "model.synthetic_ratio", "imagination replaces the planner's synthetic "
                                   f"transitions: expected 0, got {model.synthetic_ratio!r}")  # fmt: skip
        if not config.bounded_values:
            raise LearnerFileError(source, "bounded_values", "imagination restarts its second fit from the cost to "
                                   "go's upper bound: expected true")  # fmt: skip
    if config.acceptance is not None and config.acceptance.quorum is not None and config.acceptance.model != "ensemble":
        raise LearnerFileError(source, "acceptance.quorum", "a quorum of members needs model = 'ensemble'")


# -- learner files -------------------------------------------------------------------------------------
def merge_tables(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """`base` with `override`'s keys put in, tables merged key by key (an ``extends`` child over its parent)."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            if "type" in value and value["type"] != out[key].get("type") and key in _TYPED:
                out[key] = dict(value)  # another type: its parameters start afresh
            else:
                out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def _learner_path(name_or_path: str | Path, near: Path | None = None) -> Path:
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or "\\" in text:
        path = Path(text) if near is None or Path(text).is_absolute() else near / text
        return path
    for folder in ((near,) if near is not None else ()) + (learners_dir(),):
        path = folder / f"{text}.toml"
        if path.is_file():
            return path
    return learners_dir() / f"{text}.toml"


def _read_table(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    """The file's tables with its ``extends`` chain merged in (parents found beside it, then shipped)."""
    source = str(path)
    if path.resolve() in chain:
        cycle = " -> ".join(p.stem for p in (*chain, path.resolve()))
        raise LearnerFileError(source, "extends", f"cycle: {cycle}")
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise LearnerFileError(source, "file", f"no such learner file; shipped learners: {learner_names()}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise LearnerFileError(source, "file", f"cannot read: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise LearnerFileError(source, "file", f"not valid TOML ({e})") from None
    parent = table.pop("extends", None)
    if parent is None:
        return table
    if not isinstance(parent, str) or not parent:
        raise LearnerFileError(source, "extends", f"expected a learner name or file, got {parent!r}")
    parent_path = _learner_path(parent, near=path.parent)
    if not parent_path.is_file():
        raise LearnerFileError(source, "extends", f"no learner {parent!r} (looked for {parent_path}); shipped "
                               f"learners: {learner_names()}")  # fmt: skip
    inherited = _read_table(parent_path, (*chain, path.resolve()))
    inherited.pop("description", None)  # each learner says what it is
    return merge_tables(inherited, table)


def load_learner(name_or_path: str | Path) -> LearnerConfig:
    """The learner a shipped name (``"nfq-qbatch"``) or a learner file's path names, validated.

    Raises:
        LearnerFileError: the file is missing or malformed, or a key or value is not allowed
            (the message names the file and the key).
    """
    path = _learner_path(name_or_path)
    if not path.is_file() and not str(name_or_path).endswith(".toml"):
        raise LearnerFileError(str(name_or_path), "learner", f"unknown learner; shipped: {learner_names()} "
                               "(or the path of a .toml learner file)")  # fmt: skip
    table = _read_table(path, ())
    table.setdefault("name", path.stem)
    table.setdefault("description", "")
    return LearnerConfig.from_dict(table, source=str(path))


def learner_names() -> list[str]:
    """The shipped learners' names (the stems of `learners/*.toml`), sorted."""
    return sorted(p.stem for p in learners_dir().glob("*.toml"))


@lru_cache(maxsize=1)
def _shipped() -> tuple[tuple[str, LearnerConfig], ...]:
    return tuple((name, load_learner(name)) for name in learner_names())


def shipped_learners() -> dict[str, LearnerConfig]:
    """Every shipped learner by name (loaded once)."""
    return dict(_shipped())


# -- the experiment ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExperimentConfig:
    """One run: a task, a learner, a budget and a seed; round-trips through JSON.

    The learner's times resolve with the task's control period here, so the run's discount and
    decision period per control step are `gamma` and `action_repeat`.

    `validation_starts` is the size of the run's validation set: fresh draws from the task's
    evaluation-start distribution (`brl_mujoco.envs.spec.fresh_evaluation_starts`, a seed
    derived from `seed`) on which every evaluated greedy policy is also run; the run's best
    (reported, saved) policy is the one of lowest validation cost, so the fixed evaluation
    starts stay a test set (docs/evaluation.md). 0 selects on the evaluation starts themselves,
    the rule before validation existed: a ``config.json`` without the key (written before it
    existed) reads back as 0, the rule that run used.
    """

    task: str
    learner: LearnerConfig = field(default_factory=lambda: load_learner(DEFAULT_LEARNER))
    episodes: int = 20
    seed: int = 0
    eval_every: int = 1
    stop_when_solved: bool = False
    validation_starts: int = 100

    @property
    def control_period(self) -> float:
        from brl_mujoco.envs.registry import get_spec

        return get_spec(self.task).control_period

    @property
    def action_repeat(self) -> int:
        """Control steps per decision: the learner's decision period in whole steps, at least one."""
        return max(1, round(self.learner.decision_period / self.control_period))

    @property
    def gamma(self) -> float:
        """The discount per control step: ``1 - control_period / discount_horizon`` (its effective horizon)."""
        gamma = 1.0 - self.control_period / self.learner.discount_horizon
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"learner {self.learner.name!r}: discount_horizon {self.learner.discount_horizon} s is "
                             f"shorter than {self.task}'s control period {self.control_period} s")  # fmt: skip
        return gamma

    def decisions(self, seconds: float) -> int:
        """A duration of the learner's (a planning horizon) in decisions, at least one."""
        return max(1, round(seconds / (self.control_period * self.action_repeat)))

    def to_json(self) -> str:
        raw = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        raw["learner"] = self.learner.to_dict()
        return json.dumps(raw, indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str, source: str = "config.json") -> ExperimentConfig:
        """Read `to_json`'s text back.

        Raises:
            ValueError: not JSON, unknown keys, or a learner that fails its schema (`LearnerFileError`).
        """
        raw = json.loads(text)
        if not isinstance(raw, dict) or not isinstance(raw.get("learner"), dict):
            raise ValueError(f"{source}: expected an experiment config with a learner table")  # noqa: TRY004  (callers catch a bad config as ValueError)
        learner = LearnerConfig.from_dict(raw.pop("learner"), source=f"{source} learner")
        unknown = sorted(set(raw) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"{source}: unknown keys {unknown}")
        raw.setdefault("validation_starts", 0)  # written before validation: that run selected on the test starts
        return cls(learner=learner, **raw)
