"""``brl``: list tasks, train, evaluate, replay, benchmark and reproduce from the command line.

Every command that fails on bad input prints one ``brl <command>: error: ...`` line naming what
was wrong and what is allowed, and exits with status 2 without touching what was saved.
``brl train`` exits with 130 on Ctrl-C (SIGINT) and 143 on SIGTERM, after the checkpoint of
the last finished episode is on disk; ``brl train --resume RUN`` continues it to the same
result as an uninterrupted run. The run directory's layout is documented in `brl_mujoco.rundir`.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

from brl_mujoco.config import DEFAULT_LEARNER

app = typer.Typer(
    name="brl",
    help="brl_mujoco: MuJoCo batch-RL benchmarks. Train fitted-Q learners headless, look at the result in Rerun.",
    no_args_is_help=True,
    rich_markup_mode="markdown",
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

DEFAULT_EPISODES = 20
_TRAIN_DEFAULTS = {"episodes": DEFAULT_EPISODES, "seed": 0, "eval_every": 1}


class UserError(Exception):
    """Bad input: reported as one line and exit status 2."""


def _fail(message: str) -> NoReturn:
    raise UserError(message)


def _load_learner(learner: str) -> Any:
    """The learner a name of `brl list` or a learner file's path names; bad files are one-line errors."""
    from brl_mujoco.config import LearnerFileError, load_learner

    try:
        return load_learner(learner)
    except LearnerFileError as e:
        _fail(str(e))


def _resolve_task(task: str) -> str:
    """A registered id for `task` (an id, or a name such as ``MountainCar``)."""
    from brl_mujoco import list_tasks

    ids = sorted(t.env_id for t in list_tasks())
    if task in ids:
        return task
    short = [i for i in ids if task in (i.split("/", 1)[1], i.split("/", 1)[1].rsplit("-v", 1)[0])]
    if len(short) == 1:
        return short[0]
    _fail(f"unknown task {task!r}; allowed: {', '.join(ids)} (see `brl list`)")


# -- --set KEY=VALUE -------------------------------------------------------------------------------
def _parse_value(raw: str) -> Any:
    """A JSON value (``20``, ``0.5``, ``true``, ``[20, 20]``, ``null``), else the text itself."""
    try:
        return json.loads(raw)
    except ValueError:
        return raw


def _same_kind(value: Any, current: Any) -> bool:
    if current is None or value is None:
        return True
    if isinstance(current, bool) or isinstance(value, bool):
        return isinstance(current, bool) and isinstance(value, bool)
    if isinstance(current, float):
        return isinstance(value, int | float)
    if isinstance(current, list | tuple):
        return isinstance(value, list)
    return isinstance(value, type(current))


def apply_settings(config: dict[str, Any], settings: list[str]) -> dict[str, Any]:
    """Apply ``KEY=VALUE`` overrides to an `ExperimentConfig` dict (dotted keys, JSON values).

    Keys of the config and of its learner must exist and keep their type; inside a learner's
    ``regressor_params`` / ``update_params`` any key goes (the regressor validates it).
    """
    for item in settings:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            _fail(f"--set {item!r}: expected KEY=VALUE, e.g. --set learner.regressor.n_epochs=20")
        parts = key.split(".")
        if parts[0] == "task":
            _fail("--set task=...: the task is the TASK argument")
        target = config
        for depth, part in enumerate(parts[:-1]):
            if not isinstance(target, dict) or part not in target or not isinstance(target[part], dict):
                allowed = (
                    sorted(k for k, v in target.items() if isinstance(v, dict)) if isinstance(target, dict) else []
                )
                _fail(
                    f"--set {key}: {'.'.join(parts[: depth + 1])!r} is not a group of settings; groups here: {allowed}"
                )
            target = target[part]
        last, value = parts[-1], _parse_value(raw)
        free = len(parts) >= 3  # inside regressor_params / update_params
        if not free:
            if last not in target:
                where = ".".join(parts[:-1]) or "the config"
                _fail(f"--set {key}: unknown setting {last!r} in {where}; allowed: {', '.join(sorted(target))}")
            if not _same_kind(value, target[last]):
                _fail(f"--set {key}={raw}: expected a value like {json.dumps(target[last])}, got {json.dumps(value)}")
        target[last] = value
    return config


def _build_config(task: str, learner: str, episodes: int, seed: int, eval_every: int, settings: list[str]) -> Any:
    from brl_mujoco.config import ExperimentConfig

    raw = json.loads(
        ExperimentConfig(
            task=task, learner=_load_learner(learner), episodes=episodes, seed=seed, eval_every=eval_every
        ).to_json()
    )
    raw = apply_settings(raw, settings)
    try:
        config = ExperimentConfig.from_json(json.dumps(raw))
    except (TypeError, ValueError) as e:
        _fail(f"--set: {e}")
    from brl_mujoco.rundir import config_problem

    problem = config_problem(config)  # episodes and eval_every in 1..10**6, 0 <= seed < 2**32
    if problem is not None:
        _fail(problem)
    return config


def _resume_conflicts(
    config: Any, task: str | None, learner: str | None, given: dict[str, int | None], settings: list[str]
) -> list[str]:
    """How the options given with ``--resume`` differ from the run's config (none: continue as saved)."""
    from brl_mujoco.config import ExperimentConfig

    saved = json.loads(config.to_json())
    raw = json.loads(config.to_json())
    if task:
        raw["task"] = _resolve_task(task)
    if learner:
        raw["learner"] = _load_learner(learner).to_dict()
    raw.update({k: v for k, v in given.items() if v is not None})
    try:
        want = json.loads(ExperimentConfig.from_json(json.dumps(apply_settings(raw, settings))).to_json())
    except (TypeError, ValueError) as e:
        _fail(f"--set: {e}")
    return [
        f"{k} differs" if isinstance(saved[k], dict) else f"{k} {want.get(k)!r} vs the run's {saved[k]!r}"
        for k in saved
        if want.get(k) != saved[k]
    ]


def _make_experiment(config: Any, learner: str = "") -> Any:
    """The `Experiment` of `config`, after a smoke fit that rejects bad regressor settings early."""
    import numpy as np
    from sklearn.base import clone

    from brl_mujoco.experiment import Experiment

    what = f"learner {learner!r}" if learner else "the learner"
    try:
        exp = Experiment(config)
    except (TypeError, ValueError) as e:
        _fail(f"bad settings for {what}: {e}")
    fqi, spec = exp.fqi, exp.spec
    n_inputs = spec.n_features + (fqi.action_features.shape[1] if fqi.action_encoding == "input" else 0)
    rng = np.random.default_rng(0)
    try:  # hyperparameters are checked at fit time (scikit-learn's contract): try them on 8 points
        clone(fqi.regressor).fit(rng.uniform(-1, 1, (8, n_inputs)), rng.uniform(0, 1, 8))
    except Exception as e:  # noqa: BLE001  (any failure here is a bad setting)
        exp.close()
        _fail(f"bad regressor settings for {what}: {type(e).__name__}: {e}")
    return exp


