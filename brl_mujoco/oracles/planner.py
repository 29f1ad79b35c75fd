"""True-model planners for the tasks a grid cannot hold: cart-pole and the soccer robot.

`RolloutPlanner` is model-predictive control by the rollout algorithm: at every decision it
simulates, from each observed state, every sequence of ``depth`` actions (each held for
``block`` control steps) followed by a base policy for ``tail`` more steps, plus the base
policy alone, scores each by the evaluator's test costs along the way (``step_cost`` a step
outside X+, ``failure_cost`` on leaving the working set, nothing after a terminal set) and
plays the first action of the cheapest. It never does worse than its base policy in the model
(the base policy is a candidate, preferred on ties) and improves on it wherever a different
first move pays off within the lookahead.

Models, batched over all starts and candidates at once:

- `CartPoleModel`: the Sutton and Barto equations the MuJoCo cart-pole integrates, by RK4 in
  numpy (the state is the four features, so it is the true model).
- `SimulatorModel`: the task's own vector environment, reset to the observed features (the
  soccer domain completes what they leave out: the ball rolling, the levers resting, the
  command layer starting from the measured velocity).

Base policies: `LQRPolicy` (the cart-pole linearized at upright by finite differences of the
model, a discrete Riccati gain, the action nearest to -Kx), `SwingUpPolicy` (energy pumping
until near upright, then the LQR), and for the robot tasks their hand-coded controllers
(`brl_mujoco.baselines`).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import scipy.linalg

from brl_mujoco.envs.domains.base import wrap_angle
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.envs.spec import TaskSpec
from brl_mujoco.envs.task import FAILURE, GOAL, Outcome

__all__ = ["CartPoleModel", "LQRPolicy", "RolloutPlanner", "SimulatorModel", "SwingUpPolicy"]

Policy = Callable[[np.ndarray], np.ndarray]
GRAVITY, CART_MASS, POLE_MASS, HALF_LENGTH = 9.81, 1.0, 0.1, 0.5


def cartpole_derivative(x: np.ndarray, force: np.ndarray) -> np.ndarray:
    """d/dt (angle, angular velocity, position, velocity): Sutton and Barto, frictionless, angle 0 upright."""
    th, om, xd = x[..., 0], x[..., 1], x[..., 3]
    total = CART_MASS + POLE_MASS
    sin, cos = np.sin(th), np.cos(th)
    tmp = (force + POLE_MASS * HALF_LENGTH * om * om * sin) / total
    thacc = (GRAVITY * sin - cos * tmp) / (HALF_LENGTH * (4.0 / 3.0 - POLE_MASS * cos * cos / total))
    xacc = tmp - POLE_MASS * HALF_LENGTH * thacc * cos / total
    return np.stack([om, thacc, xd, xacc], axis=-1)


class CartPoleModel:
    """The cart-pole's equations of motion as a batched simulator of a cart-pole task.

    `reset(states)` then `step(actions) -> (states, entered)` (entered: 0 none, 1 goal, 2
    failure per row, as the environment's ``info["entered"]``). `substeps` RK4 steps per
    control period.
    """

    def __init__(self, spec: TaskSpec, substeps: int = 2):
        if spec.domain != "cartpole":
            raise ValueError(f"CartPoleModel is for cart-pole tasks, not {spec.name} (domain {spec.domain!r})")
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.spec, self.substeps = spec, substeps
        self.states = np.zeros((0, 4))

    def reset(self, states: np.ndarray) -> np.ndarray:
        self.states = np.array(states, dtype=float)
        return self.states

    def advance(self, states: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """`states` one control period on under `forces` (no sets checked)."""
        h = self.spec.control_period / self.substeps
        x = states
        for _ in range(self.substeps):
            k1 = cartpole_derivative(x, forces)
            k2 = cartpole_derivative(x + 0.5 * h * k1, forces)
            k3 = cartpole_derivative(x + 0.5 * h * k2, forces)
            k4 = cartpole_derivative(x + h * k3, forces)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        x[..., 0] = wrap_angle(x[..., 0])
        return x

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.states = self.advance(self.states, self.spec.actions[actions, 0])
        return self.states, np.asarray(Outcome.of(self.spec, self.states).entered)


class SimulatorModel:
    """A task's vector environment (MuJoCo itself) as the planner's batched simulator.

    The states are shared out among vector environments of `copies` copies each (a model of
    many replicas steps slower per copy than a few of fewer), made as needed and kept; each
    copy is reset to its feature state, and padding copies step with the others, ignored.
    """

    def __init__(self, task: str, copies: int = 100, n_threads: int | None = 1):
        if copies < 1:
            raise ValueError(f"copies must be >= 1, got {copies}")
        self.spec = get_spec(task)
        self.copies, self.n_threads = copies, n_threads
        self.envs: list = []
        self._rows = 0

    def reset(self, states: np.ndarray) -> np.ndarray:
        # Into the working set: float32 observations at its edge (an angle of pi) round past it.
        states = np.clip(np.asarray(states, dtype=float), self.spec.working.low, self.spec.working.high)
        self._rows = len(states)
        needed = -(-len(states) // self.copies)
        while len(self.envs) < needed:
            # The deterministic task: the planner plans with the noise-free model.
            self.envs.append(gym.make_vec(self.spec.env_id(), num_envs=self.copies,
                                          vectorization_mode="vector_entry_point", n_threads=self.n_threads))  # fmt: skip
        padded = np.concatenate([states, np.repeat(states[:1], needed * self.copies - len(states), axis=0)])
        obs = [env.reset(seed=0, options={"initial_state": part})[0]
               for env, part in zip(self.envs, np.split(padded, needed), strict=False)]  # fmt: skip
        return np.concatenate(obs)[: self._rows].astype(float)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        needed = -(-self._rows // self.copies)
        full = np.zeros(needed * self.copies, dtype=np.int64)
        full[: self._rows] = actions
        obs, entered = [], []
        for env, part in zip(self.envs, np.split(full, needed), strict=False):
            o, _, _, _, info = env.step(part)
            obs.append(o)
            entered.append(info["entered"])
        return np.concatenate(obs)[: self._rows].astype(float), np.concatenate(entered)[: self._rows]

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs = []


def _nearest_action(spec: TaskSpec, force: np.ndarray) -> np.ndarray:
    return np.argmin(np.abs(force[:, None] - spec.actions[None, :, 0]), axis=1)


class LQRPolicy:
    """The cart-pole's discrete-time LQR at upright, played as the nearest action to -K x.

    The model is linearized by central finite differences of `CartPoleModel` over one control
    period; `weights` are the state weights on (angle, angular velocity, position, velocity)
    and `control_weight` the force's.
    """

    def __init__(self, spec: TaskSpec, weights: tuple[float, ...] = (1.0, 1.0, 100.0, 10.0),
                 control_weight: float = 1.0, eps: float = 1e-5):  # fmt: skip
        model = CartPoleModel(spec)
        dx, upright = eps * np.eye(4), np.zeros((1, 4))
        a = (model.advance(dx, np.zeros(4)) - model.advance(-dx, np.zeros(4))).T / (2 * eps)
        b = (model.advance(upright, np.full(1, eps)) - model.advance(upright, np.full(1, -eps))).T / (2 * eps)
        q, r = np.diag(weights), np.array([[control_weight]])
        p = scipy.linalg.solve_discrete_are(a, b, q, r)
        self.gain = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)[0]
        self.spec = spec

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(obs, dtype=float))
        return _nearest_action(self.spec, -x @ self.gain)


class SwingUpPolicy:
    """Energy pumping towards the upright pole's energy, then the LQR within `catch` rad of upright.

    Pumping pushes the cart so that the cart's acceleration feeds the pole's energy (force
    against the sign of angular velocity times cos(angle)) while the energy is short of
    upright's, with a pull of the cart towards the centre weighted by `centring`.
    """

    def __init__(self, spec: TaskSpec, catch: float = 0.4, centring: float = 0.5, lqr: LQRPolicy | None = None):
        self.spec, self.catch, self.centring = spec, catch, centring
        self.lqr = lqr or LQRPolicy(spec)
        self.max_force = float(np.max(np.abs(spec.actions[:, 0])))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(obs, dtype=float))
        th, om, pos, vel = x.T
        inertia = 4.0 / 3.0 * POLE_MASS * HALF_LENGTH**2
        energy = 0.5 * inertia * om * om + POLE_MASS * GRAVITY * HALF_LENGTH * (np.cos(th) - 1.0)
        pump = np.where(energy < 0.0, -np.sign(om * np.cos(th)), 0.0) * self.max_force
        force = np.clip(pump - self.centring * self.max_force * (pos + 0.5 * vel), -self.max_force, self.max_force)
        near = np.abs(th) < self.catch
        force = np.where(near, -x @ self.lqr.gain, force)
        return _nearest_action(self.spec, force)


class RolloutPlanner:
    """MPC by the rollout algorithm over a base policy (see the module docstring).

    A policy for `brl_mujoco.evaluate.Evaluator`. Each decision simulates ``m x (1 +
    n_actions**depth)`` copies for ``depth x block + tail`` control steps in `model`.

    Args:
        spec: the task (its actions, sets and evaluation costs).
        model: a batched simulator (`CartPoleModel`, `SimulatorModel`).
        base: the base policy, observation rows -> action indices.
        depth: actions searched exhaustively at the start of each candidate.
        block: control steps each searched action is held.
        tail: control steps of the base policy after them.
        actions: the action indices the search draws from (default: all).
        hold: the base-policy candidate also holds its first action for the first block, as
            an evaluator with ``action_repeat = block`` plays it (otherwise it acts every step).
    """

    def __init__(self, spec: TaskSpec, model, base: Policy, *, depth: int = 2, block: int = 5, tail: int = 100,
                 actions: np.ndarray | None = None, hold: bool = False):  # fmt: skip
        if min(depth, block) < 1 or tail < 0:
            raise ValueError(f"depth and block must be >= 1 and tail >= 0, got {depth}, {block}, {tail}")
        self.spec, self.model, self.base = spec, model, base
        self.depth, self.block, self.tail, self.hold = depth, block, tail, hold
        pool = np.arange(spec.n_actions) if actions is None else np.asarray(actions, dtype=np.int64)
        # Row 0 is the base policy alone (-1), then every sequence of `depth` searched actions.
        self.sequences = np.array([[-1] * depth, *itertools.product(pool.tolist(), repeat=depth)], dtype=np.int64)

    def costs(self, obs: np.ndarray) -> np.ndarray:
        """Each candidate's simulated test cost from each observed state, (m, n_candidates)."""
        spec, ev = self.spec, self.spec.evaluation
        obs = np.atleast_2d(np.asarray(obs, dtype=float))
        m, c = len(obs), len(self.sequences)
        states = self.model.reset(np.repeat(obs, c, axis=0))
        plan = np.tile(self.sequences, (m, 1))
        if self.hold:
            plan[::c, 0] = self.base(obs)
        cost = np.zeros(m * c)
        alive = np.ones(m * c, dtype=bool)
        for t in range(self.depth * self.block + self.tail):
            actions = self.base(states)
            if t < self.depth * self.block:
                chosen = plan[:, t // self.block]
                actions = np.where(chosen >= 0, chosen, actions)
            states, entered = self.model.step(actions)
            failed = alive & (entered == FAILURE)
            cost += np.where(failed, ev.failure_cost, np.where(alive & (entered != GOAL), ev.step_cost, 0.0))
            alive &= ~failed & ~((entered == GOAL) & spec.goal_terminal)
            if not alive.any():
                break
        return cost.reshape(m, c)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(np.asarray(obs, dtype=float))
        best = np.argmin(self.costs(obs), axis=1)  # ties: the first, the base policy alone
        first = self.sequences[best, 0]
        return np.where(first >= 0, first, self.base(obs))
