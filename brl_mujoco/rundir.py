"""The run directory of ``brl train``: every artefact of one growing-batch run, written atomically.

Layout::

    RUN/
      config.json           the resolved ExperimentConfig (ExperimentConfig.from_json round-trips it)
      batch.npz             the batch F so far (brl_mujoco.data.save_batch: checksummed, no pickle)
      checkpoint/
        state.json          the commit point: episodes done, their metrics, the FQI losses, the
                            batch digest, the best episode, and which weight files belong to it
        q-<E>.safetensors   the Q-function after episode E (neural learners only)
        best-<E>.safetensors  the best policy's Q-function (neural learners only)
      metrics.csv           one row per episode (`brl_mujoco.metrics_file`)
      learning_curve.png    evaluation cost vs episodes and vs interaction seconds
      recordings/*.rrd      best-policy.rrd (the best policy from the first evaluation start),
                            episode-<K>.rrd (training episodes, ``--record-every``, ``brl replay``);
                            written by `brl_mujoco.replay`
      best_policy/
        policy.json         the config, the episode and its metrics, the kind of weights
        weights-<E>.safetensors (neural), or batch-<E>.npz (trees, GPs: the episodes it was learned
                            from); E is the best episode

Atomicity: every file is written to a hidden temporary name in its own folder and moved into
place with ``os.replace``, so a run killed at any moment leaves each file either as it was or
complete. Weight files carry the episode in their name and ``state.json`` names (and hashes)
the ones it uses, so the checkpoint is consistent however the writes interleave with a kill;
files no state refers to are removed after the state is committed.

Regressors with no pickle-free state (scikit-learn's ExtraTrees and GPs) are not saved: on
resume the Q-function is rebuilt by replaying the FQI updates over the saved batch's episode
prefixes (`Experiment.restore`). A run is a pure function of its config, so the rebuilt
Q-function is identical to the lost one. For the same reason their ``best_policy/`` holds the
batch of the episodes it was learned from, and loading it replays those updates.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from brl_mujoco.config import ExperimentConfig
from brl_mujoco.data import Batch, BatchFileError, load_batch, save_batch
from brl_mujoco.data.atomic import TMP_PREFIX, atomic_path, atomic_write_bytes, atomic_write_text
from brl_mujoco.experiment import EpisodeMetrics, Experiment
from brl_mujoco.learn.fqi import FittedQIteration
from brl_mujoco.metrics_file import METRIC_COLUMNS, format_metrics_csv

__all__ = [
    "Checkpoint",
    "RunDir",
    "RunDirError",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "best_q_function",
    "snapshot_regressors",
]

CHECKPOINT_FORMAT, CHECKPOINT_VERSION = "brl_mujoco.checkpoint", 1
POLICY_FORMAT, POLICY_VERSION = "brl_mujoco.best_policy", 1


class RunDirError(ValueError):
    """A run directory that is missing, not one, inconsistent or corrupt (one-line message)."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# -- weights -------------------------------------------------------------------------------------
def _neural_class() -> type | None:
    try:  # torch loads only for a run that has neural regressors to save
        from brl_mujoco.learn.neural import NeuralQRegressor
    except ImportError:
        return None
    return NeuralQRegressor


def _has_weights(regressors: Sequence[Any]) -> bool:
    """Whether these regressors have pickle-free state (`NeuralQRegressor.to_state`)."""
    if not regressors or any(type(r).__name__ != "NeuralQRegressor" for r in regressors):
        return False
    cls = _neural_class()
    return cls is not None and all(isinstance(r, cls) for r in regressors)


def _encode_weights(regressors: Sequence[Any]) -> tuple[list[dict[str, Any]], bytes]:
    """(JSON configs, safetensors bytes) of NeuralQRegressors; tensors are keyed ``<index>.<name>``."""
    from safetensors.numpy import save

    configs, tensors = [], {}
    for i, reg in enumerate(regressors):
        config, arrays = reg.to_state()
        configs.append(config)
        tensors.update({f"{i}.{name}": np.ascontiguousarray(a) for name, a in arrays.items()})
    return configs, save(tensors)


def _decode_weights(configs: list[dict[str, Any]], data: bytes) -> list[Any]:
    from safetensors.numpy import load

    cls = _neural_class()
    if cls is None:
        raise RunDirError("these weights need torch (brl_mujoco.learn.neural), which does not import")
    tensors = load(data)
    regressors = []
    for i, config in enumerate(configs):
        prefix = f"{i}."
        arrays = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        regressors.append(cls.from_state(config, arrays))
    return regressors