# -- file-system errors ----------------------------------------------------------------------------
_OS_HINTS = {
    errno.ENOSPC: "the disk is full: free some space",
    errno.EDQUOT: "the disk quota is spent: free some space",
    errno.EROFS: "it is on a read-only file system: choose a writable folder",
    errno.ENAMETOOLONG: "a name in a path may have at most 255 bytes (NAME_MAX) and a path at most 4095",
    errno.EACCES: "no permission: choose a folder you may write to",
    errno.EPERM: "not permitted: choose a folder you may write to",
    errno.EIO: "the disk reported an input/output error",
}


def _os_error_text(e: OSError, name_file: bool = True) -> str:
    """One line for an `OSError`: the file, what happened, the errno's name, and what to do."""
    if e.errno is None:  # already a sentence (e.g. replay's RecordingWriteError)
        return " ".join(str(e).split())
    where = f"{e.filename}: " if name_file and e.filename is not None else ""
    hint = _OS_HINTS.get(e.errno)
    return f"{where}{e.strerror or e} [{errno.errorcode.get(e.errno, e.errno)}]" + (f"; {hint}" if hint else "")


@contextlib.contextmanager
def _file_errors(run: Any = None) -> Iterator[None]:
    """An `OSError` inside (a full disk, a read-only folder, a name too long) as a one-line error.

    Every save is atomic, so the files already saved are as they were. `run`: a callable giving
    the run directory being trained, if any, to say how to continue it.
    """
    try:
        yield
    except OSError as e:
        text = _os_error_text(e)
        current = run() if run is not None else None
        with contextlib.suppress(OSError):
            if current is not None and current.config_path.is_file():
                text += f"; the files saved before are intact: then continue with brl train --resume {current.path}"
        _fail(text)


