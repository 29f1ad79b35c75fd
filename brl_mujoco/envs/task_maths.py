"""What a task spec implies for a learner: cost-to-go bounds, hint states, angle features, curricula.

Pure functions of a `TaskSpec` (and a generator where states are drawn), so the learners in
`brl_mujoco.learn` stay free of environments and the builder (`brl_mujoco.build`) asks here.
"""

from __future__ import annotations

import numpy as np

from brl_mujoco.envs.spec import TaskSpec

__all__ = ["cost_to_go_bounds", "curriculum_start", "failure_hint_states", "goal_box", "goal_hint_states",
           "periodic_features"]  # fmt: skip


def cost_to_go_bounds(spec: TaskSpec, gamma: float) -> tuple[float, float]:
    """The interval every discounted cost-to-go of the task lies in, at discount `gamma` per step.

    A return is a discounted sum of per-step costs (the step cost, or the goal's while a goal
    that is not terminal holds) plus at most one terminal cost (failure, or a terminal goal), so
    it lies in ``[min(0, c_lo / (1 - gamma)) + min(0, c_term), max(0, c_hi / (1 - gamma)) + max(0, c_term)]``
    with c_lo, c_hi the smallest and largest per-step cost. A decision held k steps sums k such
    steps, so the same interval bounds it.

    Raises:
        ValueError: for ``gamma >= 1``, where a cost-to-go of nonzero per-step costs is unbounded.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"bounded values need a discount in [0, 1), got gamma={gamma!r}")
    per_step = (spec.step_cost, spec.goal_cost)
    terminal = (spec.failure_cost, spec.goal_cost)
    low = min(0.0, min(per_step) / (1.0 - gamma)) + min(0.0, *terminal)
    high = max(0.0, max(per_step) / (1.0 - gamma)) + max(0.0, *terminal)
    return float(low), float(high)


def goal_box(spec: TaskSpec) -> tuple[np.ndarray, np.ndarray]:
    """The goal states inside the working set, as (low, high): failure wins over the goal, so a
    goal state outside the working set is a failure state.

    Raises:
        ValueError: the goal and the working set do not overlap in some feature.
    """
    low, high = np.maximum(spec.goal.low, spec.working.low), np.minimum(spec.goal.high, spec.working.high)
    if np.any(low > high):
        bad = [f for f, empty in zip(spec.features, low > high, strict=True) if empty]
        raise ValueError(f"{spec.name}'s goal and working set do not overlap in {bad}: it has no goal states")
    return low, high


def goal_hint_states(spec: TaskSpec, n: int, rng: np.random.Generator) -> np.ndarray:
    """`n` states drawn uniformly in `goal_box` (NFQ's hint-to-goal: their cost to go is 0).

    A goal that does not end the episode bounds only some features (the cart-pole's angle and
    position), and a state in it that moves fast is about to leave it: its cost to go is not 0.
    The hints of such a goal are its states at rest instead: the features the goal leaves free
    are drawn from the task's start box (where the system starts, at rest), the others from the goal.
    """
    if n == 0:
        return np.empty((0, spec.n_features))
    low, high = goal_box(spec)
    if not spec.goal_terminal:
        free = ~(np.isfinite(spec.goal.low) | np.isfinite(spec.goal.high))
        low, high = np.where(free, spec.start.low, low), np.where(free, spec.start.high, high)
    return rng.uniform(low, high, size=(n, spec.n_features))


def failure_hint_states(spec: TaskSpec, n: int, rng: np.random.Generator, margin: float = 0.05) -> np.ndarray:
    """`n` failure states just past the edges that `spec`'s ``[working]`` table sets (`TaskSpec.failure_edges`).

    Each state lies in a slab `margin` times that feature's working range deep beyond one such
    bound (sides drawn uniformly), its other features uniform in the working set. The
    observation box's edges are not among them: there the task sets no failure of its own.
    """
    if n == 0:
        return np.empty((0, spec.n_features))
    edges, periodic = spec.failure_edges, periodic_features(spec)
    sides = [(f, bound, sign) for f in np.flatnonzero(~periodic)
             for bound, sign in ((edges.low[f], -1.0), (edges.high[f], 1.0)) if np.isfinite(bound)]  # fmt: skip
    if not sides:
        raise ValueError("hint_to_failure needs a failure edge: a finite bound in the task's [working] table")
    low, high = spec.working.low, spec.working.high
    states = rng.uniform(low, high, size=(n, spec.n_features))
    for i, side in enumerate(rng.integers(0, len(sides), n)):
        f, bound, sign = sides[side]
        states[i, f] = bound + sign * margin * (1.0 - rng.random()) * (high[f] - low[f])  # depth in (0, margin]
    return states


def curriculum_start(spec: TaskSpec, k: int, rng: np.random.Generator) -> np.ndarray | None:
    """Training episode k's start under the task's ``start_curriculum`` (None: the task's own reset).

    A reverse curriculum (Florensa et al. 2017) over the first N episodes, for goals that random
    exploration never reaches: episode k < N starts at ``c + (k + 1) / N * (x - c)``, x uniform in
    the start box and c the middle of `goal_box`; later episodes start as the task says.
    """
    n = spec.start_curriculum
    if k >= n:
        return None
    low, high = goal_box(spec)
    centre = (low + high) / 2
    x = rng.uniform(spec.start.low, spec.start.high)
    return (centre + (k + 1) / n * (x - centre))[None]  # inside the working set: both ends are


def periodic_features(spec: TaskSpec) -> np.ndarray:
    """Which of the task's state features are angles (the transition models wrap their differences)."""
    from brl_mujoco.envs.domains import get_domain
    from brl_mujoco.envs.task import TaskFeatures

    return TaskFeatures(spec, get_domain(spec.domain)).periodic
