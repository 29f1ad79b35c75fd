"""`brl train`'s progress: one plain line per episode off a terminal, bars (the evaluation's too) on one,
nothing with --no-progress, the same numbers in all three; the evaluation's progress callback; help at 80 columns.

The three runs are real `brl train` subprocesses of one tiny config, started at once: stderr a pipe
(a log), stderr a pseudo-terminal, and --no-progress.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import pty
import re
import struct
import subprocess
import sys
import termios
import threading
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from brl_mujoco.cli import _episode_line, app
from brl_mujoco.config import DEFAULT_LEARNER
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.evaluate import Evaluator
from brl_mujoco.experiment import EpisodeMetrics
from brl_mujoco.metrics_file import read_metrics_csv

BRL = [sys.executable, "-m", "brl_mujoco.cli"]
TASK = "brl/PendulumSwingup-v0"
# Episode 1 is not evaluated (--eval-every 2), episode 2 is.
TINY = [TASK, "--learner", "nfq", "--episodes", "2", "--eval-every", "2", "--seed", "0",
        "--set", "learner.regressor.n_epochs=20"]  # fmt: skip
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
LINE = re.compile(
    r"episode (?P<episode>\d+)/(?P<episodes>\d+)  transitions (?P<transitions>\d+)  test cost (?P<test>\S+)  "
    r"success (?P<success>\S+)  best (?P<best>\S+)  (?P<seconds>\d+\.\d) s"
)
ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def _on_a_terminal(args: list[str]) -> tuple[subprocess.Popen[str], threading.Thread, list[bytes]]:
    """`brl` with stderr on a pseudo-terminal of 120 columns (stdout a pipe); the thread collects the terminal."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 120, 0, 0))
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=slave, text=True, env=ENV)
    os.close(slave)
    screen: list[bytes] = []

    def drain() -> None:
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the process closed the terminal
                break
            if not data:
                break
            screen.append(data)
        os.close(master)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    return proc, reader, screen


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("progress")
    paths = {name: root / name for name in ("log", "terminal", "quiet")}
    log = subprocess.Popen([*BRL, "train", *TINY, "--out", str(paths["log"])], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env=ENV)  # fmt: skip
    quiet = subprocess.Popen([*BRL, "train", *TINY, "--out", str(paths["quiet"]), "--no-progress"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)  # fmt: skip
    terminal, reader, screen = _on_a_terminal([*BRL, "train", *TINY, "--out", str(paths["terminal"])])
    out = {"log": (*log.communicate(timeout=300), log.returncode),
           "quiet": (*quiet.communicate(timeout=300), quiet.returncode)}  # fmt: skip
    stdout, _ = terminal.communicate(timeout=300)
    reader.join(timeout=60)
    out["terminal"] = (stdout, b"".join(screen).decode("utf-8", "replace"), terminal.returncode)
    for name, (_, stderr, rc) in out.items():
        assert rc == 0, (name, stderr)
    return {"paths": paths, "out": out}


def learning_columns(run: Path) -> list[dict[str, float | None]]:
    """metrics.csv without the wall-clock column, NaN (not evaluated) as None so that rows compare equal."""
    return [{k: None if math.isnan(v) else v for k, v in row.items() if k != "wall_seconds"}
            for row in read_metrics_csv(run / "metrics.csv")]  # fmt: skip


def test_off_a_terminal_one_plain_line_per_episode_says_what_metrics_csv_says(runs):
    stdout, stderr, _ = runs["out"]["log"]
    assert json.loads(stdout)["episodes"] == 2  # stdout: the summary JSON alone
    assert "\r" not in stderr and not ANSI.search(stderr)  # no bar redraws in a log
    lines = stderr.splitlines()
    rows = read_metrics_csv(runs["paths"]["log"] / "metrics.csv")
    assert len(lines) == len(rows) == 2, stderr
    best = math.inf
    for line, row in zip(lines, rows):
        match = LINE.fullmatch(line)
        assert match, line
        assert int(match["episode"]) == row["episode"] and int(match["episodes"]) == 2
        assert int(match["transitions"]) == row["transitions"]
        if math.isnan(row["mean_test_cost"]):
            assert match["test"] == match["success"] == "-", line
        else:
            best = min(best, row["mean_test_cost"])
            assert float(match["test"]) == pytest.approx(row["mean_test_cost"], rel=5e-4), line
            assert float(match["success"].rstrip("%")) == pytest.approx(100 * row["success_rate"], abs=0.5), line
        assert match["best"] == "-" if math.isinf(best) else float(match["best"]) == pytest.approx(best, rel=5e-4)
        assert float(match["seconds"]) > 0


def test_on_a_terminal_the_bars_include_the_evaluation(runs):
    stdout, screen, _ = runs["out"]["terminal"]
    assert json.loads(stdout)["episodes"] == 2
    text = ANSI.sub("", screen)
    assert "fitted-Q" in text and re.search(r"evaluation:.*\d+/\d+ \[.*step", text), text[-2000:]
    assert re.search(r"ended=\d+/\d+", text), text[-2000:]
    assert re.search(rf"{re.escape(TASK)}: 100%.*2/2", text), text[-2000:]
    assert not LINE.search(text)  # bars instead of the log's lines


def test_no_progress_prints_nothing_and_no_mode_changes_the_numbers(runs):
    stdout, stderr, _ = runs["out"]["quiet"]
    assert stderr == "" and json.loads(stdout)["episodes"] == 2
    paths = runs["paths"]
    assert learning_columns(paths["log"]) == learning_columns(paths["terminal"]) == learning_columns(paths["quiet"])


def test_the_line_of_an_episode_not_evaluated_has_dashes():
    m = EpisodeMetrics(episode=4, transitions=812, interaction_seconds=40.6, episode_cost=200.0, fqi_loss=0.1,
                       mean_test_cost=math.nan, success_rate=math.nan, failure_rate=math.nan, wall_seconds=9.0)  # fmt: skip
    line = _episode_line(m, 10, math.nan, 3.25)
    match = LINE.fullmatch(line)
    assert match and match["test"] == match["success"] == match["best"] == "-" and match["seconds"] == "3.2", line


def test_the_evaluation_reports_each_step_without_changing_the_result():
    spec = get_spec("brl/MountainCar-v0")
    evaluator = Evaluator(spec.env_id(False), start_states=spec.evaluation.start_states[:16])

    def policy(obs: np.ndarray) -> np.ndarray:  # a fixed bang-bang policy on the sign of the second feature
        return np.where(obs[:, 1] >= 0, spec.n_actions - 1, 0)

    try:
        plain = evaluator(policy)
        seen: list[tuple[int, int]] = []
        watched = evaluator(policy, on_step=lambda steps, ended: seen.append((steps, ended)))
    finally:
        evaluator.close()
    for field in ("test_cost", "success", "failure", "steps"):
        np.testing.assert_array_equal(getattr(plain, field), getattr(watched, field))
    steps, ended = [s for s, _ in seen], [e for _, e in seen]
    assert steps == list(range(1, plain.steps.max() + 1)) and steps[-1] <= evaluator.horizon
    assert ended == [int((plain.steps <= s).sum()) for s in steps] and ended[-1] == 16


def _commands() -> list[str]:
    return [c.name or c.callback.__name__ for c in app.registered_commands if c.callback is not None]


@pytest.mark.parametrize("command", ["", *_commands()])
def test_help_fits_80_columns_and_cuts_nothing(command):
    args = [command, "--help"] if command else ["--help"]
    result = CliRunner().invoke(app, args, env={"COLUMNS": "80", "TERMINAL_WIDTH": None}, prog_name="brl")
    assert result.exit_code == 0, result.output
    text = ANSI.sub("", result.output)
    too_wide = [line for line in text.splitlines() if len(line) > 80]
    assert not too_wide and "…" not in text, text
    if command == "train":  # the learners are `brl list`'s; the default is named whole
        assert "brl list" in text and DEFAULT_LEARNER in text
