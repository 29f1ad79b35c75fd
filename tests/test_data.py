"""brl_mujoco.data: the Batch container, episode collection and batch files."""

from __future__ import annotations

import copy
import hashlib
import json
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import brl_mujoco
from brl_mujoco.data import FIELDS, Batch, BatchFileError, collect_episodes, load_batch, read_header, save_batch
from brl_mujoco.data import io as data_io

MC = "brl/MountainCar-v0"
MC_SPEC = brl_mujoco.get_spec(MC)


def random_policy(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 2, len(obs))


def pump_policy(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Push along the velocity: reaches the mountain car's goal (a terminal) well within the horizon."""
    return (obs[:, 1] > 0).astype(np.int64)


def episode(length: int, *, eid: int = 0, d: int = 2, terminal: bool = True, synthetic: bool = False,
            seed: int = 0) -> Batch:  # fmt: skip
    rng = np.random.default_rng(seed)
    return Batch.from_episode(rng.normal(size=(length + 1, d)), rng.integers(0, 3, length), rng.uniform(0, 1, length),
                              terminal=terminal, truncated=not terminal, episode_id=eid, synthetic=synthetic)  # fmt: skip


def fields(b: Batch) -> dict[str, np.ndarray]:
    return {k: v.copy() for k, v in b.arrays().items()}


def check_episode_structure(b: Batch) -> None:
    """Invariants every collected batch must satisfy, checked from the arrays directly."""
    starts, stops = b.episode_bounds()
    assert np.array_equal(np.unique(b.episode_id), np.arange(b.n_episodes))
    for a, z in zip(starts, stops):
        assert np.array_equal(b.step[a:z], np.arange(z - a))
        assert np.array_equal(b.next_obs[a : z - 1], b.obs[a + 1 : z])  # the N + 1 observations line up
        assert not b.terminal[a : z - 1].any() and not b.truncated[a : z - 1].any()
        assert b.terminal[z - 1] != b.truncated[z - 1]  # finished, and exactly one of the two


# ---------------------------------------------------------------- construction and validation
GOOD = {
    "obs": np.array([[0.0, 0.0], [1.0, 1.0], [5.0, 5.0]]),
    "action": np.array([0, 1, 0]),
    "cost": np.array([0.1, 0.1, 1.0]),
    "next_obs": np.array([[1.0, 1.0], [2.0, 2.0], [6.0, 6.0]]),
    "terminal": np.array([False, True, False]),
    "truncated": np.array([False, False, True]),
    "episode_id": np.array([0, 0, 4]),
    "step": np.array([0, 1, 0]),
}


def test_from_arrays_accepts_and_normalises():
    b = Batch.from_arrays(**GOOD)
    assert len(b) == 3 and b.obs_dim == 2 and b.n_episodes == 2
    for name, dtype in FIELDS.items():
        assert getattr(b, name).dtype == dtype, name
    assert not b.synthetic.any()
    starts, stops = b.episode_bounds()
    assert starts.tolist() == [0, 2] and stops.tolist() == [2, 3]
    assert b.episode_lengths().tolist() == [2, 1]
    assert np.array_equal(b.reward, -b.cost)


def test_batch_owns_read_only_data():
    src = {k: v.copy() for k, v in GOOD.items()}
    b = Batch.from_arrays(**src)
    src["obs"][0, 0] = 99.0
    assert b.obs[0, 0] == 0.0  # copied on construction
    with pytest.raises(ValueError, match="read-only"):
        b.cost[0] = 5.0
    with pytest.raises(AttributeError, match="immutable"):
        b.cost = np.zeros(3)


def _bad(**changes):
    return {**GOOD, **changes}


@pytest.mark.parametrize(
    ("arrays", "error", "pattern"),
    [
        (_bad(obs=np.zeros(3)), ValueError, r"'obs': expected shape \(n, d\).*got shape \(3,\)"),
        (_bad(next_obs=np.zeros((3, 3))), ValueError, r"'next_obs': expected shape \(3, 2\).*got shape \(3, 3\)"),
        (_bad(action=np.array([0, 1])), ValueError, r"'action': expected shape \(3,\).*got shape \(2,\)"),
        (_bad(action=np.array([0.0, 1.0, 0.0])), TypeError, r"'action': expected an integer dtype.*got dtype float64"),
        (_bad(terminal=np.array([0, 1, 0])), TypeError, r"'terminal': expected bool.*got dtype int64"),
        (_bad(obs=np.array([["a", "b"]] * 3)), TypeError, r"'obs': expected a real number dtype"),
        (
            _bad(cost=np.array([0.1, np.nan, 1.0])),
            ValueError,
            r"'cost': expected finite values, got 1 NaN/inf \(rows 1\)",
        ),
        (_bad(next_obs=np.array([[1.0, 1.0], [2.0, np.inf], [6.0, 6.0]])), ValueError, r"'next_obs': expected finite"),
        (
            _bad(truncated=np.array([False, True, False]), terminal=np.array([False, True, True])),
            ValueError,
            r"at most one per row.*rows 1",
        ),
        (_bad(episode_id=np.array([-1, -1, 4])), ValueError, r"'episode_id': expected ids >= 0"),
        (_bad(episode_id=np.array([4, 4, 0])), ValueError, r"'episode_id': expected ids to increase.*episode 0"),
        (_bad(step=np.array([0, 2, 0])), ValueError, r"'step': expected 0, 1, 2.*got step 2 at row 1"),
        (_bad(step=np.array([1, 2, 0])), ValueError, r"'step': expected 0, 1, 2"),
        (_bad(terminal=np.array([True, False, False])), ValueError, r"'terminal': expected only on an episode's last"),
        (_bad(synthetic=np.array([True, False, False])), ValueError, r"'synthetic': expected one value per episode"),
        (
            _bad(next_obs=np.array([[1.0, 1.5], [2.0, 2.0], [6.0, 6.0]])),
            ValueError,
            r"next_obs\[t\] == obs\[t \+ 1\].*next_obs\[0\]=\[1.0, 1.5\] but obs\[1\]=\[1.0, 1.0\]",
        ),
    ],
)
def test_from_arrays_rejects(arrays, error, pattern):
    with pytest.raises(error, match=pattern):
        Batch.from_arrays(**arrays)


def test_non_contiguous_episode_is_named():
    arrays = {k: np.concatenate([v, v[:1]]) for k, v in GOOD.items()}
    arrays["obs"][3] = arrays["next_obs"][2]  # so only the id structure is wrong
    with pytest.raises(ValueError, match=r"contiguous.*episode 0 in 2 separate runs \(starting at rows 0, 3\)"):
        Batch.from_arrays(**arrays)


def test_empty_and_from_episode():
    e = Batch.empty(3)
    assert len(e) == 0 and e.obs.shape == (0, 3) and e.n_episodes == 0
    assert [x.tolist() for x in e.episode_bounds()] == [[], []]
    assert list(e.episodes()) == []
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="obs_dim"):
            Batch.empty(bad)
    o = np.arange(8.0).reshape(4, 2)
    b = Batch.from_episode(o, [0, 1, 1], [1.0, 1.0, 0.0], truncated=True, episode_id=7)
    assert np.array_equal(b.obs, o[:3]) and np.array_equal(b.next_obs, o[1:])
    assert b.truncated.tolist() == [False, False, True] and not b.terminal.any()
    assert b.episode_id.tolist() == [7, 7, 7] and b.step.tolist() == [0, 1, 2]
    t = Batch.from_episode(o, [0, 1, 1], [1.0, 1.0, 0.0], terminal=True, truncated=True)
    assert t.terminal[-1] and not t.truncated.any()  # terminal wins
    with pytest.raises(ValueError, match=r"\(T \+ 1, d\) = \(4, d\)"):
        Batch.from_episode(o[:3], [0, 1, 1], [1.0, 1.0, 0.0])