# -- interrupts ----------------------------------------------------------------------------------
class _Interrupts:
    """SIGINT/SIGTERM raise KeyboardInterrupt, except while a save is in progress (then after it)."""

    def __init__(self) -> None:
        self.saving = False
        self.pending: int | None = None
        self.signal: int | None = None

    def handler(self, signum: int, frame: Any) -> None:
        self.signal = signum
        if self.saving:
            self.pending = signum
            return
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def installed(self) -> Iterator[None]:
        previous = {s: signal.signal(s, self.handler) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, h in previous.items():
                signal.signal(s, h)

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        self.saving = True
        try:
            yield
        finally:
            self.saving = False
        if self.pending is not None:
            raise KeyboardInterrupt


def _progress_disabled(progress: bool | None) -> bool:
    return not sys.stderr.isatty() if progress is None else not progress


def _echo_err(text: str, quiet: bool) -> None:
    if not quiet:
        typer.echo(text, err=True)


def _nan_to_none(value: Any) -> Any:
    return None if isinstance(value, float) and math.isnan(value) else value


# -- commands ------------------------------------------------------------------------------------
@app.command("list")
def list_command(
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """List the tasks (with their stochastic variants) and the learners."""
    from brl_mujoco import list_tasks

    tasks: dict[str, dict[str, Any]] = {}
    for t in list_tasks():
        entry = tasks.setdefault(
            t.spec.name,
            {
                "id": t.spec.env_id(False),
                "variants": [],
                "summary": t.spec.summary,
                "features": list(t.spec.features),
                "actions": t.spec.n_actions,
            },
        )
        if t.stochastic:
            entry["variants"].append(t.env_id)
    from brl_mujoco.config import shipped_learners

    learners = {
        name: {"description": lc.description, "regressor": lc.regressor.type, "update_rule": lc.update_rule.type,
               "model": lc.model.type if lc.model else None, "acceptance_gate": lc.acceptance is not None}
        for name, lc in shipped_learners().items()
    }  # fmt: skip
    if as_json:
        typer.echo(json.dumps({"tasks": list(tasks.values()), "learners": learners}, indent=2))
        return
    typer.echo("Tasks (TASK of `brl train`; variants: the noisy twin):")
    width = max(len(e["id"]) for e in tasks.values())
    for e in tasks.values():
        variants = f"  [variant: {', '.join(e['variants'])}]" if e["variants"] else ""
        typer.echo(f"  {e['id']:<{width}}  {e['summary']}{variants}")
    typer.echo("\nLearners (--learner; files in learners/, or give a .toml file's path):")
    width = max(map(len, learners))
    for name, lc in learners.items():
        typer.echo(f"  {name:<{width}}  {lc['description']}")


@app.command()
def train(
    task: Annotated[
        str | None,
        typer.Argument(
            metavar="TASK",
            help="Task id or name, e.g. brl/MountainCar-v0 (see `brl list`); omit with --resume.",
            show_default=False,
        ),
    ] = None,
    learner: Annotated[
        str | None,
        typer.Option(
            "--learner",
            "-l",
            metavar="NAME",
            help=f"A learner of `brl list`, or a learner file (.toml). (default: {DEFAULT_LEARNER})",
            show_default=False,
        ),
    ] = None,
    episodes: Annotated[
        int | None,
        typer.Option(
            "--episodes",
            "-n",
            min=1,
            metavar="N",
            show_default=False,
            help=f"Episodes to collect. (default: {DEFAULT_EPISODES})",
        ),
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option(
            "--seed",
            "-s",
            min=0,
            metavar="S",
            show_default=False,
            help="Seed: the run is a pure function of its config. (default: 0)",
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            metavar="DIR",
            show_default=False,
            file_okay=False,
            help="New run directory. (default: runs/TASK-NAME-seedS)",
        ),
    ] = None,
    record_every: Annotated[
        int | None,
        typer.Option(
            "--record-every",
            min=0,
            metavar="K",
            show_default=False,
            help="Also record every K-th training episode (0: none). (default: 0)",
        ),
    ] = None,
    resume: Annotated[
        Path | None,
        typer.Option(
            "--resume",
            metavar="RUN",
            show_default=False,
            help="Continue the run in this directory from its checkpoint.",
        ),
    ] = None,
    eval_every: Annotated[
        int | None,
        typer.Option(
            "--eval-every",
            min=1,
            metavar="K",
            show_default=False,
            help="Evaluate every K episodes (and after the last). (default: 1)",
        ),
    ] = None,
    settings: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            show_default=False,
            help="Override a value of the run's config.json (repeatable; dotted keys, JSON values), "
            "e.g. stop_when_solved=true.",
        ),
    ] = None,
    progress: Annotated[
        bool | None,
        typer.Option(
            "--progress/--no-progress",
            show_default=False,
            help="Progress: bars on a terminal, else one line per episode; --progress: bars; --no-progress: none.",
        ),
    ] = None,
) -> None:
    """Train a learner on a task (growing batch: collect, refit, evaluate), writing a run directory.

    The run directory holds config.json, batch.npz, checkpoint/, metrics.csv, learning_curve.png
    and .rrd, recordings/ (best-policy.rrd: open with `rerun FILE.rrd`) and best_policy/. Ctrl-C
    stops after the last finished episode's checkpoint (exit 130); --resume continues to the same
    result. Prints a JSON summary on stdout; progress goes to stderr.
    """
    from brl_mujoco.rundir import MAX_EPISODES, RunDir, RunDirError

    settings = settings or []
    mode = _train_progress_mode(progress)
    quiet = mode == "none"
    if record_every is not None and record_every > MAX_EPISODES:
        _fail(f"--record-every must be an integer in 0..{MAX_EPISODES} (0: none), got {record_every}")
    run: Any = None
    with _file_errors(lambda: run):
        if resume is not None:
            if out is not None and out != resume:
                _fail(f"give either --out (a new run) or --resume (an existing one), not both ({out} vs {resume})")
            try:
                run = RunDir.open(resume)
                config = run.read_config()
                options = run.read_options()
            except RunDirError as e:
                _fail(str(e))
            conflicts = _resume_conflicts(
                config, task, learner, {"episodes": episodes, "seed": seed, "eval_every": eval_every}, settings
            )
            if record_every is not None and record_every != options["record_every"]:
                conflicts.append(f"record_every {record_every!r} vs the run's {options['record_every']!r}")
            if conflicts:
                _fail(
                    f"--resume {run.path}: options conflict with the run's config.json and options.json "
                    f"({'; '.join(conflicts)}); omit them to continue the run as it was"
                )
            try:  # config.json and options.json never change; the checkpoint is read under the lock
                run.lock()  # one `brl train` at a time; released when this process ends, however it ends
                checkpoint = run.load_checkpoint(config)
            except RunDirError as e:
                _fail(str(e))
            exp = _make_experiment(config)
            try:
                run.clean_temporaries()
                if checkpoint.episodes:
                    replaying = checkpoint.regressors is None
                    _echo_err(
                        f"resuming {run.path} after episode {checkpoint.episodes}"
                        + (" (replaying the FQI updates to rebuild the Q-function)" if replaying else ""),
                        quiet,
                    )
                    try:
                        run.restore(exp, checkpoint)
                    except (ValueError, TypeError) as e:
                        _fail(f"{run.state_path}: corrupt checkpoint, it does not restore ({type(e).__name__}: {e})")
                    run.refresh_derived(exp)
            except BaseException:
                exp.close()
                raise
        else:
            if task is None:
                _fail("missing TASK (e.g. brl/MountainCar-v0; see `brl list`), or --resume RUN to continue a run")
            task_id = _resolve_task(task)
            learner = learner or DEFAULT_LEARNER
            values = {
                k: (v if v is not None else _TRAIN_DEFAULTS[k])
                for k, v in {"episodes": episodes, "seed": seed, "eval_every": eval_every}.items()
            }
            config = _build_config(task_id, learner, values["episodes"], values["seed"], values["eval_every"], settings)
            if out is None:
                out = Path("runs") / f"{task_id.split('/', 1)[1]}-{learner}-seed{config.seed}"
            try:
                RunDir(out).check_new()
            except RunDirError as e:
                _fail(str(e))
            except OSError as e:  # a name too long, a folder that cannot be read
                _fail(f"--out {out}: {_os_error_text(e, name_file=False)}")
            exp = _make_experiment(config, learner)
            try:
                run = RunDir.create(out, config, {"record_every": record_every or 0}, lock=True)
            except RunDirError as e:
                exp.close()
                _fail(str(e))
            except BaseException:
                exp.close()
                raise
        try:
            summary = _train_loop(run, exp, mode)
        finally:
            exp.close()
    typer.echo(json.dumps(summary, indent=2))


def _train_progress_mode(progress: bool | None) -> str:
    """What `brl train` shows on stderr: ``bars`` (a terminal, or --progress), ``lines`` or ``none`` (--no-progress)."""
    if progress is None:
        return "bars" if sys.stderr.isatty() else "lines"
    return "bars" if progress else "none"


def _episode_line(m: Any, episodes: int, best: float, seconds: float) -> str:
    """The progress line of one episode off a terminal (``-`` for an episode not evaluated)."""
    evaluated = not math.isnan(m.mean_test_cost)
    test = f"{m.mean_test_cost:.4g}" if evaluated else "-"
    success = f"{100 * m.success_rate:.0f}%" if evaluated else "-"
    best_text = f"{best:.4g}" if not math.isnan(best) else "-"
    return (f"episode {m.episode}/{episodes}  transitions {m.transitions}  test cost {test}  success {success}  "
            f"best {best_text}  {seconds:.1f} s")  # fmt: skip


