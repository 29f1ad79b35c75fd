"""Where the shipped data lives: MJCF models (`assets/`), task specs (`tasks/`) and learners (`learners/`).

In a checkout (or an editable install) they are the top-level folders of the repository; in
an installed wheel they are force-included under `brl_mujoco/_data/`. This module is the one
place that knows both layouts.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def _data_root() -> Path:
    installed = _PACKAGE_DIR / "_data"
    if (installed / "assets").is_dir():
        return installed
    checkout = _PACKAGE_DIR.parent
    if (checkout / "assets").is_dir():
        return checkout
    raise FileNotFoundError(
        f"brl_mujoco data folders not found: looked for assets/ in {installed} (installed wheel) "
        f"and {checkout} (checkout)"
    )


def assets_dir() -> Path:
    """The folder holding the MJCF models."""
    return _data_root() / "assets"


def tasks_dir() -> Path:
    """The folder holding the task specs (`*.toml`) and their data files."""
    return _data_root() / "tasks"


def learners_dir() -> Path:
    """The folder holding the learner files (`*.toml`, `brl_mujoco.config`)."""
    return _data_root() / "learners"


def asset_path(name: str) -> Path:
    """Path of the MJCF file `name` (e.g. ``"pendulum.xml"``) in `assets_dir()`."""
    path = assets_dir() / name
    if not path.is_file():
        available = sorted(p.name for p in assets_dir().glob("*.xml"))
        raise FileNotFoundError(f"no MJCF model {name!r} in {assets_dir()}; available: {available}")
    return path