# ---------------------------------------------------------------- growth and episode views
def test_append_renumbers_and_leaves_inputs_alone():
    a = episode(3, eid=2).append(episode(2, eid=0, seed=1))
    assert a.episode_id.tolist() == [2, 2, 2, 3, 3]  # a's ids kept, the other's moved past them
    other = Batch.from_arrays(**{**fields(episode(2, eid=5, seed=2).append(episode(4, seed=3))), "episode_id":
                                 np.array([5, 5, 9, 9, 9, 9])})  # fmt: skip
    before = a.digest(), other.digest()
    c = a.append(other)
    assert c.episode_id.tolist() == [2, 2, 2, 3, 3, 4, 4, 5, 5, 5, 5]
    assert c.n_episodes == 4 and len(c) == len(a) + len(other)
    assert np.array_equal(c.obs[len(a) :], other.obs) and np.array_equal(c.step[len(a) :], other.step)
    assert (a.digest(), other.digest()) == before
    assert Batch.empty(2).append(other).episode_id.tolist() == [0, 0, 1, 1, 1, 1]
    assert a.append(Batch.empty(2)) is a
    with pytest.raises(ValueError, match="obs_dim differs: this batch has 2, the other 3"):
        a.append(episode(2, d=3))
    with pytest.raises(TypeError, match="expected a Batch"):
        a.append(GOOD)