def snapshot_regressors(fqi: Any) -> list[Any]:
    """The learner's current Q-function (an in-memory copy), as `Experiment.run_episode`'s snapshot."""
    return copy.deepcopy(fqi.regressors_)


def best_q_function(exp: Experiment) -> FittedQIteration | None:
    """The best policy's Q-function from `exp`'s in-memory snapshot, or None where there is none.

    A shallow copy of the (inner, for a model-based learner) `FittedQIteration` with the snapshot's
    regressors: the live learner is not touched. None too for a learner whose greedy policy plans in
    its model (`ModelBasedFQI.greedy_plans`): the regressors alone are not that policy (replay the
    saved best one).
    """
    base = exp.fqi
    while not isinstance(base, FittedQIteration) and hasattr(base, "fqi"):  # model-based, gated: the inner FQI
        base = base.fqi
    if exp.best_state is None or not isinstance(base, FittedQIteration) or getattr(exp.fqi, "greedy_plans", False):
        return None
    q = copy.copy(base)
    q.regressors_ = exp.best_state
    return q


# -- metrics -------------------------------------------------------------------------------------
def _metrics_to_json(metrics: Sequence[EpisodeMetrics]) -> list[dict[str, Any]]:
    rows = []
    for m in metrics:  # NaN (episodes not evaluated) as null: strict JSON has no NaN
        rows.append(
            {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in dataclasses.asdict(m).items()}
        )
    return rows


def _metrics_from_json(rows: Any) -> list[EpisodeMetrics]:
    if not isinstance(rows, list):
        raise TypeError("metrics is not a list")
    out = []
    for row in rows:
        if not isinstance(row, dict) or set(row) != set(METRIC_COLUMNS):
            raise TypeError(f"a metrics row does not have the columns {list(METRIC_COLUMNS)}")
        values = {k: (float("nan") if v is None else v) for k, v in row.items()}
        out.append(EpisodeMetrics(**values))
    return out


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """What ``checkpoint/`` holds: the run after `episodes` episodes."""

    episodes: int
    batch: Batch | None  # None before the first episode
    metrics: list[EpisodeMetrics]
    losses: list[float]
    regressors: list[Any] | None  # None: rebuilt by replay
    best_regressors: list[Any] | None
    options: dict[str, Any]


