"""assets/, tasks/ and learners/ ship inside the wheel and resolve from an installed package."""

from __future__ import annotations

import os
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(300)
def test_wheel_installs_and_makes_an_environment(tmp_path):
    wheel_dir = tmp_path / "wheel"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheel_dir), str(ROOT)],
        check=True, capture_output=True,
    )  # fmt: skip
    (wheel,) = wheel_dir.glob("brl_mujoco-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    # The fresh venv sees this environment's dependencies (not its editable brl_mujoco: a
    # .pth line adds a folder, but .pth files inside that folder are not processed).
    venv_site = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip()  # fmt: skip
    deps = {sysconfig.get_paths()["purelib"], *site.getsitepackages()}
    Path(venv_site, "deps.pth").write_text("\n".join(sorted(deps)) + "\n")
    subprocess.run([python, "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True, capture_output=True)
    code = (
        "import brl_mujoco, gymnasium as gym; from brl_mujoco import paths;"
        "print(brl_mujoco.__file__); print(paths.assets_dir());"
        "e = gym.make('brl/MountainCar-v0'); print(e.reset(seed=0)[0].shape);"
        "from brl_mujoco.config import load_learner; print(paths.learners_dir(), load_learner('nfq-qbatch').name)"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([python, "-c", code], check=True, capture_output=True, text=True, cwd=tmp_path, env=env)
    module, assets, shape, learners = out.stdout.strip().splitlines()
    assert module.startswith(str(venv)) and "_data" in assets and shape == "(2,)", out.stdout
    assert "_data" in learners and learners.endswith(" nfq-qbatch"), out.stdout