def test_episode_views_and_selections():
    b = episode(3).append(episode(1, synthetic=True, seed=1)).append(episode(2, terminal=False, seed=2))
    views = list(b.episodes())
    assert [len(v) for v in views] == [3, 1, 2] and [v.episode_id[0] for v in views] == [0, 1, 2]
    for v in views:
        assert v.n_episodes == 1 and v.step.tolist() == list(range(len(v)))
        assert np.shares_memory(v.obs, b.obs) and not v.obs.flags.writeable
    assert views[2].truncated[-1] and not views[2].terminal.any()
    r = b.real()
    assert r.episode_id.tolist() == [0, 0, 0, 2, 2] and not r.synthetic.any() and b.n_synthetic == 1
    assert b.select_episodes([2, 0]).episode_id.tolist() == [0, 0, 0, 2, 2]
    assert b.select_episodes(np.array([False, True, False])) == views[1]
    with pytest.raises(ValueError, match="positions must lie in"):
        b.select_episodes([3])
    with pytest.raises(ValueError, match=r"bool mask of shape \(3,\)"):
        b.select_episodes([True, False])
    Batch.from_arrays(**r.arrays())  # a selection is again a valid batch


def test_equality_and_digest_see_every_bit():
    a, b = episode(4), episode(4)
    assert a == b and a.digest() == b.digest()
    changed = fields(a)
    changed["cost"][2] = np.nextafter(changed["cost"][2], 2.0)
    c = Batch.from_arrays(**changed)
    assert a != c and a.digest() != c.digest()


def test_decisions_are_the_semi_mdp_transitions_of_the_holds():
    held = Batch.from_episode(np.arange(7.0)[:, None], [1, 1, 1, 0, 0, 0], [1.0, 2, 3, 4, 5, 6], terminal=True)
    cut = Batch.from_episode(np.arange(10.0, 15.0)[:, None], [2, 2, 2, 1], [1.0, 1, 1, 1], truncated=True)
    d = held.append(cut).decisions(3, 0.5)
    assert d.obs[:, 0].tolist() == [0, 3, 10, 13] and d.next_obs[:, 0].tolist() == [3, 6, 13, 14]
    assert d.action.tolist() == [1, 0, 2, 1] and d.step.tolist() == [0, 1, 0, 1]
    assert d.cost.tolist() == [1 + 0.5 * 2 + 0.25 * 3, 4 + 0.5 * 5 + 0.25 * 6, 1.75, 1.0]  # discounted within the hold
    assert d.terminal.tolist() == [False, True, False, False] and d.truncated.tolist() == [False, False, False, True]
    assert d.episode_id.tolist() == [0, 0, 1, 1]
    check_episode_structure(d)
    assert held.decisions(1, 0.5) is held


def test_decisions_refuse_a_batch_not_collected_with_that_period():
    b = Batch.from_episode(np.arange(5.0)[:, None], [1, 1, 0, 0], [1.0] * 4)
    assert len(b.decisions(2, 0.9)) == 2
    with pytest.raises(ValueError, match=r"action changes inside a hold of period 3 at row 2 \(episode 0, step 2\)"):
        b.decisions(3, 0.9)
    for period in (0, 1.5, True):
        with pytest.raises(ValueError, match="period must be an integer >= 1"):
            b.decisions(period, 0.9)
    with pytest.raises(ValueError, match=r"gamma must be a number in \[0, 1\]"):
        b.decisions(2, 1.5)


