"""brl_mujoco.data.minari_io: Batch -> Minari dataset -> Batch, and Minari's own loader."""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import pytest

import brl_mujoco  # noqa: F401  (registers the ids)
from brl_mujoco.data import Batch, collect_episodes
from brl_mujoco.data.minari_io import export_minari, load_minari

minari = pytest.importorskip("minari")
pytest.importorskip("h5py")  # Minari's HDF5 storage

ENV = "brl/CartPoleBalance-v0"


def random_policy(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 2, len(obs))


@pytest.fixture(scope="module")
def batch() -> Batch:
    """Real episodes that end in X- (terminal), a time-limited one, a synthetic one, gaps in the ids."""
    env = gym.make(ENV)
    collected = collect_episodes(env, random_policy, 4, seed=3)
    env.close()
    assert collected.terminal.sum() >= 2
    rng = np.random.default_rng(0)
    cut = Batch.from_episode(rng.uniform(-0.1, 0.1, (8, 4)), rng.integers(0, 2, 7), rng.uniform(0, 0.01, 7),
                             truncated=True)  # fmt: skip
    model = Batch.from_episode(rng.uniform(-0.1, 0.1, (6, 4)), rng.integers(0, 2, 5), rng.uniform(0, 0.01, 5),
                               terminal=True, synthetic=True)  # fmt: skip
    full = collected.append(cut).append(model)
    return full.select_episodes([0, 2, 3, 4, 5])  # ids 0, 2, 3, 4, 5: not 0..N-1


def test_export_then_load_gives_the_identical_batch(batch, tmp_path):
    assert batch.truncated.sum() == 1 and batch.n_synthetic == 5 and batch.episode_id[-1] == 5
    dataset = export_minari(batch, "brl/cartpole-random-v0", ENV, data_path=tmp_path, author="tests")
    assert dataset.total_episodes == batch.n_episodes and dataset.total_steps == len(batch)
    loaded, header = load_minari("brl/cartpole-random-v0", data_path=tmp_path)
    assert loaded == batch  # every field: values, dtypes, shapes (episode ids and synthetic flags too)
    assert loaded.digest() == batch.digest()
    assert header["task_id"] == ENV and header["task_version"] == 0 and header["n_transitions"] == len(batch)
    assert header["action_space"] == {"type": "Discrete", "n": 2, "start": 0}
    again, _ = load_minari(dataset)  # a MinariDataset object works as well as an id
    assert again == batch


def test_minaris_own_loader_reads_the_export_and_recovers_our_env(batch, tmp_path, monkeypatch):
    export_minari(batch, "brl/cartpole-check-v0", ENV, data_path=tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert "brl/cartpole-check-v0" in minari.list_local_datasets()
    dataset = minari.load_dataset("brl/cartpole-check-v0")
    assert dataset.env_spec.id == ENV and dataset.env_spec.kwargs == {"task": "CartPoleBalance", "stochastic": False}
    episodes = list(dataset.iterate_episodes())
    starts, stops = batch.episode_bounds()
    for ep, a, b in zip(episodes, starts, stops):
        # N + 1 observations: the episode's obs rows, then its last next_obs.
        np.testing.assert_array_equal(ep.observations[:-1], batch.obs[a:b])
        np.testing.assert_array_equal(ep.observations[1:], batch.next_obs[a:b])
        np.testing.assert_array_equal(ep.rewards, -batch.cost[a:b])
        np.testing.assert_array_equal(ep.actions, batch.action[a:b])
        np.testing.assert_array_equal(ep.terminations, batch.terminal[a:b])
        np.testing.assert_array_equal(ep.truncations, batch.truncated[a:b])
    assert sum(bool(ep.truncations[-1]) for ep in episodes) == 1
    assert sum(bool(ep.terminations[-1]) for ep in episodes) == batch.n_episodes - 1
    env = dataset.recover_environment()
    try:
        assert env.spec.id == ENV and type(env.unwrapped).__name__ == "BrlEnv"
        obs, _ = env.reset(seed=0)
        assert obs.shape == (4,) and env.action_space == dataset.action_space
    finally:
        env.close()


def test_load_a_dataset_written_without_our_metadata(tmp_path, monkeypatch):
    """Another tool's dataset: ids 0..N-1, nothing synthetic, truncation dropped where terminal."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    rng = np.random.default_rng(1)
    buffers = [
        EpisodeBuffer(observations=rng.normal(size=(t + 1, 4)).astype(np.float32), actions=rng.integers(0, 2, t),
                      rewards=rng.normal(size=t), terminations=[False] * (t - 1) + [term],
                      truncations=[False] * (t - 1) + [trunc])
        for t, term, trunc in ((3, True, True), (5, False, True), (2, False, False))
    ]  # fmt: skip
    with pytest.warns(UserWarning):  # minari's own nagging about missing metadata
        minari.create_dataset_from_buffers("other/tool-v1", buffers, env=ENV)
    loaded, header = load_minari("other/tool-v1")
    assert loaded.episode_id.tolist() == [0] * 3 + [1] * 5 + [2] * 2
    assert loaded.terminal.tolist() == [False, False, True] + [False] * 7
    assert loaded.truncated.tolist() == [False] * 7 + [True] + [False] * 2  # the first: terminal wins
    assert not loaded.synthetic.any()
    np.testing.assert_array_equal(loaded.cost, -np.concatenate([b.rewards for b in buffers]))
    assert header["dataset_id"] == "other/tool-v1"


def test_export_errors(batch, tmp_path):
    with pytest.raises(ValueError, match="dataset_id must look like"):
        export_minari(batch, "no-version", ENV, data_path=tmp_path)
    with pytest.raises(ValueError, match="unknown environment id 'brl/Nope-v0'"):
        export_minari(batch, "brl/x-v0", "brl/Nope-v0", data_path=tmp_path)
    with pytest.raises(ValueError, match="the batch has 4 observation features"):
        export_minari(batch, "brl/x-v0", "brl/MountainCar-v0", data_path=tmp_path)
    with pytest.raises(TypeError, match="expected a Batch"):
        export_minari(batch.arrays(), "brl/x-v0", ENV, data_path=tmp_path)
    export_minari(batch, "brl/x-v0", ENV, data_path=tmp_path)
    with pytest.raises(ValueError, match="already exists"):
        export_minari(batch, "brl/x-v0", ENV, data_path=tmp_path)
    with pytest.raises(FileNotFoundError):
        load_minari("brl/missing-v0", data_path=tmp_path)


def test_missing_minari_is_a_clear_import_error(batch, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "minari", None)  # import minari now raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'brl_mujoco\[minari\]'"):
        export_minari(batch, "brl/x-v0", ENV, data_path=tmp_path)
