"""Shared fixtures: every registered id, and the shipped specs."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported anywhere

import brl_mujoco  # registers the ids


def all_ids() -> list[str]:
    return [t.env_id for t in brl_mujoco.list_tasks()]