# ---------------------------------------------------------------- collection
class Counter(gym.Env):
    """Test env whose observations say where they are: ``[episode tag, t]``.

    Each episode draws a tag in [0, 1) and a length in 2..6; it terminates at its length if the
    tag is above 0.5, otherwise it is truncated there (with `both`, truncated is reported at every
    end, as Gymnasium allows alongside terminated). Reward is ``-(t + tag)``, no ``info["cost"]``.
    """

    def __init__(self, both: bool = False):
        self.both = both

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.tag, self.length, self.t = float(self.np_random.uniform()), int(self.np_random.integers(2, 7)), 0
        return self._obs(), {}

    def _obs(self):
        return np.array([self.tag, self.t], dtype=np.float32)

    def step(self, action):
        assert self.t < self.length, "stepped past the end"  # test double: a collection bug, not input validation
        self.t += 1
        end = self.t == self.length
        return self._obs(), -(self.t + self.tag), end and self.tag > 0.5, end and (self.both or self.tag <= 0.5), {}


def check_counter_batch(b: Batch) -> None:
    check_episode_structure(b)
    for ep in b.episodes():
        tag = ep.obs[0, 0]
        assert np.all(ep.obs[:, 0] == tag) and np.all(ep.next_obs[:, 0] == tag)  # never crosses a reset
        assert np.array_equal(ep.obs[:, 1], ep.step) and np.array_equal(ep.next_obs[:, 1], ep.step + 1)
        assert 2 <= len(ep) <= 6
        assert ep.terminal[-1] == (tag > 0.5) and ep.truncated[-1] == (tag <= 0.5)
        np.testing.assert_allclose(ep.cost, ep.step + 1 + np.float64(np.float32(tag)), rtol=1e-6)  # -reward


@pytest.mark.parametrize("both", [False, True])
def test_collect_single_counter(both):
    b = collect_episodes(Counter(both), random_policy, 12, seed=3)
    assert b.n_episodes == 12
    check_counter_batch(b)
    assert b.terminal.any() and b.truncated.any()


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_collect_vector_counter_every_autoreset_mode(mode):
    env = SyncVectorEnv([Counter for _ in range(3)], autoreset_mode=mode)
    seen = []
    b = collect_episodes(env, random_policy, 10, seed=5, on_episode=lambda e: seen.append(int(e.episode_id[0])))
    assert b.n_episodes == 10 and sorted(seen) == list(range(10))
    check_counter_batch(b)
    assert b == collect_episodes(SyncVectorEnv([Counter for _ in range(3)], autoreset_mode=mode), random_policy, 10,
                                 seed=5)  # fmt: skip


@pytest.mark.parametrize("vector", [False, True])
def test_collect_holds_each_action_for_the_decision_period(vector):
    env = SyncVectorEnv([Counter for _ in range(3)]) if vector else Counter()
    calls = []

    def policy(obs, rng):
        calls.append(len(obs))
        return rng.integers(0, 2, len(obs))

    b = collect_episodes(env, policy, 12, seed=3, action_repeat=3)
    check_counter_batch(b)  # every control step is still a row
    d = b.decisions(3, 1.0)  # raises if an action changed inside a hold
    assert len(d) == int(np.sum(np.ceil(b.episode_lengths() / 3)))
    assert len(set(d.action.tolist())) == 2  # the holds do choose afresh
    if not vector:
        assert len(calls) == len(d)  # the policy is asked once per decision
    with pytest.raises(ValueError, match="action_repeat must be an integer >= 1"):
        collect_episodes(Counter(), random_policy, 1, action_repeat=0)


def test_collect_mountain_car_single():
    env = gym.make(MC)
    lengths, steps = [], []
    b = collect_episodes(env, random_policy, 4, seed=0, on_episode=lambda e: lengths.append(len(e)),
                         on_step=steps.append)  # fmt: skip
    check_episode_structure(b)
    assert b.episode_lengths().tolist() == lengths
    assert (
        copy.deepcopy(b) is b and pickle.loads(pickle.dumps(b)) == b
    )  # in-memory transport only and sum(steps) == len(b)
    starts, stops = b.episode_bounds()
    s = MC_SPEC.start
    assert np.all((b.obs[starts] >= s.low) & (b.obs[starts] <= s.high))  # each episode opens on a reset state
    last = stops - 1
    assert np.all(b.episode_lengths()[b.truncated[last]] == MC_SPEC.horizon)  # truncation only at the time limit
    assert np.all(b.episode_lengths()[b.terminal[last]] <= MC_SPEC.horizon)
    # info["cost"] is used: CLS2 step cost inside the episode, goal or failure cost at a terminal.
    assert np.all(b.cost[~b.terminal] == MC_SPEC.step_cost)
    assert set(b.cost[b.terminal].tolist()) <= {MC_SPEC.goal_cost, MC_SPEC.failure_cost}
    assert b == collect_episodes(env, random_policy, 4, seed=0)
    assert b != collect_episodes(env, random_policy, 4, seed=1)


