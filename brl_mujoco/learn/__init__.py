"""Learners: Fitted Q Iteration, update rules and Q-regressors. They see batches, never envs.

`NeuralQRegressor` (torch) and the GP regressors are imported on first use, so that
``import brl_mujoco.learn`` loads neither torch nor a GP user's unused code.
"""

from brl_mujoco.learn.fqi import FittedQIteration
from brl_mujoco.learn.update_rules import UPDATE_RULES, make_update_rule, n_step, q_batch, q_learning, watkins_q_lambda

__all__ = ["UPDATE_RULES", "FittedQIteration", "LocalGPRegressor", "NeuralQRegressor", "make_update_rule", "n_step",
           "q_batch", "q_learning", "watkins_q_lambda"]  # fmt: skip


def __getattr__(name: str):
    if name == "NeuralQRegressor":
        from brl_mujoco.learn.neural import NeuralQRegressor

        return NeuralQRegressor
    if name == "LocalGPRegressor":
        from brl_mujoco.learn.gp import LocalGPRegressor

        return LocalGPRegressor
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