class _TrainProgress:
    """`brl train`'s progress on stderr, in its `mode`: tqdm bars (episodes, each episode's fitted-Q
    iterations and evaluation steps), one `_episode_line` per finished episode, or nothing."""

    def __init__(self, exp: Any, mode: str) -> None:
        from tqdm import tqdm

        self.exp, self.mode, self.tqdm = exp, mode, tqdm
        self.bar = tqdm(total=exp.config.episodes, initial=exp.episode, desc=exp.config.task, unit="episode",
                        disable=mode != "bars", dynamic_ncols=True)  # fmt: skip
        self.inner: Any = None  # the running episode's bar below it: fitted-Q, then the evaluation
        self.evaluating = False
        self.started = time.perf_counter()

    def _inner_bar(self, total: int, desc: str, unit: str) -> Any:
        self.close_inner()
        self.inner = self.tqdm(total=total, desc=desc, unit=unit, leave=False, disable=self.mode != "bars",
                               dynamic_ncols=True)  # fmt: skip
        return self.inner

    def before_episode(self, exp: Any) -> Any:
        """`Experiment.run`'s ``before_episode``: starts the episode's clock and fitted-Q bar."""
        self.started = time.perf_counter()
        fits = getattr(exp.fqi, "fits_per_update", lambda n_episodes: 1)(exp.batch.n_episodes + 1)
        bar = self._inner_bar(exp.config.learner.iterations_per_episode * fits, "  fitted-Q", "iter")

        def iteration_done(i: int, loss: float) -> None:
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.3g}")

        return iteration_done

    def evaluation_step(self, steps: int, ended: int) -> None:
        """`Experiment.run`'s ``on_evaluation_step``: the evaluation bar (steps of the evaluation horizon)."""
        if self.mode != "bars":
            return
        evaluator = self.exp.evaluator
        if not self.evaluating:
            self._inner_bar(evaluator.horizon, "  evaluation", "step")
            self.evaluating = True
        self.inner.set_postfix(ended=f"{ended}/{len(evaluator.start_states)}", refresh=False)
        self.inner.update(steps - self.inner.n)

    def episode_done(self, m: Any) -> None:
        """After the episode is saved: the episodes' bar, or its line."""
        self.close_inner()
        best = self.exp.best.mean_test_cost if self.exp.best else float("nan")
        if self.mode == "lines":
            typer.echo(_episode_line(m, self.exp.config.episodes, best, time.perf_counter() - self.started), err=True)
        self.bar.update(1)
        self.bar.set_postfix(cost=f"{m.episode_cost:.3g}", test=f"{m.mean_test_cost:.4g}", best=f"{best:.4g}")

    def close_inner(self) -> None:
        if self.inner is not None:
            self.inner.close()
        self.inner, self.evaluating = None, False

    def close(self) -> None:
        self.close_inner()
        self.bar.close()


def _train_loop(run: Any, exp: Any, mode: str) -> dict[str, Any]:
    from brl_mujoco.replay import (
        episode_recording_path,
        record_policy,
        record_training_episode,
        recording_is_complete,
    )
    from brl_mujoco.rundir import best_q_function, snapshot_regressors

    config = exp.config
    quiet = mode == "none"
    record_every = run.options["record_every"]  # options.json: written with config.json, so a resume keeps it
    interrupts = _Interrupts()

    def record_episode(k: int) -> None:
        path = episode_recording_path(run, k)
        result = record_training_episode(config, exp.batch, k, path)
        if not result["matches"]:
            _echo_err(f"warning: the replay of episode {k} differs from the saved episode ({path})", quiet)

    try:
        with interrupts.installed():
            if record_every:  # recordings a kill (or a full disk, before) left missing or incomplete
                for k in range(record_every, exp.episode + 1, record_every):
                    path = episode_recording_path(run, k)
                    if not (path.is_file() and recording_is_complete(path)):
                        with interrupts.deferred():
                            record_episode(k)
            progress = _TrainProgress(exp, mode)

            def episode_done(m: Any) -> None:
                progress.close_inner()
                with interrupts.deferred():
                    run.save_episode(exp)
                    if record_every and m.episode % record_every == 0:
                        record_episode(m.episode)
                progress.episode_done(m)

            try:
                exp.run(episode_done, snapshot=snapshot_regressors, before_episode=progress.before_episode,
                        on_evaluation_step=progress.evaluation_step)  # fmt: skip
            finally:  # also when interrupted inside an episode
                progress.close()
            with interrupts.deferred():
                if exp.best is not None:
                    q = best_q_function(exp)
                    if q is not None:
                        record_policy(config, q, run.best_recording)
                    else:  # no snapshot in memory: the saved best policy
                        best_exp = _best_policy_experiment(run)
                        try:
                            record_policy(config, best_exp.fqi, run.best_recording)
                        finally:
                            best_exp.close()
                run.refresh_derived(exp)
    except KeyboardInterrupt:
        name = "SIGTERM" if interrupts.signal == signal.SIGTERM else "SIGINT"
        typer.echo(
            f"brl train: interrupted ({name}); the checkpoint after episode {len(_saved_metrics(run))} is saved; "
            f"continue with: brl train --resume {run.path}",
            err=True,
        )
        raise typer.Exit(143 if interrupts.signal == signal.SIGTERM else 130) from None
    best = exp.best
    return {
        "run": str(run.path),
        "task": config.task,
        "episodes": exp.episode,
        "transitions": len(exp.batch),
        "best_episode": best.episode if best else None,
        "best_mean_test_cost": _nan_to_none(best.mean_test_cost) if best else None,
        "best_success_rate": _nan_to_none(best.success_rate) if best else None,
        "solved_at_episode": exp.solved_at.episode if exp.solved_at else None,
        "recording": str(run.best_recording) if best else None,
        "learning_curve": str(run.curve_path),
        "learning_curve_recording": str(run.curve_recording),
        "metrics": str(run.metrics_path),
    }


def _saved_metrics(run: Any) -> list[Any]:
    try:
        return json.loads(run.state_path.read_text())["metrics"]
    except (OSError, ValueError, KeyError):
        return []


def _best_policy_experiment(run: Any) -> Any:
    from brl_mujoco.rundir import RunDirError

    try:
        with _file_errors():
            _, exp, _ = run.load_best_policy()
    except RunDirError as e:
        _fail(str(e))
    return exp


def _open_run(path: Path) -> Any:
    from brl_mujoco.rundir import RunDir, RunDirError

    try:
        with _file_errors():
            return RunDir.open(path)
    except RunDirError as e:
        _fail(str(e))