def test_collect_mountain_car_vector_matches_its_structure():
    env = gym.make_vec(MC, num_envs=3, vectorization_mode="vector_entry_point", horizon=120)
    b = collect_episodes(env, random_policy, 7, seed=2)
    assert b.n_episodes == 7
    check_episode_structure(b)
    starts, stops = b.episode_bounds()
    s = MC_SPEC.start
    # NEXT_STEP's reset step (last episode's final obs -> new first obs) must not be a transition.
    assert np.all((b.obs[starts] >= s.low) & (b.obs[starts] <= s.high))
    lengths = b.episode_lengths()
    assert b.truncated.any() and np.all(lengths[b.truncated[stops - 1]] == 120)
    assert b == collect_episodes(env, random_policy, 7, seed=2)


def test_collect_initial_states_single_equals_vector():
    rng = np.random.default_rng(3)
    states = np.c_[rng.uniform(-0.75, -0.25, 5), rng.uniform(-0.5, 0.5, 5)]
    a = collect_episodes(gym.make(MC), pump_policy, 5, seed=1, initial_states=states)
    vec = gym.make_vec(MC, num_envs=2, vectorization_mode="vector_entry_point")
    b = collect_episodes(vec, pump_policy, 5, seed=1, initial_states=states)  # three waves of two
    starts, _ = a.episode_bounds()
    assert np.array_equal(a.obs[starts], states.astype(np.float32))
    assert a.terminal.sum() == 5  # the pump reaches the goal
    assert a == b  # the vector env's copies follow the single env exactly
    with pytest.raises(ValueError, match=r"initial_states must have shape \(n_episodes, k\) = \(4, k\)"):
        collect_episodes(gym.make(MC), pump_policy, 4, initial_states=states)


def test_collect_rejects_bad_arguments():
    with pytest.raises(ValueError, match="n_episodes must be an integer >= 0"):
        collect_episodes(Counter(), random_policy, -1)
    with pytest.raises(TypeError, match=r"integer actions of shape \(1,\).*got float64"):
        collect_episodes(Counter(), lambda o, rng: np.zeros(len(o)), 1)
    with pytest.raises(TypeError, match=r"integer actions of shape \(3,\).*shape \(1,\)"):
        collect_episodes(SyncVectorEnv([Counter] * 3), lambda o, rng: np.zeros(1, dtype=int), 1)
    assert len(collect_episodes(Counter(), random_policy, 0)) == 0


DETERMINISM_SCRIPT = """
import hashlib, sys
import gymnasium as gym
import brl_mujoco
from brl_mujoco.data import collect_episodes, save_batch
env = gym.make_vec("brl/MountainCar-v0", num_envs=2, vectorization_mode="vector_entry_point", horizon=80)
b = collect_episodes(env, lambda o, rng: rng.integers(0, 2, len(o)), 4, seed=11)
p = save_batch(b, sys.argv[1], task_id="brl/MountainCar-v0", task_version=0, seed=11,
               observation_space=env.single_observation_space, action_space=env.single_action_space)
print(b.digest(), hashlib.sha256(open(p, "rb").read()).hexdigest())
"""


