"""Value iteration on a grid for the two-dimensional tasks (mountain car, pendulum swing-up, robot rotation).

The value is the evaluator's undiscounted test cost to go (docs/evaluation.md): a step costs
the task's evaluation ``step_cost`` when the state it reaches is outside X+ and 0 when it
enters X+ (terminal), a step leaving the working set costs ``failure_cost``, and a start that
never reaches X+ costs at most the timeout's ``horizon x step_cost``. The model is the
domain's equation of motion in closed form (CLS2's, which the MuJoCo model reproduces),
integrated over one control period by RK4 with small substeps; the value between grid points
is multilinear (periodic along an angle). On a stochastic twin each transition is the
expectation over the uniform command noise by Gauss-Legendre quadrature. A domain without a
closed form (the soccer robot) can take each grid point's transitions from one step of the
task's own MuJoCo environment instead (``model="simulated"``, deterministic only).

Each grid point's transitions are computed once and held as one sparse matrix per action
(rows: grid points; columns: the grid points the next state interpolates from, weighted by
interpolation and quadrature weights), so one sweep of value iteration is a few sparse
products. `GreedyGridPolicy` acts by one-step lookahead on that value with the same model,
from any state (not only grid points), or, for simulated transitions, on the interpolated
action values: it is the policy the evaluator scores.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from brl_mujoco.envs.domains import get_domain
from brl_mujoco.envs.domains.base import wrap_angle
from brl_mujoco.envs.domains.mountain_car import hill_derivatives
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.envs.spec import TaskSpec
from brl_mujoco.envs.task import FAILURE, GOAL, Outcome

__all__ = ["DERIVATIVES", "GRID_BOUNDS", "GreedyGridPolicy", "Grid", "GridValue", "Transition", "closed_form",
           "next_states", "simulate_closed_form", "simulated", "task_grid", "value_iteration"]  # fmt: skip

GRAVITY = 9.81


def mountain_car_derivative(x: np.ndarray, force: np.ndarray) -> np.ndarray:
    """d/dt (s, ds/dt) of CLS2's mountain car (unit mass) under tangential force `force`."""
    s, v = x[..., 0], x[..., 1]
    _, h1, h2, _ = hill_derivatives(s)
    e = 1.0 + h1 * h1
    acc = -v * v * h1 * h2 / e + force / np.sqrt(e) - GRAVITY * h1 / e
    return np.stack([v, acc], axis=-1)


def pendulum_derivative(x: np.ndarray, torque: np.ndarray) -> np.ndarray:
    """d/dt (theta, dtheta/dt) of CLS2's SimplePole: m = l = 1, mu = 0.05, theta = 0 upright."""
    theta, omega = x[..., 0], x[..., 1]
    return np.stack([omega, -0.05 * omega + GRAVITY * np.sin(theta) + torque], axis=-1)


#: Domain -> the time derivative of its (feature-ordered) state under a scalar command.
DERIVATIVES: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "mountain_car": mountain_car_derivative,
    "pendulum": pendulum_derivative,
}

#: The grid's box per task, where it differs from the working set: the mountain car's stops at
#: the goal's edge (everything past it is X+) and spans the speeds its trajectories reach.
GRID_BOUNDS: dict[str, tuple[tuple[float, float], ...]] = {
    "MountainCar": ((-1.2, 0.7), (-4.5, 4.5)),
    # The rotation's commands reach 6 rad/s: faster states are never visited.
    "RobotRotate": ((-np.pi, np.pi), (-7.0, 7.0)),
}


def next_states(spec: TaskSpec, states: np.ndarray, commands: np.ndarray, substeps: int) -> np.ndarray:
    """The states one control period after `states` (m, 2) under scalar `commands` (m,), by RK4.

    Periodic features come back wrapped to [-pi, pi).
    """
    f = DERIVATIVES[spec.domain]
    h = spec.control_period / substeps
    x = np.asarray(states, dtype=float)
    u = np.asarray(commands, dtype=float)
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    periodic = _periodic(spec)
    return np.where(periodic, wrap_angle(x), x) if periodic.any() else x


def _periodic(spec: TaskSpec) -> np.ndarray:
    domain = get_domain(spec.domain)
    return np.array([domain.FEATURES[f].periodic for f in spec.features])