class RunDir:
    """One run directory (see the module docstring for its layout).

    Args:
        path: the folder; `create` makes a new one, `open` checks an existing one.
    """

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self.config_path = self.path / "config.json"
        self.batch_path = self.path / "batch.npz"
        self.checkpoint_dir = self.path / "checkpoint"
        self.state_path = self.checkpoint_dir / "state.json"
        self.metrics_path = self.path / "metrics.csv"
        self.curve_path = self.path / "learning_curve.png"
        self.recordings_dir = self.path / "recordings"
        self.best_dir = self.path / "best_policy"
        self.best_recording = self.recordings_dir / "best-policy.rrd"
        self._curve_of: tuple[int, int] | None = None  # (episodes, evaluations) last drawn by this process

    # -- creation and opening ------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | os.PathLike[str], config: ExperimentConfig) -> RunDir:
        """Make a new run directory holding `config.json`.

        Raises:
            RunDirError: `path` exists and is not an empty folder.
        """
        run = cls(path)
        run.check_new()
        for folder in (run.path, run.checkpoint_dir, run.recordings_dir, run.best_dir):
            folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run.config_path, config.to_json() + "\n")
        return run

    def check_new(self) -> None:
        """Raise RunDirError unless the folder is free for a new run (absent or empty)."""
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            what = "a run directory" if self.config_path.is_file() else "not empty"
            raise RunDirError(
                f"{self.path} already exists and is {what}; resume it with --resume {self.path} or choose another --out"
            )

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> RunDir:
        """An existing run directory (its config is checked by `read_config`).

        Raises:
            RunDirError: `path` is not a folder with a readable ``config.json``.
        """
        run = cls(path)
        if not run.path.is_dir():
            raise RunDirError(f"{run.path} is not a run directory (no such folder); `brl train --out DIR` makes one")
        if not run.config_path.is_file():
            raise RunDirError(f"{run.path} is not a run directory (no config.json); `brl train --out DIR` makes one")
        run.read_config()
        return run

    def read_config(self) -> ExperimentConfig:
        """The run's `ExperimentConfig` from ``config.json``."""
        try:
            return ExperimentConfig.from_json(self.config_path.read_text())
        except (OSError, ValueError, TypeError, KeyError, AttributeError) as e:
            raise RunDirError(f"{self.config_path}: not a valid ExperimentConfig ({type(e).__name__}: {e})") from None

    def clean_temporaries(self) -> None:
        """Remove the temporary files a killed run left behind (they never replaced anything)."""
        for folder in (self.path, self.checkpoint_dir, self.recordings_dir, self.best_dir):
            if folder.is_dir():
                for tmp in folder.glob(f"{TMP_PREFIX}*"):
                    tmp.unlink(missing_ok=True)
                for tmp in folder.glob(".*.npz.*.tmp"):  # save_batch's own temporaries
                    tmp.unlink(missing_ok=True)

    # -- saving after an episode ---------------------------------------------------------------
    def save_episode(self, exp: Experiment, options: dict[str, Any] | None = None) -> None:
        """Write everything that changed in the episode `exp` just ran, the checkpoint last-but-derived.

        Order: batch, checkpoint weights, ``state.json`` (the commit point), then the files derived
        from it (metrics, curve, best policy), which `refresh_derived` rewrites on resume if a kill
        came between.
        """
        env = exp.env
        save_batch(
            exp.batch,
            self.batch_path,
            task_id=exp.config.task,
            task_version=exp.spec.version,
            observation_space=env.observation_space,
            action_space=env.action_space,
            seed=exp.config.seed,
            extra={"episodes": exp.episode},
        )
        self._save_state(exp, options or {})
        self.refresh_derived(exp, evaluated=not math.isnan(exp.metrics[-1].mean_test_cost))

    def _save_state(self, exp: Experiment, options: dict[str, Any]) -> None:
        k = exp.episode
        state: dict[str, Any] = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "episodes": k,
            "batch_digest": exp.batch.digest(),
            "batch_transitions": len(exp.batch),
            "metrics": _metrics_to_json(exp.metrics),
            "losses": list(exp.fqi.losses_),
            "options": options,
            "best_episode": None if exp.best is None else exp.best.episode,
            "q": {"kind": "replay"},
            "best": {"kind": "replay"},
        }
        keep = {"state.json"}
        # Weights only for a plain FQI learner: a model-based one has state beyond its regressors.
        if type(exp.fqi) is FittedQIteration and _has_weights(exp.fqi.regressors_):
            for key, name, regressors in (
                ("q", f"q-{k:06d}.safetensors", exp.fqi.regressors_),
                ("best", None, exp.best_state),
            ):
                if regressors is None:
                    state[key] = {"kind": "none"}
                    continue
                name = name or f"best-{exp.best.episode:06d}.safetensors"
                configs, data = _encode_weights(regressors)
                path = self.checkpoint_dir / name
                if not (path.is_file() and _sha256(path.read_bytes()) == _sha256(data)):
                    atomic_write_bytes(path, data)
                state[key] = {"kind": "weights", "file": name, "sha256": _sha256(data), "regressors": configs}
                keep.add(name)
        atomic_write_text(self.state_path, json.dumps(state, indent=1, sort_keys=True, allow_nan=False) + "\n")
        for old in self.checkpoint_dir.glob("*.safetensors"):  # only now are older weights unreferenced
            if old.name not in keep:
                old.unlink(missing_ok=True)

    def refresh_derived(self, exp: Experiment, evaluated: bool = True) -> None:
        """Rewrite metrics.csv, and where needed the learning curve and ``best_policy/``."""
        self.write_metrics(exp.metrics)
        drawn = (len(exp.metrics), sum(not math.isnan(m.mean_test_cost) for m in exp.metrics))
        if (evaluated and self._curve_of != drawn) or not self.curve_path.is_file():
            self.write_learning_curve(exp.metrics, title=f"{exp.config.task}  seed {exp.config.seed}")
            self._curve_of = drawn
        if exp.best is not None and self._saved_best_episode() != exp.best.episode:
            self.save_best_policy(exp)

    def write_metrics(self, metrics: Sequence[EpisodeMetrics]) -> None:
        """``metrics.csv``: a header of `METRIC_COLUMNS`, one row per episode (`brl_mujoco.metrics_file`)."""
        atomic_write_text(self.metrics_path, format_metrics_csv(metrics))

    def write_learning_curve(self, metrics: Sequence[EpisodeMetrics], title: str = "") -> None:
        """``learning_curve.png``: mean evaluation cost against episodes and interaction seconds."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure  # no pyplot: no global backend or figure state

        rows = [m for m in metrics if not math.isnan(m.mean_test_cost)]
        fig = Figure(figsize=(10, 4), dpi=100, layout="constrained")
        FigureCanvasAgg(fig)
        for ax, key, label in zip(
            fig.subplots(1, 2), ("episode", "interaction_seconds"), ("episodes", "interaction time [s]")
        ):
            ax.plot([getattr(m, key) for m in rows], [m.mean_test_cost for m in rows], "o-", ms=3)
            ax.set_xlabel(label)
            ax.set_ylabel("mean evaluation cost (lower is better)")
            ax.grid(alpha=0.3)
            if not rows:
                ax.text(0.5, 0.5, "no evaluation yet", ha="center", va="center", transform=ax.transAxes)
        fig.suptitle(title)
        with atomic_path(self.curve_path) as tmp:
            fig.savefig(tmp, format="png")

    # -- the best policy -----------------------------------------------------------------------
    def _saved_best_episode(self) -> int | None:
        try:
            return int(json.loads((self.best_dir / "policy.json").read_text())["episode"])
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def save_best_policy(self, exp: Experiment) -> None:
        """``best_policy/``: the best policy's config, metrics and weights (or its batch, for replay).

        ``policy.json`` is written last and names the content file with its hash, so a kill in
        between leaves the previous best policy loadable or the new one whole.
        """
        best = exp.best
        if best is None:
            return
        self.best_dir.mkdir(exist_ok=True)
        policy: dict[str, Any] = {
            "format": POLICY_FORMAT,
            "version": POLICY_VERSION,
            "episode": best.episode,
            "metrics": _metrics_to_json([best])[0],
            "config": json.loads(exp.config.to_json()),
        }
        if type(exp.fqi) is FittedQIteration and exp.best_state is not None and _has_weights(exp.best_state):
            configs, data = _encode_weights(exp.best_state)
            name = f"weights-{best.episode:06d}.safetensors"
            policy.update(kind="weights", regressors=configs)
            atomic_write_bytes(self.best_dir / name, data)
        else:  # the episodes it was learned from: loading replays their FQI updates
            prefix = exp.batch.real().select_episodes(np.arange(best.episode))
            name = f"batch-{best.episode:06d}.npz"
            save_batch(
                prefix,
                self.best_dir / name,
                task_id=exp.config.task,
                task_version=exp.spec.version,
                observation_space=exp.env.observation_space,
                action_space=exp.env.action_space,
                seed=exp.config.seed,
                extra={"episodes": best.episode},
            )
            data = (self.best_dir / name).read_bytes()
            policy.update(kind="replay")
        policy.update(file=name, sha256=_sha256(data))
        atomic_write_text(self.best_dir / "policy.json", json.dumps(policy, indent=1, sort_keys=True) + "\n")
        for other in [*self.best_dir.glob("weights-*.safetensors"), *self.best_dir.glob("batch-*.npz")]:
            if other.name != name:  # unreferenced only now
                other.unlink(missing_ok=True)

    def load_best_policy(self) -> tuple[ExperimentConfig, Experiment, EpisodeMetrics]:
        """The best policy as an `Experiment` whose ``fqi`` is that policy's Q-function.

        Returns:
            ``(config, experiment, metrics of the best episode)``; close the experiment when done.

        Raises:
            RunDirError: no best policy yet, or a corrupt one.
        """
        config = self.read_config()
        path = self.best_dir / "policy.json"
        if not path.is_file():
            raise RunDirError(
                f"{self.path} has no best policy yet (no best_policy/policy.json): it has not "
                "finished an evaluated episode; resume it with `brl train --resume`"
            )
        try:
            policy = json.loads(path.read_text())
            if policy.get("format") != POLICY_FORMAT or policy.get("version") != POLICY_VERSION:
                raise ValueError(f"format {policy.get('format')!r} version {policy.get('version')!r}")
            data = (self.best_dir / policy["file"]).read_bytes()
            if _sha256(data) != policy["sha256"]:
                raise ValueError(f"{policy['file']} does not match its checksum")
            best = _metrics_from_json([policy["metrics"]])[0]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise RunDirError(f"{self.best_dir}: corrupt best policy ({type(e).__name__}: {e})") from None
        exp = Experiment(config)
        try:
            if policy["kind"] == "weights":
                exp.fqi.regressors_ = _decode_weights(policy["regressors"], data)
            else:
                batch, _ = load_batch(self.best_dir / policy["file"], expect_task_id=config.task)
                exp.restore(
                    batch,
                    [
                        dataclasses.replace(best, episode=k + 1, mean_test_cost=float("nan"))
                        for k in range(batch.real().n_episodes)
                    ],
                )
        except (OSError, ValueError, KeyError, TypeError) as e:
            exp.close()
            raise RunDirError(f"{self.best_dir}: corrupt best policy ({type(e).__name__}: {e})") from None
        return config, exp, best

    # -- resuming ------------------------------------------------------------------------------
    def load_checkpoint(self, config: ExperimentConfig) -> Checkpoint:
        """Read and verify the checkpoint (no checkpoint yet: zero episodes).

        Raises:
            RunDirError: a corrupt or inconsistent checkpoint, naming the file and the problem.
        """
        if not self.state_path.is_file():
            return Checkpoint(0, None, [], [], None, None, {})
        where = self.state_path
        try:
            state = json.loads(self.state_path.read_text())
            if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
                raise ValueError("not a brl_mujoco checkpoint")
            if state.get("version") != CHECKPOINT_VERSION:
                raise ValueError(
                    f"checkpoint version {state.get('version')!r}, this library reads {CHECKPOINT_VERSION}"
                )
            k = state["episodes"]
            metrics = _metrics_from_json(state["metrics"])
            if not isinstance(k, int) or len(metrics) != k or [m.episode for m in metrics] != list(range(1, k + 1)):
                raise ValueError(f"{k!r} episodes but metrics for episodes {[m.episode for m in metrics]}")
            where = self.batch_path
            batch, _ = load_batch(self.batch_path, expect_task_id=config.task)
            if batch.real().n_episodes < k:
                raise ValueError(f"holds {batch.real().n_episodes} episodes, the checkpoint needs {k}")
            # A kill after the batch was saved and before the state: the batch is one episode ahead.
            batch = _leading_rows(batch, state["batch_transitions"])
            if batch.digest() != state["batch_digest"]:
                raise ValueError("does not match the checkpoint's batch digest")
            where = self.checkpoint_dir
            weights = {}
            for key in ("q", "best"):
                entry = state[key]
                if entry["kind"] != "weights":
                    weights[key] = None
                    continue
                data = (self.checkpoint_dir / entry["file"]).read_bytes()
                if _sha256(data) != entry["sha256"]:
                    raise ValueError(f"{entry['file']} does not match its checksum")
                weights[key] = _decode_weights(entry["regressors"], data)
            losses = [float(x) for x in state["losses"]]
            options = dict(state.get("options") or {})
        except RunDirError:
            raise
        except FileNotFoundError as e:
            raise RunDirError(f"{where}: corrupt checkpoint (missing {e.filename})") from None
        except (OSError, ValueError, KeyError, TypeError, BatchFileError) as e:
            raise RunDirError(f"{where}: corrupt checkpoint ({type(e).__name__}: {e})") from None
        return Checkpoint(k, batch, metrics, losses, weights["q"], weights["best"], options)

    def restore(self, exp: Experiment, checkpoint: Checkpoint, progress: Callable[[int], None] | None = None) -> None:
        """Put `exp` (fresh) where the checkpoint stood; replays FQI where there are no weights."""
        if checkpoint.episodes == 0:
            return
        exp.restore(
            checkpoint.batch,
            checkpoint.metrics,
            regressors=checkpoint.regressors,
            losses=checkpoint.losses,
            snapshot=snapshot_regressors,
            best_state=checkpoint.best_regressors,
        )
        if progress is not None:
            progress(checkpoint.episodes)


def _leading_rows(batch: Batch, n: Any) -> Batch:
    """The episodes of `batch` that lie within its first `n` rows (the batch as a checkpoint saw it)."""
    if not isinstance(n, int) or not 0 <= n <= len(batch):
        raise ValueError(f"the checkpoint counts {n!r} transitions, the batch has {len(batch)}")
    _, stops = batch.episode_bounds()
    return batch.select_episodes(stops <= n)