@app.command()
def evaluate(
    run_dir: Annotated[Path, typer.Argument(metavar="RUN", help="A run directory written by `brl train`.")],
    starts: Annotated[
        int | None,
        typer.Option(
            "--starts",
            "--episodes",
            min=1,
            show_default=False,
            help="Evaluate on the first N evaluation start states. (default: all)",
        ),
    ] = None,
    score: Annotated[
        bool,
        typer.Option("--score", help="Add the normalized score: 0 = random policy, 100 = oracle (docs/datasets.md)."),
    ] = False,
    fresh: Annotated[
        int | None,
        typer.Option("--fresh", min=1, metavar="N", show_default=False,
                     help="Also on N fresh starts from the evaluation starts' distribution (with --score, their score)."),
    ] = None,
) -> None:
    """Evaluate the run's best saved policy on the task's evaluation start states; prints JSON."""
    from brl_mujoco.agents import GreedyPolicy
    from brl_mujoco.envs.registry import get_spec
    from brl_mujoco.evaluate import Evaluator

    if score and starts is not None:
        _fail("--score is on every evaluation start (its references are); leave out --starts")
    run = _open_run(run_dir)
    config = run.read_config()
    refs = _score_references(config.task, fresh is not None) if score else None  # a missing one fails first
    exp = _best_policy_experiment(run)
    config, spec = exp.config, get_spec(exp.config.task)
    all_starts = spec.evaluation.start_states
    if starts is not None and starts > len(all_starts):
        exp.close()
        _fail(f"--starts {starts}: {config.task} has {len(all_starts)} evaluation start states")
    chosen = all_starts if starts is None else all_starts[:starts]
    evaluator = Evaluator(config.task, start_states=chosen, seed=config.seed,
                          action_repeat=config.action_repeat)  # fmt: skip
    extra: dict[str, Any] = {}
    try:
        result = evaluator(GreedyPolicy(exp.fqi))
        if fresh is not None:
            extra = _fresh_figures(config, GreedyPolicy(exp.fqi), fresh, result.mean_test_cost)
        if refs is not None:
            extra = {**_scores(result.mean_test_cost, refs, extra.get("fresh_mean_test_cost")), **extra}
    finally:
        evaluator.close()
        exp.close()
    saved = json.loads((run.best_dir / "policy.json").read_text())
    typer.echo(
        json.dumps(
            {
                "run": str(run.path),
                "task": config.task,
                "best_episode": saved["episode"],
                "starts": len(chosen),
                **result.summary(),
                "solved": result.solved,
                **extra,
            },
            indent=2,
        )
    )


def _score_references(task: str, fresh: bool) -> dict[str, tuple[float, float]]:
    """The published score references of `task` (brl_mujoco.score), or a one-line error naming how to add them."""
    from brl_mujoco.score import reference_costs

    try:
        refs = {"fixed": reference_costs(task)}
        if fresh:
            refs["fresh"] = reference_costs(task, fresh=True)
    except ValueError as e:
        _fail(f"--score: {e}")
    return refs


def _fresh_figures(config: Any, policy: Any, n: int, fixed_cost: float) -> dict[str, Any]:
    """`brl evaluate --fresh N`'s fields: the policy on N fresh starts (seeded by the run's seed, a draw
    apart from its validation starts), and their cost relative to the fixed starts' (`fixed_cost`)."""
    from brl_mujoco.envs.registry import get_spec
    from brl_mujoco.envs.spec import fresh_evaluation_starts
    from brl_mujoco.evaluate import Evaluator

    try:
        states = fresh_evaluation_starts(get_spec(config.task), n, config.seed)
    except ValueError as e:
        _fail(f"--fresh {n}: {e}")
    evaluator = Evaluator(config.task, start_states=states, seed=config.seed, action_repeat=config.action_repeat)
    try:
        result = evaluator(policy)
    finally:
        evaluator.close()
    return {"fresh_starts": n, "fresh_seed": config.seed, "fresh_mean_test_cost": result.mean_test_cost,
            "fresh_success_rate": result.success_rate,
            "fresh_over_fixed": result.mean_test_cost / fixed_cost - 1.0 if fixed_cost > 0 else None}  # fmt: skip


def _scores(cost: float, refs: dict[str, tuple[float, float]], fresh_cost: float | None) -> dict[str, Any]:
    """`brl evaluate --score`'s fields: the normalized score on the fixed starts, and on the fresh ones."""
    from brl_mujoco.score import normalized_score

    out: dict[str, Any] = {"score": normalized_score(cost, *refs["fixed"]), "random_cost": refs["fixed"][0],
                           "oracle_cost": refs["fixed"][1]}  # fmt: skip
    if fresh_cost is not None:
        out["fresh_score"] = normalized_score(fresh_cost, *refs["fresh"])
    return out


@app.command()
def replay(
    run_dir: Annotated[Path, typer.Argument(metavar="RUN", help="A run directory written by `brl train`.")],
    episode: Annotated[
        int | None,
        typer.Option(
            "--episode",
            "-e",
            min=1,
            show_default=False,
            help="Training episode to record (1-based, as in metrics.csv).",
        ),
    ] = None,
    best: Annotated[bool, typer.Option("--best", help="Record the best policy's rollout instead.")] = False,
    start: Annotated[int, typer.Option("--start", min=0, help="With --best: the evaluation start state index.")] = 0,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            dir_okay=False,
            show_default=False,
            help="The .rrd file (.mp4 with --video) to write. (default: RUN/recordings/...)",
        ),
    ] = None,
    video: Annotated[
        bool,
        typer.Option(
            "--video", help='Write an mp4 video of the same rollout instead (pip install "brl_mujoco[video]").'
        ),
    ] = False,
) -> None:
    """Write a Rerun recording of a training episode (replayed from the saved batch) or of the best policy.

    Prints the recording's path; open it with `rerun PATH` (a `--video` with any video player).
    """
    from brl_mujoco.data import BatchFileError, load_batch
    from brl_mujoco.gallery import RenderError
    from brl_mujoco.replay import (
        VIDEO_SUFFIX,
        VideoUnavailableError,
        episode_recording_path,
        record_policy,
        record_training_episode,
    )
    from brl_mujoco.rundir import RunDirError

    if (episode is None) == (not best):
        _fail("give exactly one of --episode K (a training episode) or --best (the best policy)")
    suffix = VIDEO_SUFFIX if video else ".rrd"
    if out is not None and out.suffix != suffix:
        _fail(f"--out {out}: a {'video' if video else 'recording'} file must end in {suffix}"
              + ("" if video else f" (an {VIDEO_SUFFIX} video: add --video)"))  # fmt: skip
    run = _open_run(run_dir)
    config = run.read_config()
    try:
        if best:
            default = run.best_recording if start == 0 else run.recordings_dir / f"best-policy-start{start}.rrd"
            path = out or default.with_suffix(suffix)
            exp = _best_policy_experiment(run)
            try:
                record_policy(config, exp.fqi, path, start=start)
            finally:
                exp.close()
        else:
            try:
                batch, _ = load_batch(run.batch_path, expect_task_id=config.task)
            except (FileNotFoundError, BatchFileError) as e:
                _fail(f"{run.path}: no usable batch.npz ({e})")
            path = out or episode_recording_path(run, episode).with_suffix(suffix)
            result = record_training_episode(config, batch, episode, path)
            if not result["matches"]:
                typer.echo(f"warning: the replay of episode {episode} differs from the saved episode", err=True)
    except (RunDirError, VideoUnavailableError, RenderError) as e:
        _fail(str(e))
    except OSError as e:  # a full disk, a read-only folder: the file it would have replaced is kept
        _fail(_os_error_text(e))
    typer.echo(str(path))