def test_same_seed_is_bit_identical_across_processes(tmp_path):
    procs = [subprocess.Popen([sys.executable, "-c", DETERMINISM_SCRIPT, str(tmp_path / f"run{i}.npz")],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]  # fmt: skip
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
        outs.append(out.split())
    assert outs[0] == outs[1] and len(outs[0]) == 2  # batch digest and the file's SHA-256
    env = gym.make_vec(MC, num_envs=2, vectorization_mode="vector_entry_point", horizon=80)
    here = collect_episodes(env, random_policy, 4, seed=11)
    assert here.digest() == outs[0][0]
    assert load_batch(tmp_path / "run0.npz")[0] == here


# ---------------------------------------------------------------- files
SPACES = {"observation_space": gym.spaces.Box(np.float32(-1e3), np.float32(1e3), (2,), np.float32),
          "action_space": gym.spaces.Discrete(3)}  # fmt: skip


def save(b: Batch, path: Path, **kw) -> Path:
    return save_batch(b, path, **{"task_id": MC, "task_version": 0, "seed": 4, **SPACES, **kw})


@pytest.fixture
def small_batch() -> Batch:
    return episode(4).append(episode(3, terminal=False, seed=1)).append(episode(2, synthetic=True, seed=2))


def test_save_load_round_trip(tmp_path, small_batch):
    p = save(small_batch, tmp_path / "b.npz", extra={"policy": "random", "eps": 0.1})
    b, header = load_batch(p, expect_task_id=MC, expect_task_version=0)
    assert b == small_batch and b.digest() == small_batch.digest()
    assert header["task_id"] == MC and header["task_version"] == 0 and header["seed"] == 4
    assert header["format_version"] == data_io.FORMAT_VERSION and header["extra"] == {"policy": "random", "eps": 0.1}
    assert header["observation_space"]["shape"] == [2] and header["action_space"] == {"type": "Discrete", "n": 3,
                                                                                       "start": 0}  # fmt: skip
    assert header["package_version"] == brl_mujoco.__version__
    assert header["arrays"]["obs"]["sha256"] == hashlib.sha256(small_batch.obs.tobytes()).hexdigest()
    assert header["arrays"]["obs"]["shape"] == [9, 2] and header["n_episodes"] == 3
    assert read_header(p) == header
    assert data_io.space_from_json(header["observation_space"]) == SPACES["observation_space"]
    # Same content, same bytes: a dataset's file hash is reproducible.
    q = save(small_batch, tmp_path / "c.npz", extra={"policy": "random", "eps": 0.1})
    assert p.read_bytes() == q.read_bytes()
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*"))


def test_file_holds_no_pickles(tmp_path, small_batch):
    p = save(small_batch, tmp_path / "b.npz")
    with zipfile.ZipFile(p) as zf:
        assert sorted(zf.namelist()) == sorted(f"{k}.npy" for k in [*FIELDS, "header"])
        for name in zf.namelist():
            with zf.open(name) as f:
                version = np.lib.format.read_magic(f)
                read = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
                _, _, dtype = read[version](f)
            assert not dtype.hasobject, name
    # A real file whose obs entry is a pickle that would leave a mark if it were ever unpickled.
    mark = tmp_path / "unpickled"
    with zipfile.ZipFile(p) as src, zipfile.ZipFile(tmp_path / "pickled.npz", "w") as zf:
        for info in src.infolist():
            if info.filename != "obs.npy":
                zf.writestr(info, src.read(info))
        with zf.open("obs.npy", "w") as fh:
            np.lib.format.write_array(fh, np.array([_Mark(str(mark))] * 9, dtype=object), allow_pickle=True)
    with pytest.raises(BatchFileError, match="pickled.npz: (unreadable or corrupted.*allow_pickle|entry 'obs.npy')"):
        load_batch(tmp_path / "pickled.npz")
    assert not mark.exists()


class _Mark:
    """Unpickling it creates a file: the proof that a pickle ran."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_wrong_task_is_refused(tmp_path, small_batch):
    p = save(small_batch, tmp_path / "b.npz")
    with pytest.raises(
        BatchFileError, match=r"b.npz: collected on task 'brl/MountainCar-v0', expected 'brl/Pendulum-v0'"
    ):
        load_batch(p, expect_task_id="brl/Pendulum-v0")
    with pytest.raises(BatchFileError, match="version 0, expected version 1"):
        load_batch(p, expect_task_version=1)


@pytest.mark.parametrize("keep", [0, 10, 0.5, -1])
def test_truncated_file(tmp_path, small_batch, keep):
    p = save(small_batch, tmp_path / "b.npz")
    data = p.read_bytes()
    n = keep if isinstance(keep, int) and keep >= 0 else len(data) - 1 if keep == -1 else int(len(data) * keep)
    p.write_bytes(data[:n])
    with pytest.raises(BatchFileError, match=r"b\.npz: unreadable or corrupted") as info:
        load_batch(p)
    assert "\n" not in str(info.value)


def test_every_flipped_byte_is_caught_or_harmless(tmp_path):
    """Flip bytes of a file: loading raises BatchFileError or returns the very same batch, never anything else.

    A sample of positions over the whole file plus every byte of the zip directory at its end
    (every position would take long, mostly file writes).
    """
    b = episode(3)
    p = save(b, tmp_path / "b.npz")
    data = bytearray(p.read_bytes())
    sample = np.random.default_rng(0).choice(len(data), 400, replace=False).tolist()
    directory = list(range(len(data) - 300, len(data)))
    caught = {}
    for i in sample + directory:
        flipped = data.copy()
        flipped[i] ^= 0xFF
        p.write_bytes(flipped)
        try:
            got, _ = load_batch(p)
        except BatchFileError:
            caught[i] = True
        else:
            assert got == b, f"byte {i} changed the batch without an error"
    # Most flips over the whole file are caught; the rest hit zip bookkeeping that nothing
    # reads (local-header copies of sizes and times, zip64 extra fields, version fields).
    assert sum(caught.get(i, False) for i in sample) > 0.85 * len(sample)
    # A flip inside the obs data is caught (zip CRC, and the SHA-256 behind it).
    fresh = save(b, tmp_path / "c.npz").read_bytes()
    at = fresh.index(b.obs.tobytes())
    bad = bytearray(fresh)
    bad[at + 5] ^= 0x01
    (tmp_path / "c.npz").write_bytes(bad)
    with pytest.raises(BatchFileError, match=r"c\.npz: unreadable or corrupted \(BadZipFile: Bad CRC-32"):
        load_batch(tmp_path / "c.npz")


def _rewrite(path: Path, out: Path, change, reseal: bool = True) -> Path:
    """Rewrite a batch file's entries (valid zip and CRCs) after `change(entries, header)`.

    `reseal`: give the changed header a matching ``header_sha256`` (the SHA-256 of the header's
    JSON without that key, keys sorted), as a writer that knew the rule would.
    """
    with np.load(path, allow_pickle=False) as npz:
        entries = {k: npz[k] for k in npz.files}
    header = json.loads(str(entries.pop("header")))
    change(entries, header)
    if reseal and "header_sha256" in header:
        body = json.dumps({k: v for k, v in header.items() if k != "header_sha256"}, sort_keys=True, allow_nan=False)
        header["header_sha256"] = hashlib.sha256(body.encode()).hexdigest()
    entries.setdefault("header", np.array(json.dumps(header)))
    np.savez(out, **entries)
    return out


@pytest.mark.parametrize(
    ("change", "pattern"),
    [
        (lambda e, h: e.pop("step"), r"missing array\(s\) \['step'\]"),
        (lambda e, h: e.update(extra=np.zeros(2)), r"unexpected array\(s\) \['extra'\]"),
        (lambda e, h: e.update(cost=e["cost"].astype(np.float32)), "array 'cost' has dtype float32, expected float64"),
        (lambda e, h: e.update(cost=e["cost"][:-1]), r"array 'cost' is <f8 \[2\], but the header records <f8 \[3\]"),
        (lambda e, h: e.update(cost=e["cost"] + 1.0), "array 'cost' fails its SHA-256 check"),
        (lambda e, h: h.update(format_version=99), "written in batch format version 99, newer than this library's 1"),
        (lambda e, h: h.update(format="other"), "not a batch file"),
        (lambda e, h: h.pop("task_id"), "corrupted header \\(no 'task_id'\\)"),
        (lambda e, h: e.update(header=np.array([1, 2])), r"corrupted header \(header entry is a int64 array"),
    ],
)
def test_inconsistent_contents_are_refused(tmp_path, change, pattern):
    p = save(episode(3), tmp_path / "b.npz")
    out = _rewrite(p, tmp_path / "bad.npz", change)
    with pytest.raises(BatchFileError, match=r"bad\.npz: " + pattern):
        load_batch(out)


@pytest.mark.parametrize("change", [lambda h: h.update(seed=7), lambda h: h["extra"].update(episodes=5),
                                    lambda h: h.update(task_version=3), lambda h: h.pop("header_sha256")])  # fmt: skip
def test_an_edited_header_fails_its_checksum(tmp_path, change):
    p = save(episode(3), tmp_path / "b.npz", extra={"episodes": 1})
    assert "header_sha256" in read_header(p)
    out = _rewrite(p, tmp_path / "bad.npz", lambda e, h: change(h), reseal=False)
    with np.load(out, allow_pickle=False) as npz:
        sealed = "header_sha256" in json.loads(str(npz["header"]))
    if sealed:
        with pytest.raises(BatchFileError, match=r"bad\.npz: the header fails its SHA-256 check \(edited"):
            load_batch(out)
    else:  # a header without one is an older file's: it loads, and `require_header_checksum` refuses it
        assert load_batch(out)[0] == episode(3)
        with pytest.raises(BatchFileError, match=r"bad\.npz: the header has no header_sha256"):
            load_batch(out, require_header_checksum=True)


def test_broken_batch_with_good_checksums_is_refused(tmp_path):
    def break_steps(entries, header):
        entries["step"] = entries["step"][::-1].copy()
        header["arrays"]["step"]["sha256"] = hashlib.sha256(entries["step"].tobytes()).hexdigest()

    out = _rewrite(save(episode(3), tmp_path / "b.npz"), tmp_path / "bad.npz", break_steps)
    with pytest.raises(BatchFileError, match=r"bad\.npz: invalid batch \(Batch field 'step'"):
        load_batch(out)


def _with_bomb(path: Path, out: Path, name: str, megabytes: int) -> Path:
    """`path`'s entries with `name` (an extra entry, or one in place of a real one) a deflated .npy of
    `megabytes` MB of zeros: a file of well under 1 MB that inflates to `megabytes` MB."""
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as zf:
        for info in src.infolist():
            if info.filename != name:
                zf.writestr(info, src.read(info))
        n, info = megabytes * 2**20 // 8, zipfile.ZipInfo(name)
        info.compress_type = zipfile.ZIP_DEFLATED
        with zf.open(info, "w", force_zip64=True) as fh:
            np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (n,)})
            chunk = bytes(2**20)
            for _ in range(megabytes):
                fh.write(chunk)
    return out


@pytest.mark.parametrize("name", ["bomb.npy", "cost.npy", "header.npy"])
def test_a_zip_bomb_is_refused_before_it_inflates(tmp_path, name):
    """Entry names and sizes are checked from the zip directory, against the header, before anything inflates."""
    import tracemalloc

    p = save(episode(3), tmp_path / "b.npz")
    bomb = _with_bomb(p, tmp_path / "bomb.npz", name, 256)
    assert bomb.stat().st_size < 2**20
    patterns = {"bomb.npy": r"unexpected array\(s\) \['bomb'\]",
                "cost.npy": r"entry 'cost.npy' holds 268435\d\d\d bytes, but the header records a <f8 \[3\] array",
                "header.npy": r"not a batch file \(its header entry holds 268435\d\d\d bytes"}  # fmt: skip
    tracemalloc.start()
    try:
        with pytest.raises(BatchFileError, match=r"bomb\.npz: " + patterns[name]):
            load_batch(bomb)
        with pytest.raises(BatchFileError, match=r"bomb\.npz: "):
            read_header(bomb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20, f"{peak / 2**20:.0f} MB allocated to refuse a bomb"


def test_not_a_batch_file(tmp_path):
    np.save(tmp_path / "a.npy", np.zeros(3))
    with pytest.raises(BatchFileError, match="not an .npz archive"):
        load_batch(tmp_path / "a.npy")
    (tmp_path / "t.npz").write_text("hello")
    with pytest.raises(BatchFileError, match="t.npz: unreadable or corrupted"):
        load_batch(tmp_path / "t.npz")
    with pytest.raises(FileNotFoundError):
        load_batch(tmp_path / "missing.npz")


def test_write_is_atomic(tmp_path, small_batch, monkeypatch):
    p = save(episode(2), tmp_path / "b.npz")
    before = p.read_bytes()
    real = np.lib.format.write_array
    calls = []

    def dying(*args, **kwargs):  # the process "dies" after the first entries
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(np.lib.format, "write_array", dying)
    with pytest.raises(KeyboardInterrupt):
        save(small_batch, p)
    assert p.read_bytes() == before and sorted(x.name for x in tmp_path.iterdir()) == ["b.npz"]
    monkeypatch.setattr(np.lib.format, "write_array", real)
    save(small_batch, p)
    assert load_batch(p)[0] == small_batch


def test_save_validates_its_arguments(tmp_path, small_batch):
    with pytest.raises(TypeError, match="extra must be JSON-serialisable"):
        save(small_batch, tmp_path / "b.npz", extra={"f": np.zeros(2)})
    with pytest.raises(ValueError, match=r"observation_space has shape \[3\]"):
        save(small_batch, tmp_path / "b.npz", observation_space=gym.spaces.Box(-1, 1, (3,)))
    with pytest.raises(ValueError, match=r"actions lie in 0..2, outside action_space 0..1"):
        save(small_batch, tmp_path / "b.npz", action_space=gym.spaces.Discrete(2))
    with pytest.raises(TypeError, match="expected a Batch"):
        save(GOOD, tmp_path / "b.npz")
    assert not list(tmp_path.iterdir())
