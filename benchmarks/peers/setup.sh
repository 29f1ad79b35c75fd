#!/usr/bin/env bash
# Create the peers' benchmark virtualenv (default /tmp/peers-venv): MushroomRL 1.10 and d3rlpy 2.8
# with torch 2.13.0, apart from brl_mujoco's own env (d3rlpy pins gymnasium 1.0.0; MushroomRL pins
# numpy 1.24 and torch 2.5.1). See README.md beside this file for why each step is as it is.
#
#   bash benchmarks/peers/setup.sh [VENV]      # then: benchmarks/learners.py --peers-python VENV/bin/python
set -euo pipefail

VENV="${1:-/tmp/peers-venv}"
PYTHON="${PYTHON:-python3.11}"

"$PYTHON" -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip install --quiet)
"${PIP[@]}" --upgrade pip setuptools wheel

# torch first, exactly 2.13.0. A CPU build is what we want (the peers train on a CPU here); where a
# local CPU wheel is on pip's find-links it wins (2.13.0+cpu sorts above 2.13.0), otherwise PyPI's
# default Linux wheel comes, which is the CUDA build (multi-GB, but it runs on a CPU too).
"${PIP[@]}" "torch==2.13.0"

# MushroomRL 1.10.2 pins torch==2.5.1 and exact numpy/scipy/sklearn releases in its metadata. Its
# FQI and Core need none of torch 2.5's specifics, so install it without its dependencies and add
# the runtime ones at its pinned versions (torch stays 2.13.0). opencv headless: the viewer imports cv2.
"${PIP[@]}" "numpy==1.24.4" "scipy==1.15.2" "scikit-learn==1.6.1" "joblib==1.4.2" "tqdm==4.67.1" \
    "matplotlib==3.10.1" "pygame==2.6.1" "opencv-python-headless>=4.7,<4.12"
"${PIP[@]}" --no-deps "mushroom-rl==1.10.2"

# d3rlpy 2.8.1: torch>=2.5.0 accepts 2.13.0; it brings gymnasium==1.0.0 and gym>=0.26 (here only).
"${PIP[@]}" "d3rlpy==2.8.1" "torch==2.13.0" "numpy==1.24.4" "scikit-learn==1.6.1"

"$VENV/bin/python" - <<'EOF'
import importlib.metadata as md

import d3rlpy  # noqa: F401
import mushroom_rl.algorithms.value  # noqa: F401
import torch

for name in ("torch", "numpy", "scikit-learn", "mushroom-rl", "d3rlpy", "gymnasium"):
    print(f"{name}=={md.version(name)}")
print("torch cuda build:", torch.version.cuda)
EOF