@app.command()
def gallery(
    out: Annotated[Path, typer.Option("--out", "-o", file_okay=False, help="The folder to write to.")] = Path(
        "docs/images"
    ),
    tasks: Annotated[
        list[str] | None,
        typer.Option(
            "--task",
            "-t",
            metavar="TASK",
            show_default=False,
            help="Write only this task's GIF, and not tasks.png (a name or id; repeatable). (default: every picture)",
        ),
    ] = None,
) -> None:
    """Render the README's pictures: tasks.png (a still of every task) and an animated GIF of each task family.

    Writes OUT/tasks.png and a GIF per task (OUT/MountainCar.gif, ...): a few seconds of the task
    under a simple controller (the robot tasks' hand-coded ones); prints the files written. The same command writes the
    same files again on the same machine. Needs a GL backend (MUJOCO_GL=egl or osmesa headless).
    """
    from brl_mujoco.gallery import RenderError, render_task_gallery, render_task_gifs

    chosen = None if tasks is None else [_resolve_task(t) for t in tasks]  # bad names fail before anything is written
    try:
        with _file_errors():
            written = [] if chosen is not None else [render_task_gallery(out / "tasks.png")]
            written += render_task_gifs(out, chosen)
    except RenderError as e:
        _fail(str(e))
    for path in written:
        typer.echo(str(path))


_DATA_PATH_HELP = "Minari's datasets root. (default: MINARI_DATASETS_PATH, else ~/.minari/datasets)"


def _minari_path(dataset_id: str, data_path: Path | None) -> Path:
    """The folder of Minari dataset `dataset_id` under the root, or a one-line error stating the id rule."""
    from brl_mujoco.data.minari_io import minari_dataset_path

    try:
        return minari_dataset_path(dataset_id, data_path=data_path)
    except ValueError as e:
        _fail(str(e))


def _error_text(e: Exception) -> str:
    """An exception's message on one line, without the library function's ``name: `` prefix."""
    text = " ".join(str(e).split())
    for prefix in ("export_minari: ", "load_minari: ", "save_batch: "):
        text = text.removeprefix(prefix)
    return text