@dataclass(frozen=True)
class Grid:
    """A regular grid over a box; a periodic axis has `n` points over [low, high) and wraps."""

    low: np.ndarray
    high: np.ndarray
    shape: tuple[int, ...]
    periodic: np.ndarray

    @property
    def spacing(self) -> np.ndarray:
        n = np.array(self.shape, dtype=float)
        return (self.high - self.low) / np.where(self.periodic, n, n - 1)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def points(self) -> np.ndarray:
        """Every grid point, (size, d), in C order of `shape`."""
        axes = [lo + h * np.arange(n) for lo, h, n in zip(self.low, self.spacing, self.shape, strict=True)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(self.shape))

    def interpolation(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Multilinear interpolation of `x` (m, d): flat grid indices and weights, each (m, 2^d).

        A non-periodic coordinate outside the box takes the value at its edge.
        """
        x = np.asarray(x, dtype=float)
        lows, fracs = [], []
        for k, (lo, h, n, periodic) in enumerate(zip(self.low, self.spacing, self.shape, self.periodic, strict=True)):
            u = (x[:, k] - lo) / h
            if periodic:
                u = np.mod(u, n)
                i0 = np.minimum(np.floor(u).astype(np.int64), n - 1)
                lows.append((i0, (i0 + 1) % n))
            else:
                u = np.clip(u, 0.0, n - 1)
                i0 = np.minimum(np.floor(u).astype(np.int64), n - 2)
                lows.append((i0, i0 + 1))
            fracs.append(u - i0)
        index, weight = [], []
        for corner in itertools.product((0, 1), repeat=len(self.shape)):
            idx = tuple(lows[k][c] for k, c in enumerate(corner))
            index.append(np.ravel_multi_index(idx, self.shape))
            weight.append(np.prod([f if c else 1.0 - f for f, c in zip(fracs, corner, strict=True)], axis=0))
        return np.stack(index, axis=1), np.stack(weight, axis=1)

    def interpolate(self, values: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The multilinear interpolation of grid `values` (size,) at states `x` (m, d)."""
        index, weight = self.interpolation(x)
        return np.einsum("mk,mk->m", values[index], weight)


def task_grid(spec: TaskSpec, shape: Sequence[int]) -> Grid:
    """The grid of `shape` over `GRID_BOUNDS` for the task, else its working set."""
    if spec.n_features != 2 or len(shape) != 2:
        raise ValueError(f"value iteration here is for two-dimensional tasks; {spec.name} has {spec.n_features} "
                         f"features and shape {tuple(shape)} was given")  # fmt: skip
    if any(not isinstance(n, int | np.integer) or n < 3 for n in shape):
        raise ValueError(f"grid shape must be integers >= 3 per axis, got {tuple(shape)}")
    if spec.name in GRID_BOUNDS:
        low, high = np.array(GRID_BOUNDS[spec.name], dtype=float).T
    else:
        low, high = spec.working.low.copy(), spec.working.high.copy()
    periodic = _periodic(spec)
    low = np.where(periodic, -np.pi, low)
    high = np.where(periodic, np.pi, high)
    return Grid(low, high, tuple(int(n) for n in shape), periodic)


def noise_quadrature(spec: TaskSpec, stochastic: bool, nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets and weights of the command noise's expectation (Gauss-Legendre over the uniform noise).

    Deterministic: the single offset 0. Only uniform command noise is modelled: a twin with state
    or observation noise is refused.
    """
    if not stochastic:
        return np.zeros(1), np.ones(1)
    noise = spec.noise
    if noise is None:
        raise ValueError(f"task {spec.name} has no stochastic twin")
    if noise.state_noise.any() or noise.observation_noise.any():
        raise ValueError(f"{spec.name}'s twin has state or observation noise; only command noise is modelled")
    if nodes < 1:
        raise ValueError(f"noise_nodes must be >= 1, got {nodes}")
    x, w = np.polynomial.legendre.leggauss(nodes)
    return float(noise.action_noise[0]) * x, w / 2.0


#: A transition source: (states (m, d), action index, command offset) -> (next states (m, d), entered (m,)),
#: entered as the environment's ``info["entered"]`` (0 none, 1 goal, 2 failure).
Transition = Callable[[np.ndarray, int, float], tuple[np.ndarray, np.ndarray]]


def closed_form(spec: TaskSpec, substeps: int) -> Transition:
    """Transitions by the domain's equation of motion (`next_states`) and the task's sets."""

    def step(states: np.ndarray, action: int, offset: float) -> tuple[np.ndarray, np.ndarray]:
        nxt = next_states(spec, states, np.full(len(states), spec.actions[action, 0] + offset), substeps)
        return nxt, np.asarray(Outcome.of(spec, nxt).entered)

    return step


def simulated(task: str, batch: int = 50) -> Transition:
    """Transitions by the task's own (deterministic) vector environment, `batch` states at a time.

    For domains without a closed-form model: each state is set from its features (the domain
    completes the rest, `brl_mujoco.oracles.planner.SimulatorModel`) and stepped once.
    """
    from brl_mujoco.oracles.planner import SimulatorModel

    model = SimulatorModel(task, copies=batch)

    def step(states: np.ndarray, action: int, offset: float) -> tuple[np.ndarray, np.ndarray]:
        if offset != 0.0:
            raise ValueError("simulated transitions model no command noise")
        out, entered = [], []
        for rows in np.array_split(states, max(1, -(-len(states) // batch))):  # one environment, reused
            model.reset(rows)
            nxt, e = model.step(np.full(len(rows), action))
            out.append(nxt)
            entered.append(e)
        return np.concatenate(out), np.concatenate(entered)

    return step


def _step_costs(spec: TaskSpec, entered: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Immediate evaluation cost of each transition and whether the episode continues after it."""
    ev = spec.evaluation
    cost = np.where(entered == FAILURE, ev.failure_cost, np.where(entered == GOAL, 0.0, ev.step_cost))
    ended = (entered == FAILURE) | ((entered == GOAL) & spec.goal_terminal)
    return cost, ~ended


@dataclass(frozen=True)
class GridValue:
    """The converged value on a grid, and how it was computed."""

    spec: TaskSpec
    grid: Grid
    values: np.ndarray  # (size,) evaluation cost to go at each grid point
    q: np.ndarray  # (n_actions, size) each action's expected cost to go at each grid point (values: min(min_a q, cap))
    stochastic: bool
    model: str  # "closed_form" or "simulated"
    substeps: int
    noise_nodes: int
    iterations: int
    residual: float  # sup-norm Bellman residual at the returned values
    cap: float  # the timeout's cost, the value of a state that never reaches X+

    def __call__(self, states: np.ndarray) -> np.ndarray:
        """The interpolated cost to go at `states` (m, 2) (0 in X+)."""
        states = np.asarray(states, dtype=float)
        value = self.grid.interpolate(self.values, states)
        return np.where(self.spec.goal.contains(states), 0.0, value)


def _transitions(spec: TaskSpec, grid: Grid, points: np.ndarray, offsets: np.ndarray, weights: np.ndarray,
                 step: Transition) -> tuple[np.ndarray, tuple[scipy.sparse.csr_matrix, ...]]:  # fmt: skip
    """Per action: the expected immediate cost (size,) and the sparse continuation matrix."""
    size = len(points)
    costs, matrices = [], []
    for action in range(spec.n_actions):
        cost = np.zeros(size)
        rows, cols, vals = [], [], []
        for offset, w in zip(offsets, weights, strict=True):
            nxt, entered = step(points, action, float(offset))
            c, go_on = _step_costs(spec, entered)
            cost += w * c
            index, iw = grid.interpolation(nxt[go_on])
            rows.append(np.repeat(np.flatnonzero(go_on), index.shape[1]))
            cols.append(index.ravel())
            vals.append((w * iw).ravel())
        matrix = scipy.sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                         shape=(size, size))  # fmt: skip
        costs.append(cost)
        matrices.append(matrix)
    return np.stack(costs), tuple(matrices)


def value_iteration(task: str | TaskSpec, shape: Sequence[int] = (600, 600), *, stochastic: bool = False,
                    model: str = "closed_form", substeps: int = 20, noise_nodes: int = 5, tol: float = 1e-9,
                    max_iterations: int = 5000) -> GridValue:  # fmt: skip
    """Value iteration of the evaluation cost to go on a `shape` grid of a two-dimensional task.

    Args:
        task: task name, id or spec (a ``...Stochastic`` id sets `stochastic`).
        shape: grid points per feature.
        stochastic: take the expectation over the twin's uniform command noise (closed form only).
        model: ``"closed_form"``, the domain's equation of motion (mountain car, pendulum), or
            ``"simulated"``, one step of the task's vector environment from each grid point.
        substeps: RK4 steps per control period of the closed form.
        noise_nodes: Gauss-Legendre nodes of that expectation.
        tol: stop when no grid value changes by more than this in a sweep.
        max_iterations: at most this many sweeps.

    Raises:
        ValueError: not a two-dimensional task with a terminal goal, no closed form for its
            domain, or bad settings.
    """
    if isinstance(task, str):
        spec = get_spec(task)
        stochastic = stochastic or "Stochastic" in task
    else:
        spec = task
    if not spec.goal_terminal:
        raise ValueError(f"{spec.name}'s goal is not terminal: this value iteration computes the time to reach it")
    if model not in ("closed_form", "simulated"):
        raise ValueError(f"model must be 'closed_form' or 'simulated', got {model!r}")
    if model == "closed_form" and spec.domain not in DERIVATIVES:
        raise ValueError(f"no closed-form model for domain {spec.domain!r} (available: {sorted(DERIVATIVES)}); "
                         "use model='simulated'")  # fmt: skip
    if model == "simulated" and stochastic:
        raise ValueError("model='simulated' models no command noise: use the deterministic task")
    if substeps < 1 or max_iterations < 1:
        raise ValueError(f"substeps and max_iterations must be >= 1, got {substeps}, {max_iterations}")
    grid = task_grid(spec, shape)
    points = grid.points()
    offsets, weights = noise_quadrature(spec, stochastic, noise_nodes)
    step = closed_form(spec, substeps) if model == "closed_form" else simulated(spec.env_id())
    costs, matrices = _transitions(spec, grid, points, offsets, weights, step)
    cap = spec.evaluation.horizon * spec.evaluation.step_cost
    in_goal = spec.goal.contains(points)
    values = np.zeros(grid.size)
    iterations, residual = 0, np.inf
    while iterations < max_iterations and residual > tol:
        new = _value(_backup(costs, matrices, values, in_goal), cap)
        residual = float(np.max(np.abs(new - values)))
        values = new
        iterations += 1
    q = _backup(costs, matrices, values, in_goal)
    residual = float(np.max(np.abs(_value(q, cap) - values)))
    return GridValue(spec, grid, values, q, stochastic, model, substeps, noise_nodes, iterations, residual, cap)


def _backup(costs: np.ndarray, matrices: tuple[scipy.sparse.csr_matrix, ...], values: np.ndarray,
            in_goal: np.ndarray) -> np.ndarray:  # fmt: skip
    """Each action's backed-up cost (n_actions, size), 0 in X+."""
    q = np.stack([c + m @ values for c, m in zip(costs, matrices, strict=True)])
    return np.where(in_goal, 0.0, q)


def _value(q: np.ndarray, cap: float) -> np.ndarray:
    """The best action's cost, or the timeout's where that is less (never reaching X+ costs `cap`)."""
    return np.minimum(q.min(axis=0), cap)


def simulate_closed_form(spec: TaskSpec, policy: Callable[[np.ndarray], np.ndarray], starts: np.ndarray,
                         substeps: int = 20) -> np.ndarray:  # fmt: skip
    """Each start's evaluation test cost under `policy`, simulated with the closed-form model (no noise).

    The evaluator's rules (docs/evaluation.md) on the equation of motion instead of MuJoCo: a
    step costs ``step_cost`` unless it enters X+, a failure costs ``failure_cost`` in all, at
    most the evaluation horizon. The published limits were simulated this way.
    """
    ev = spec.evaluation
    step = closed_form(spec, substeps)
    states = np.array(starts, dtype=float)
    cost = np.zeros(len(states))
    alive = np.ones(len(states), dtype=bool)
    failed = np.zeros(len(states), dtype=bool)
    for _ in range(ev.horizon):
        rows = np.flatnonzero(alive)
        if not len(rows):
            break
        actions = np.asarray(policy(states[rows]))
        nxt = np.empty((len(rows), states.shape[1]))
        entered = np.empty(len(rows), dtype=np.int64)
        for a in np.unique(actions):
            sel = actions == a
            nxt[sel], entered[sel] = step(states[rows[sel]], int(a), 0.0)
        states[rows] = nxt
        c, go_on = _step_costs(spec, entered)
        cost[rows] += np.where(entered == FAILURE, 0.0, c)
        failed[rows] |= entered == FAILURE
        alive[rows] = go_on
    return np.where(failed, ev.failure_cost, cost)


class GreedyGridPolicy:
    """The greedy policy of a `GridValue`: the action of least expected cost to go.

    With the closed-form model it looks one step ahead from the state itself (the model's
    next state, its cost and the interpolated value there); with the simulated one it
    interpolates the grid's action values. A policy for `brl_mujoco.evaluate.Evaluator`:
    ``policy(obs (m, 2)) -> action indices (m,)``. Ties go to the lower action index.
    """

    def __init__(self, value: GridValue):
        self.value = value
        self._offsets, self._weights = noise_quadrature(value.spec, value.stochastic, value.noise_nodes)
        self._step = closed_form(value.spec, value.substeps) if value.model == "closed_form" else None

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Expected cost to go of each action, (m, n_actions)."""
        v = self.value
        obs = np.atleast_2d(np.asarray(obs, dtype=float))
        if self._step is None:
            index, weight = v.grid.interpolation(obs)
            return np.einsum("amk,mk->ma", v.q[:, index], weight)
        q = np.zeros((len(obs), v.spec.n_actions))
        for a in range(v.spec.n_actions):
            for offset, w in zip(self._offsets, self._weights, strict=True):
                nxt, entered = self._step(obs, a, float(offset))
                c, go_on = _step_costs(v.spec, entered)
                cont = np.where(go_on, np.minimum(v.grid.interpolate(v.values, nxt), v.cap), 0.0)
                q[:, a] += w * (c + cont)
        return q

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.argmin(self.q_values(obs), axis=1)
