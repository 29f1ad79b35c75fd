"""The MuJoCo models are the physical systems of CLS2's equations.

Each model's trajectories are compared with its reference ODE integrated accurately
(scipy's DOP853 at rtol 1e-10 with a step cap), from random start states under random
action sequences, through our dm_control environment (so the spec, the task's state
setting and the mountain car's constraint re-centring are all exercised).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import brl_mujoco
from brl_mujoco.envs.domains.mountain_car import hill, hill_derivatives

G = 9.81


def mountain_car_ode(_t, y, force):
    """CLS2: s'' = -v^2 H' H'' / e^2 + (F/m) cos a - g sin a cos a, with v = s' / cos a."""
    s, sd = y
    _, h1, h2, _ = hill_derivatives(s)
    e = 1 + h1 * h1
    cos_a, sin_a = 1 / np.sqrt(e), h1 / np.sqrt(e)
    v = sd / cos_a
    return [sd, -v * v * h1 * h2 / e**2 + force * cos_a - G * sin_a * cos_a]


def pendulum_ode(_t, y, u, m=1.0, length=1.0, mu=0.05):
    th, om = y
    return [om, (-mu * om + m * G * length * np.sin(th) + u) / (m * length**2)]


def cartpole_ode(_t, y, force, mc=1.0, mp=0.1, half=0.5):
    """Sutton and Barto (1983), frictionless; y = (angle, angular velocity, position, velocity)."""
    th, om, _x, xd = y
    total = mc + mp
    tmp = (force + mp * half * om * om * np.sin(th)) / total
    thacc = (G * np.sin(th) - np.cos(th) * tmp) / (half * (4 / 3 - mp * np.cos(th) ** 2 / total))
    xacc = tmp - mp * half * thacc * np.cos(th) / total
    return [om, thacc, xd, xacc]


def integrate(ode, starts, controls, period):
    """Exact-enough reference: DOP853, one solve per control period (piecewise-constant input).

    All k starts (k, d) are integrated as one stacked system (the ODEs are elementwise), one
    solve per period for all: the reference's Python ODE calls, not the MuJoCo runs, were most
    of these tests' time. `controls` (steps, k) -> states (steps, k, d).
    """
    starts = np.asarray(starts, dtype=float)
    k, d = starts.shape

    def stacked(t, y, u):
        return np.concatenate(ode(t, y.reshape(d, k), u))

    ys, y = [], starts.T.ravel()
    for u in np.asarray(controls, dtype=float):
        sol = solve_ivp(stacked, (0, period), y, args=(u,), method="DOP853", rtol=1e-10, atol=1e-12,
                        max_step=period / 50)  # fmt: skip
        y = sol.y[:, -1]
        ys.append(y.reshape(d, k).T)
    return np.array(ys)


def random_runs(rng, n_runs, start_low, start_high, n_actions, n_steps):
    """`n_runs` (start, actions) pairs, drawn in turn from `rng`."""
    runs = [(rng.uniform(start_low, start_high), rng.integers(0, n_actions, n_steps)) for _ in range(n_runs)]
    return np.array([r[0] for r in runs]), np.array([r[1] for r in runs])


def simulate(task, start, actions):
    env = brl_mujoco.load(task)
    env.task.initial_state = np.asarray(start, dtype=float)
    env.reset()
    physics = env.physics
    out = []
    for a in actions:
        timestep = env.step(int(a))
        out.append(np.concatenate([physics.data.qpos, physics.data.qvel]))
        if timestep.last():  # reached X+ or X-: the comparison ends with the episode
            break
    return np.array(out), env


def test_hill_derivatives_match_finite_differences():
    s = np.linspace(-1.1, 0.9, 41)
    s = s[np.abs(s) > 1e-3]  # H'' jumps at 0
    h0, h1, h2, _ = hill_derivatives(s)
    eps = 1e-6
    np.testing.assert_allclose(h0, hill(s))
    np.testing.assert_allclose(h1, (hill(s + eps) - hill(s - eps)) / (2 * eps), atol=1e-6)
    np.testing.assert_allclose(h2, (hill_derivatives(s + eps)[1] - hill_derivatives(s - eps)[1]) / (2 * eps), atol=1e-5)


def test_mountain_car_matches_cls2_equation():
    """20 random starts, 60 steps of random +-4 N. The issue's bounds are position 1e-2 and
    velocity 5e-2; we hold 1e-3 and 1e-2."""
    starts, actions = random_runs(np.random.default_rng(2015), 20, [-1.0, -1.5], [0.4, 1.5], 2, 60)
    refs = integrate(mountain_car_ode, starts, np.array([-4.0, 4.0])[actions.T], 0.05)
    worst_pos = worst_vel = 0.0
    for i, (start, acts) in enumerate(zip(starts, actions)):
        states, _ = simulate("brl/MountainCar-v0", start, acts)
        ref = refs[: len(states), i]
        worst_pos = max(worst_pos, np.abs(states[:, 0] - ref[:, 0]).max())
        worst_vel = max(worst_vel, np.abs(states[:, 2] - ref[:, 1]).max())
        # The car stays on the hill: the (stabilised, not exact) constraint holds z near H(s).
        assert np.abs(states[:, 1] - hill(states[:, 0])).max() < 5e-4
    assert worst_pos <= 1e-3, worst_pos
    assert worst_vel <= 1e-2, worst_vel


def test_mountain_car_energy_is_conserved_without_push():
    """With F = 0 the hill is conservative: kinetic + potential energy stays (nearly) constant;
    the stabilised constraint may only leak a little (bound: 0.2% of the swing's energy)."""
    env = brl_mujoco.load("brl/MountainCar-v0")
    env.task.initial_state = np.array([-0.9, 0.0])
    env.reset()
    p = env.physics

    def energy():
        return 0.5 * float(np.sum(p.data.qvel**2)) + G * float(p.data.qpos[1])

    e0, drop = energy(), G * (hill(-0.9) - hill(-0.5))  # the swing's energy above the valley floor
    p.data.ctrl[:] = 0.0
    for _ in range(100):
        p.step(10)
        assert abs(energy() - e0) < 2e-3 * drop


def test_pendulum_matches_simple_pole_equation():
    """RK4 at 10 ms against DOP853: the fourth-order scheme's error over 5 s stays below 1e-5
    rad and 1e-5 rad/s (its local error is O(h^5) ~ 1e-10 a step on this smooth system)."""
    starts, actions = random_runs(np.random.default_rng(7), 10, [-np.pi, -1], [np.pi, 1], 3, 50)
    refs = integrate(pendulum_ode, starts, np.array([-4.0, 0.0, 4.0])[actions.T], 0.1)
    for i, (start, acts) in enumerate(zip(starts, actions)):
        states, _ = simulate("brl/PendulumSwingup-v0", start, acts)
        ref = refs[: len(states), i]
        np.testing.assert_allclose(states[:, 0], ref[:, 0], atol=1e-5)
        np.testing.assert_allclose(states[:, 1], ref[:, 1], atol=1e-5)


def test_cartpole_matches_sutton_barto_equations():
    """RK4 at 2 ms against DOP853 over 2 s of +-10 N: errors below 1e-6 (smooth system, h^4 ~ 2e-11)."""
    starts, actions = random_runs(np.random.default_rng(11), 10, [-0.5, -1, -0.5, -1], [0.5, 1, 0.5, 1], 2, 100)
    refs = integrate(cartpole_ode, starts, np.array([-10.0, 10.0])[actions.T], 0.02)
    for i, (start, acts) in enumerate(zip(starts, actions)):
        env_states, _ = simulate("brl/CartPoleBalance-v0", start, acts)
        got = env_states[:, [1, 3, 0, 2]]  # qpos = (slider, hinge), qvel = (slider, hinge)
        np.testing.assert_allclose(got, refs[: len(env_states), i], atol=1e-6)


@pytest.mark.parametrize("task", ["brl/MountainCar-v0", "brl/PendulumSwingup-v0", "brl/CartPoleSwingup-v0"])
def test_state_features_round_trip(task):
    env = brl_mujoco.load(task, seed=3)
    features = env.task.features
    rng = np.random.default_rng(0)
    spec = env.task.spec
    states = rng.uniform(spec.start.low, spec.start.high, size=(20, spec.n_features))
    qpos, qvel = features.to_physics(states)
    np.testing.assert_allclose(features.from_physics(qpos, qvel), states, atol=1e-12)


def test_mountain_car_crosses_the_kink_at_speed():
    """H'' jumps from 2 to 0 at s = 0: cars started near it at 1-1.6 m/s either way and pushed at
    random (10 runs, 60 steps) cross it often and stay within the bounds of the random runs."""
    rng = np.random.default_rng(45)
    starts = np.column_stack([rng.uniform(-0.3, 0.1, 10), rng.choice([-1, 1], 10) * rng.uniform(1.0, 1.6, 10)])
    actions = rng.integers(0, 2, (10, 60))
    refs = integrate(mountain_car_ode, starts, np.array([-4.0, 4.0])[actions.T], 0.05)
    crossings = 0
    for i, (start, acts) in enumerate(zip(starts, actions)):
        states, _ = simulate("brl/MountainCar-v0", start, acts)
        ref = refs[: len(states), i]
        crossings += np.count_nonzero(np.diff(np.sign(ref[:, 0])))
        assert np.abs(states[:, 0] - ref[:, 0]).max() <= 1e-3
        assert np.abs(states[:, 2] - ref[:, 1]).max() <= 1e-2
    assert crossings >= 15  # the runs do cross s = 0, again and again


def test_mountain_car_at_rest_on_the_valley_floor_stays_there():
    """A car at rest on the valley floor (s = -0.5, where H' = 0) with no push stays there, on the hill."""
    env = brl_mujoco.load("brl/MountainCar-v0")
    env.task.initial_state = np.array([-0.5, 0.0])
    env.reset()
    p = env.physics
    p.data.ctrl[:] = 0.0
    p.step(200)
    assert abs(p.position() + 0.5) < 1e-9 and abs(p.velocity()) < 1e-9
    assert abs(p.height() - hill(-0.5)) < 1e-6