@app.command("export")
def export_command(
    run_dir: Annotated[Path, typer.Argument(metavar="RUN", help="A run directory written by `brl train`.")],
    dataset_id: Annotated[
        str,
        typer.Option(
            "--minari",
            metavar="NAME",
            show_default=False,
            help="The Minari dataset id to write, (namespace/)name-vN, e.g. brl/mountaincar-nfq-v0.",
        ),
    ],
    data_path: Annotated[
        Path | None, typer.Option("--data-path", file_okay=False, show_default=False, help=_DATA_PATH_HELP)
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing dataset of that id.")] = False,
) -> None:
    """Export the run's batch.npz as a Minari dataset; prints JSON (dataset, path, episodes, steps).

    The dataset's env spec is the task's, so `minari.load_dataset(NAME).recover_environment()`
    builds the brl_mujoco environment; `brl import NAME` gives the batch file back.
    """
    from brl_mujoco.data import BatchFileError, load_batch
    from brl_mujoco.data.minari_io import export_minari

    path = _minari_path(dataset_id, data_path)
    run = _open_run(run_dir)
    config = run.read_config()
    try:
        batch, header = load_batch(run.batch_path, expect_task_id=config.task, require_header_checksum=True)
    except FileNotFoundError:
        _fail(f"{run.path} has no batch.npz yet (a run writes it after its first episode)")
    except BatchFileError as e:
        _fail(f"{run.path}: no usable batch.npz ({e})")
    if path.exists() and not force:
        _fail(f"Minari dataset {dataset_id!r} already exists at {path}; choose another name or version, "
              "or add --force to replace it")  # fmt: skip
    try:
        with _file_errors():
            dataset = export_minari(
                batch, dataset_id, config.task, data_path=data_path, seed=header["seed"], extra=header["extra"],
                overwrite=force, algorithm_name=config.learner.name,
                description=f"Episodes of `brl train` on {config.task} with learner {config.learner.name}, "
                            f"seed {config.seed}: costs as negative rewards.",
            )  # fmt: skip
    except (ImportError, TypeError, ValueError) as e:
        _fail(_error_text(e))
    summary = {"dataset": dataset_id, "path": str(path), "task": config.task,
               "episodes": dataset.total_episodes, "steps": dataset.total_steps}  # fmt: skip
    typer.echo(json.dumps(summary, indent=2))


@app.command("import")
def import_command(
    dataset_id: Annotated[
        str,
        typer.Argument(
            metavar="NAME", help="A Minari dataset id under the datasets root, e.g. brl/mountaincar-nfq-v0."
        ),
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", dir_okay=False, show_default=False, help="The batch file to write (.npz).")
    ],
    data_path: Annotated[
        Path | None, typer.Option("--data-path", file_okay=False, show_default=False, help=_DATA_PATH_HELP)
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing --out file.")] = False,
) -> None:
    """Import a Minari dataset of a brl_mujoco environment as a batch file; prints JSON (file, task, episodes, transitions).

    The file has the format of a run's batch.npz (`brl_mujoco.data.load_batch` reads it); a
    dataset `brl export` wrote comes back with the run's seed, episode ids and header.
    """
    import gymnasium as gym

    from brl_mujoco.data import save_batch
    from brl_mujoco.data.minari_io import load_minari
    from brl_mujoco.envs.registry import get_spec, list_tasks

    path = _minari_path(dataset_id, data_path)
    if out.suffix != ".npz":
        _fail(f"--out {out}: a batch file must end in .npz")
    if not out.parent.is_dir():
        _fail(f"--out {out}: its folder {out.parent} does not exist")
    if out.exists() and not force:
        _fail(f"--out {out} already exists; choose another file, or add --force to replace it")
    try:
        batch, header = load_minari(dataset_id, data_path=data_path,
                                    expect_task_ids=[t.env_id for t in list_tasks()])  # fmt: skip
    except FileNotFoundError:
        _fail(f"no Minari dataset {dataset_id!r} at {path} (the datasets root is --data-path, else "
              "MINARI_DATASETS_PATH, else ~/.minari/datasets)")  # fmt: skip
    except (ImportError, TypeError, ValueError) as e:
        _fail(_error_text(e))
    except (OSError, KeyError) as e:  # an unreadable HDF5 file or metadata
        _fail(f"{path}: not a readable Minari dataset ({type(e).__name__}: {_error_text(e)})")
    task = header["task_id"]
    env = gym.make(task)
    try:
        with _file_errors():
            save_batch(batch, out, task_id=task, task_version=get_spec(task).version,
                       observation_space=env.observation_space, action_space=env.action_space,
                       seed=header["seed"], extra=header["extra"])  # fmt: skip
    except (TypeError, ValueError) as e:
        _fail(f"Minari dataset {dataset_id!r} cannot be saved as a batch of {task}: {_error_text(e)}")
    finally:
        env.close()
    summary = {"file": str(out), "dataset": dataset_id, "task": task,
               "episodes": batch.n_episodes, "transitions": len(batch)}  # fmt: skip
    typer.echo(json.dumps(summary, indent=2))


_DATASET_ACTIONS = ("build", "list", "verify")


@app.command("datasets")
def datasets_command(
    action: Annotated[str, typer.Argument(metavar="ACTION", help="build, list or verify.")],
    tasks: Annotated[
        list[str] | None,
        typer.Option("--tasks", "-t", metavar="TASK", show_default=False,
                     help="build: a task name (it and its twin) or id; repeatable. (default: every task)"),
    ] = None,
    data_path: Annotated[
        Path | None,
        typer.Option("--out", "--data-path", file_okay=False, show_default=False, help=_DATA_PATH_HELP),
    ] = None,
    episodes: Annotated[
        int | None,
        typer.Option("--episodes", min=1, show_default=False,
                     help="build: N episodes for every kind (a small, non-standard build)."),
    ] = None,
    quick: Annotated[
        bool, typer.Option("--quick", help="build: coarse expert grids, no planner (a smoke test).")
    ] = False,
) -> None:
    """Build, list or verify the standard offline datasets (Minari; docs/datasets.md).

    build writes random, medium, expert and replay datasets per task id and a manifest
    (brl-datasets.json: sizes, SHA-256 per file, command, commit); list prints the manifest's
    datasets; verify checks every file against it and loads each dataset with Minari, exit 1
    naming each bad file.
    """
    from brl_mujoco import datasets
    from brl_mujoco.data.minari_io import _datasets_root

    if action not in _DATASET_ACTIONS:
        _fail(f"unknown action {action!r}; allowed: {', '.join(_DATASET_ACTIONS)}")
    if action != "build" and (tasks or episodes is not None or quick):
        _fail(f"--tasks, --episodes and --quick are options of `brl datasets build`, not of {action}")
    root = _datasets_root(data_path)
    try:
        if action == "build":
            ids = datasets.task_ids(tasks)  # bad names fail before anything is built

            def log(text: str) -> None:
                typer.echo(text, err=True)

            with _file_errors():
                manifest = datasets.build_datasets(root, ids, episodes=episodes, quick=quick, log=log)
            built = [ds for ds, e in manifest["datasets"].items() if e["task"] in ids]
            typer.echo(json.dumps({"root": str(root), "manifest": str(root / datasets.MANIFEST), "datasets": built,
                                   "build_seconds": manifest["build_seconds"]}, indent=2))  # fmt: skip
        elif action == "list":
            if not (root / datasets.MANIFEST).is_file():
                _fail(f"no datasets manifest at {root / datasets.MANIFEST}; run `brl datasets build` first")
            typer.echo(json.dumps(datasets.list_datasets(root), indent=2))
        else:
            problems = datasets.verify_datasets(root)
            n = len(datasets.read_manifest(root)["datasets"])
            for problem in problems:
                typer.echo(f"brl datasets verify: {problem}", err=True)
            typer.echo(json.dumps({"root": str(root), "datasets": n, "problems": len(problems)}, indent=2))
            if problems:
                raise typer.Exit(1)
    except (ImportError, ValueError) as e:  # DatasetError is a ValueError; ImportError: Minari missing
        _fail(_error_text(e))


def _benchmarks_dir() -> Path:
    import brl_mujoco

    for folder in (Path(brl_mujoco.__file__).resolve().parent.parent / "benchmarks", Path.cwd() / "benchmarks"):
        if folder.is_dir():
            return folder
    _fail("no benchmarks/ folder found (it ships in a checkout and the sdist); pass --dir")


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def bench(
    ctx: typer.Context,
    name: Annotated[
        str | None,
        typer.Argument(help="Benchmark to run (a file stem in benchmarks/). (default: all)", show_default=False),
    ] = None,
    directory: Annotated[
        Path | None,
        typer.Option(
            "--dir", file_okay=False, show_default=False, help="The benchmarks folder. (default: the checkout's)"
        ),
    ] = None,
) -> None:
    """Run benchmarks/*.py and print their JSON; arguments after NAME go to the script (e.g. -- --quick)."""
    folder = directory or _benchmarks_dir()
    scripts = {p.stem: p for p in sorted(folder.glob("*.py")) if not p.name.startswith("_")}
    if name is not None and name not in scripts:
        _fail(f"unknown benchmark {name!r}; allowed: {', '.join(scripts) or '(none found in ' + str(folder) + ')'}")
    chosen = [name] if name else list(scripts)
    results: dict[str, Any] = {}
    status = 0
    for stem in chosen:
        done = subprocess.run(
            [sys.executable, str(scripts[stem]), *ctx.args], capture_output=True, text=True, check=False
        )
        if done.returncode != 0:
            status = 1
            typer.echo(f"brl bench: {stem} failed (exit {done.returncode}):\n{done.stderr.strip()[-2000:]}", err=True)
        try:
            results[stem] = json.loads(done.stdout)
        except ValueError:
            results[stem] = {"stdout": done.stdout, "returncode": done.returncode}
    typer.echo(json.dumps(results[chosen[0]] if name else results, indent=2))
    if status:
        raise typer.Exit(status)


def _print_estimate(quick: bool, sweep_file: Path | None, workers: int | None, timings: Path | None,
                    out: Path) -> None:  # fmt: skip
    """`brl reproduce --estimate`: the sweep's projection (brl_mujoco.sweep_estimate) as JSON, counting the
    cells already finished in `out` (when it exists) at their own CPU time."""
    from brl_mujoco.sweep import sweeps_dir
    from brl_mujoco.sweep_estimate import estimate_sweep

    path = sweep_file if sweep_file is not None else sweeps_dir() / ("quick.toml" if quick else "full.toml")
    try:
        projection = estimate_sweep(path, timings, workers=workers, folder=out if out.is_dir() else None)
    except ValueError as e:  # a bad sweep file (SweepFileError), missing or malformed timings
        _fail(str(e))
    typer.echo(json.dumps(projection.to_dict(), indent=2))


@app.command()
def reproduce(
    quick: Annotated[
        bool, typer.Option("--quick", help="The quick sweep (a laptop: 2 cores, well under 15 minutes).")
    ] = False,
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            "-o",
            file_okay=False,
            help="The sweep folder; an existing one is resumed (finished runs are kept).",
        ),
    ] = Path("runs/reproduce"),
    workers: Annotated[
        int | None,
        typer.Option("--workers", "-j", min=1, metavar="N", show_default=False, help="Parallel runs. (default: all cores)"),
    ] = None,
    ray_address: Annotated[
        str | None,
        typer.Option(
            "--ray-address",
            show_default=False,
            help="Run on Ray: 'local', 'auto' or a cluster address. (default: local processes)",
        ),
    ] = None,
    sweep_file: Annotated[
        Path | None,
        typer.Option(
            "--sweep-file",
            dir_okay=False,
            exists=True,
            show_default=False,
            help="Another sweep file instead of the shipped one.",
        ),
    ] = None,
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Draw the learning curves.")] = True,
    progress: Annotated[
        bool | None,
        typer.Option(
            "--progress/--no-progress", show_default=False, help="Progress bar. (default: when stderr is a terminal)"
        ),
    ] = None,
    results: Annotated[
        Path | None,
        typer.Option(
            "--results",
            dir_okay=False,
            show_default=False,
            help="The results file to write, then `brl docs`. (default: reproduce-SWEEP.json in benchmarks/results/)",
        ),
    ] = None,
    estimate: Annotated[
        bool,
        typer.Option(
            "--estimate", help="Print the sweep's projected core-hours and wall hours (at --workers), counting the runs "
            "already finished in --out, and run nothing."
        ),
    ] = False,
    timings: Annotated[
        Path | None,
        typer.Option(
            "--timings",
            dir_okay=False,
            show_default=False,
            help="The per-episode timings --estimate reads. (default: speed.json in benchmarks/results/)",
        ),
    ] = None,
    shard: Annotated[
        str | None,
        typer.Option(
            "--shard",
            metavar="K/N",
            show_default=False,
            help="Run only the runs whose index in the sweep is K mod N (K in 0..N-1): one of N machines' share; "
            "the others are missing from this folder's table until merged with --merge. (default: every run)",
        ),
    ] = None,
    merge: Annotated[
        list[Path] | None,
        typer.Option(
            "--merge",
            metavar="DIR",
            file_okay=False,
            show_default=False,
            help="A sweep folder of the same sweep file (another machine's --shard) whose finished runs and "
            "invocations are copied into --out first; repeatable. A different sweep.toml, or a run finished in "
            "--out with other figures, is an error. Then the rest runs and the whole is one table.",
        ),
    ] = None,
) -> None:
    """Run the results sweep (brl_mujoco.sweep.reproduce): its table, plots, results.md and results file."""
    if estimate:
        if shard is not None or merge:
            _fail("--estimate projects the whole sweep: --shard and --merge are not read by it")
        _print_estimate(quick, sweep_file, workers, timings, out)
        return
    if timings is not None:
        _fail("--timings is read by --estimate only")
    from tqdm import tqdm

    from brl_mujoco import sweep

    try:
        shard_k_n = sweep.parse_shard(shard) if shard is not None else None
    except ValueError as e:
        _fail(str(e))
    quiet = _progress_disabled(progress)
    with tqdm(desc="sweep", unit="run", disable=quiet, dynamic_ncols=True) as bar:

        def on_progress(done: int, total: int, result: dict[str, Any]) -> None:
            bar.total = total
            bar.n = done
            bar.refresh()
            if quiet:  # off a terminal, a line per finished run on stderr, so that a log shows the sweep moving
                wall = result.get("wall_seconds")
                typer.echo(f"sweep {done}/{total}: {result.get('cell')} {result.get('status')}"
                           + (f" in {wall:.0f} s" if isinstance(wall, int | float) else ""), err=True)  # fmt: skip

        try:
            report = sweep.reproduce(quick, out, ray_address=ray_address, workers=workers, sweep_file=sweep_file,
                                     plots=plots, progress=on_progress, results=results, shard=shard_k_n,
                                     merge=merge or ())  # fmt: skip
        except ValueError as e:  # a bad sweep file (SweepFileError), folders that do not merge (SweepMergeError)
            _fail(str(e))
    fields = ("out", "ran", "skipped", "failed", "missing", "table_csv", "table_md", "results_md", "results_file",
              "wall_seconds")
    summary = {k: getattr(report, k) for k in fields}
    typer.echo(json.dumps(summary, indent=2, default=str))
    if summary.get("failed"):
        raise typer.Exit(1)


