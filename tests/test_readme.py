"""What the README and the docs say about commands, options, links and file names holds.

The command table's commands and options are checked against the real CLI; every relative link
resolves inside the repository; the run-directory listing of docs/file-formats.md and the files
the README's quick start names are checked against a real tiny `brl train` run.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import click
import pytest
import typer

from brl_mujoco.cli import app

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").rglob("*.md"))
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def _commands() -> dict[str, click.Command]:
    group = typer.main.get_command(app)
    return dict(group.commands)  # type: ignore[attr-defined]


def _command_table() -> list[str]:
    """The first column of the README's `## Command line` table, one string per row."""
    section = README.read_text().split("## Command line", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| `brl")]
    return [row.split("|")[1] for row in rows]


def test_the_command_table_names_real_commands_and_options() -> None:
    commands = _commands()
    rows = _command_table()
    assert rows, "README.md: no command table under '## Command line'"
    seen = set()
    for row in rows:
        for usage in re.findall(r"`([^`]*)`", row):
            words = usage.split()
            if words[0] == "brl":
                name = words[1]
                assert name in commands, f"README.md: `{usage}` names no command (have {sorted(commands)})"
                seen.add(name)
            # a `--flag` cell continues the row's command (`/ --best [--start I]`)
            options = {opt for p in commands[name].params for opt in (*p.opts, *p.secondary_opts)}
            for flag in re.findall(r"(?<![\w-])(--?[a-z][\w-]*)", usage):
                assert flag in options, f"README.md: `{usage}`: brl {name} has no option {flag}"
    assert seen == set(commands), f"README.md's command table misses {sorted(set(commands) - seen)}"


@pytest.mark.parametrize("page", [README, *DOCS], ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve_inside_the_repository(page: Path) -> None:
    for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
        if re.match(r"[a-z]+://|#|mailto:", target):
            continue
        path = (page.parent / target.split("#", 1)[0]).resolve()
        assert path.is_relative_to(ROOT), f"{page.name}: link {target} leaves the repository"
        assert path.exists(), f"{page.name}: link {target} names nothing"


def _run_listing() -> list[tuple[str, str]]:
    """(relative path pattern, description) of every entry of file-formats.md's RUN/ tree."""
    text = (ROOT / "docs" / "file-formats.md").read_text()
    block = text.split("```\nRUN/\n", 1)[1].split("```", 1)[0]
    entries, parents = [], []
    for line in block.splitlines():
        indent = (len(line) - len(line.lstrip())) // 2
        name, _, description = line.strip().partition(" ")
        del parents[indent - 1 :]
        if name.endswith("/"):
            parents.append(name)
            continue
        entries.append(("".join(parents) + name, description.strip()))
    return entries


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("readme") / "run"
    train = [sys.executable, "-m", "brl_mujoco.cli", "train", "brl/PendulumSwingup-v0", "--learner", "nfq",
             "--episodes", "2", "--seed", "0", "--record-every", "2", "--set", "learner.regressor.n_epochs=20",
             "--out", str(run)]  # fmt: skip
    replay = [sys.executable, "-m", "brl_mujoco.cli", "replay", str(run), "--best", "--start", "1"]
    for command in (train, replay):
        done = subprocess.run(command, capture_output=True, text=True, timeout=300, env=ENV, check=False)
        assert done.returncode == 0, done.stderr
    return run


def test_the_run_directory_listing_matches_a_real_run(tiny_run: Path) -> None:
    files = {p.relative_to(tiny_run).as_posix() for p in tiny_run.rglob("*") if p.is_file()}
    padding = {"<E>": r"\d{6}", "<K>": r"\d{4}", "<I>": r"[1-9]\d*"}
    entries = _run_listing()
    assert len(entries) >= 10, "docs/file-formats.md: the RUN/ listing was not found whole"
    regexes = []
    for pattern, description in entries:
        regex = re.escape(pattern)
        for placeholder, digits in padding.items():
            regex = regex.replace(re.escape(placeholder), digits)
        regexes.append(regex)
        if "other learners" in description:  # a neural run writes the weights file instead
            continue
        assert any(re.fullmatch(regex, f) for f in files), f"file-formats.md lists {pattern}; the run has {files}"
    unlisted = sorted(f for f in files if not any(re.fullmatch(regex, f) for regex in regexes))
    assert not unlisted, f"a run writes {unlisted}, which docs/file-formats.md's RUN/ listing does not name"


def test_the_quick_start_names_files_a_run_writes(tiny_run: Path) -> None:
    named = set(re.findall(r"runs/quickstart/([\w./-]+\.\w+)", README.read_text()))
    assert named, "README.md names no file of runs/quickstart/"
    for relative in named:
        assert (tiny_run / relative).is_file(), f"README.md names runs/quickstart/{relative}; a run has no such file"


def test_the_python_api_example_runs(tmp_path: Path) -> None:
    block = README.read_text().split("## Python API", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    assert block.count("episodes=10") == 1, "README.md's Python example no longer trains 10 episodes"
    script = block.replace("episodes=10", "episodes=1") + "\nassert len(metrics) == 1 and env.spec.max_episode_steps\n"
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env=ENV, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
