"""The episode-structured batch F: the `Batch` container, collection from Gymnasium, files.

`data/` imports nothing else of brl_mujoco: learners see only arrays and episodes, so a
batch from a file and a fresh one are the same thing to them.
"""

from brl_mujoco.data.batch import FIELDS, Batch
from brl_mujoco.data.collect import Policy, collect_episodes, policy_rng
from brl_mujoco.data.io import BatchFileError, load_batch, read_header, save_batch, space_from_json, space_to_json

__all__ = ["FIELDS", "Batch", "BatchFileError", "Policy", "collect_episodes", "load_batch", "policy_rng",
           "read_header", "save_batch", "space_from_json", "space_to_json"]  # fmt: skip