@app.command()
def docs(
    check: Annotated[
        bool, typer.Option("--check", help="Write nothing; exit 1 if a generated block is out of date.")
    ] = False,
) -> None:
    """Regenerate the README's tables, docs/results.md and .html and the curve plots from tasks/, learners/ and benchmarks/results/."""
    from brl_mujoco.report import generate

    try:
        changed = generate(check=check)
    except ValueError as e:  # a README without its markers, a malformed results file
        _fail(str(e))
    for path in changed:
        typer.echo(f"{'out of date' if check else 'updated'}: {path}")
    if check and changed:
        raise typer.Exit(1)


def main(argv: list[str] | None = None) -> None:
    """The ``brl`` console script: usage errors and bad input become one line and exit status 2."""
    argv = sys.argv[1:] if argv is None else argv
    commands = {c.name or c.callback.__name__ for c in app.registered_commands if c.callback is not None}
    sub = next((a for a in argv if not a.startswith("-")), None)
    prog = f"brl {sub}" if sub in commands else "brl"
    try:
        code = app(args=argv, prog_name="brl", standalone_mode=False)
    except UserError as e:
        typer.echo(f"{prog}: error: {e}", err=True)
        sys.exit(2)
    except KeyboardInterrupt:  # outside the training loop's own handling (e.g. while loading)
        typer.echo(f"{prog}: interrupted", err=True)
        sys.exit(130)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except typer.Abort:
        sys.exit(130)
    except typer.TyperException as e:  # typer's (vendored click) usage errors: bad options and values
        if type(e).__name__ == "NoArgsIsHelpError":  # plain `brl`: the help is the answer
            typer.echo(e.format_message())
            sys.exit(0)
        ctx = getattr(e, "ctx", None)
        prog = getattr(ctx, "command_path", None) or prog
        message = " ".join(e.format_message().split())
        typer.echo(f"{prog}: error: {message} (see `{prog} --help`)", err=True)
        sys.exit(getattr(e, "exit_code", 2))
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
