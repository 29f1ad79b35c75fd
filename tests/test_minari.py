"""brl_mujoco.data.minari_io and `brl export` / `brl import`: Batch -> Minari dataset -> Batch.

Every dataset lives under a pytest folder: an autouse fixture points MINARI_DATASETS_PATH there,
so nothing reads or writes the user's ~/.minari.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import brl_mujoco  # noqa: F401  (registers the ids)
from brl_mujoco.cli import main
from brl_mujoco.data import Batch, collect_episodes, load_batch
from brl_mujoco.data.minari_io import export_minari, load_minari

minari = pytest.importorskip("minari")
pytest.importorskip("h5py")  # Minari's HDF5 storage

ENV = "brl/CartPoleBalance-v0"
RUN_TASK = "brl/PendulumSwingup-v0"
RUN_DATASET = "brl/pendulum-run-v0"


@pytest.fixture(autouse=True)
def datasets_root_in_tmp(tmp_path, monkeypatch):
    """Minari's default root for the test: a fresh folder, never ~/.minari."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "default-root"))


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
    for bad in ("no-version", "a//b-v0", "x/y-v0", "../up-v0"):
        with pytest.raises(ValueError, match=r"not a valid dataset id: .*\(namespace/\)name-vN"):
            export_minari(batch, bad, ENV, data_path=tmp_path)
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
    with pytest.raises(ValueError, match=r"'brl/x-v0' was collected on environment 'brl/CartPoleBalance-v0'; "
                                         r"expected one of \['brl/MountainCar-v0'\]"):  # fmt: skip
        load_minari("brl/x-v0", data_path=tmp_path, expect_task_ids=["brl/MountainCar-v0"])


def test_missing_minari_is_a_clear_import_error(batch, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "minari", None)  # import minari now raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'brl_mujoco\[minari\]'"):
        export_minari(batch, "brl/x-v0", ENV, data_path=tmp_path)


# -- `brl export` and `brl import` on a real run ---------------------------------------------------
def files(*folders: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for f in folders if f.exists() for p in sorted(f.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def datasets(pendulum_run, tmp_path_factory) -> tuple[Path, dict]:
    """A datasets root holding `brl export RUN --minari RUN_DATASET`'s dataset and a CartPole-v1 one; the JSON printed."""
    root = tmp_path_factory.mktemp("datasets")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MINARI_DATASETS_PATH", str(tmp_path_factory.mktemp("unused-root")))
        printed = io.StringIO()
        with pytest.raises(SystemExit) as exit_, contextlib.redirect_stdout(printed):
            main(["export", str(pendulum_run), "--minari", RUN_DATASET, "--data-path", str(root)])
        assert exit_.value.code == 0
        from minari.data_collector.episode_buffer import EpisodeBuffer

        mp.setenv("MINARI_DATASETS_PATH", str(root))
        rng = np.random.default_rng(0)
        foreign = EpisodeBuffer(observations=rng.normal(size=(4, 4)).astype(np.float32), actions=[0, 1, 0],
                                rewards=[1.0, 1.0, 1.0], terminations=[False, False, True], truncations=[False] * 3)  # fmt: skip
        with pytest.warns(UserWarning):  # minari's own nagging about missing metadata
            minari.create_dataset_from_buffers("other/cartpole-v0", [foreign], env="CartPole-v1")
    return root, json.loads(printed.getvalue())


def test_brl_export_gives_a_dataset_minaris_loader_reads_as_the_runs_batch(pendulum_run, datasets, monkeypatch):
    root, summary = datasets
    batch, _ = load_batch(pendulum_run / "batch.npz")
    assert summary == {"dataset": RUN_DATASET, "path": str(root.resolve() / RUN_DATASET), "task": RUN_TASK,
                       "episodes": batch.n_episodes, "steps": len(batch)}  # fmt: skip
    assert not [p for p in root.rglob(".*")], "a staging folder was left behind"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    assert RUN_DATASET in minari.list_local_datasets()
    dataset = minari.load_dataset(RUN_DATASET)
    assert dataset.total_steps == len(batch) > 0
    starts, stops = batch.episode_bounds()
    episodes = list(dataset.iterate_episodes())
    assert len(episodes) == batch.n_episodes == len(starts)
    for ep, a, b in zip(episodes, starts, stops):
        np.testing.assert_array_equal(ep.observations, np.concatenate([batch.obs[a:b], batch.next_obs[b - 1 : b]]))
        np.testing.assert_array_equal(ep.actions, batch.action[a:b])
        np.testing.assert_array_equal(ep.rewards, -batch.cost[a:b])
        np.testing.assert_array_equal(ep.terminations, batch.terminal[a:b])
        np.testing.assert_array_equal(ep.truncations, batch.truncated[a:b])
    env = dataset.recover_environment()
    try:
        assert env.spec.id == RUN_TASK and type(env.unwrapped).__name__ == "BrlEnv"
        assert env.observation_space == dataset.observation_space and env.action_space == dataset.action_space
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
    finally:
        env.close()


def test_brl_import_of_the_export_gives_back_the_runs_batch_file(pendulum_run, datasets, tmp_path, monkeypatch, brl_in_process):
    root, _ = datasets
    out = tmp_path / "imported.npz"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))  # no --data-path: the variable picks the root
    code, stdout, err = brl_in_process("import", RUN_DATASET, "--out", out)
    assert code == 0, err
    batch, header = load_batch(out, expect_task_id=RUN_TASK, require_header_checksum=True)
    run_batch, run_header = load_batch(pendulum_run / "batch.npz")
    assert batch == run_batch  # every array: values, dtypes, shapes, episode ids
    assert json.loads(stdout) == {"file": str(out), "dataset": RUN_DATASET, "task": RUN_TASK,
                                  "episodes": run_batch.n_episodes, "transitions": len(run_batch)}  # fmt: skip
    assert header["seed"] == run_header["seed"] == 3 and header["extra"] == run_header["extra"]
    assert out.read_bytes() == (pendulum_run / "batch.npz").read_bytes()  # one format: the very same file


def test_brl_import_of_another_tools_dataset_of_our_env(tmp_path, brl_in_process):
    from minari.data_collector.episode_buffer import EpisodeBuffer

    root = tmp_path / "root"
    rng = np.random.default_rng(2)
    buffers = [EpisodeBuffer(observations=rng.uniform(-0.5, 0.5, (t + 1, 2)).astype(np.float32),
                             actions=rng.integers(0, 2, t), rewards=-rng.uniform(0, 1, t),
                             terminations=[False] * t, truncations=[False] * (t - 1) + [True]) for t in (3, 4)]  # fmt: skip
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MINARI_DATASETS_PATH", str(root))
        with pytest.warns(UserWarning):  # minari's own nagging about missing metadata
            minari.create_dataset_from_buffers("tool/pendulum-v2", buffers, env=RUN_TASK)
    code, stdout, err = brl_in_process("import", "tool/pendulum-v2", "--out", tmp_path / "b.npz", "--data-path", root)
    assert code == 0, err
    batch, header = load_batch(tmp_path / "b.npz", expect_task_id=RUN_TASK)
    assert header["seed"] is None and header["extra"] == {"minari_dataset": "tool/pendulum-v2"}
    assert batch.episode_id.tolist() == [0] * 3 + [1] * 4 and batch.truncated.sum() == 2
    np.testing.assert_array_equal(batch.cost, -np.concatenate([b.rewards for b in buffers]))
    assert json.loads(stdout)["transitions"] == 7


def test_brl_export_force_replaces_an_existing_dataset(pendulum_run, tmp_path, brl_in_process):
    root = tmp_path / "root"
    old = Batch.from_episode(np.zeros((3, 2), np.float32), np.array([0, 1]), np.array([0.5, 0.5]), terminal=True)
    export_minari(old, RUN_DATASET, RUN_TASK, data_path=root)
    code, _, err = brl_in_process("export", pendulum_run, "--minari", RUN_DATASET, "--data-path", root, "--force")
    assert code == 0, err
    replaced, _ = load_minari(RUN_DATASET, data_path=root)
    assert replaced == load_batch(pendulum_run / "batch.npz")[0]
    assert not [p for p in root.rglob(".*")], "the old dataset or a staging folder was left behind"


RULE = "(namespace/)name-vN"
ERRORS = {  # argv after `brl` ({run}, {root}, {existing}, {new} filled in), needles the one error line must hold
    "export-name-without-version": (["export", "{run}", "--minari", "mountaincar", "--data-path", "{root}"],
                                    [RULE, "'mountaincar'"]),
    "export-empty-namespace-part": (["export", "{run}", "--minari", "brl//mc-v0", "--data-path", "{root}"], [RULE]),
    "export-existing-dataset": (["export", "{run}", "--minari", RUN_DATASET, "--data-path", "{root}"],
                                ["already exists", "--force"]),
    "export-missing-run": (["export", "{run}-missing", "--minari", "brl/new-v0", "--data-path", "{root}"],
                           ["is not a run directory"]),
    "import-bad-name": (["import", "bad name-v0", "--out", "{new}", "--data-path", "{root}"], [RULE]),
    "import-unknown-dataset": (["import", "brl/missing-v0", "--out", "{new}", "--data-path", "{root}"],
                               ["no Minari dataset 'brl/missing-v0'", "--data-path"]),
    "import-foreign-env": (["import", "other/cartpole-v0", "--out", "{new}", "--data-path", "{root}"],
                           ["'CartPole-v1'", "expected one of", "'brl/MountainCar-v0'", "'brl/RobotRotate-v0'"]),
    "import-existing-out": (["import", RUN_DATASET, "--out", "{existing}", "--data-path", "{root}"],
                            ["already exists", "--force"]),
    "import-out-not-npz": (["import", RUN_DATASET, "--out", "{new}.txt", "--data-path", "{root}"],
                           ["must end in .npz"]),
}  # fmt: skip


@pytest.mark.parametrize(("argv", "needles"), list(ERRORS.values()), ids=list(ERRORS))
def test_bad_input_is_one_line_exit_2_and_nothing_written(argv, needles, pendulum_run, datasets, tmp_path, brl_in_process):
    root, _ = datasets
    existing = tmp_path / "existing.npz"
    existing.write_bytes(b"keep me")
    new = tmp_path / "new.npz"
    before = files(root, tmp_path, pendulum_run)
    names = {"run": pendulum_run, "root": root, "existing": existing, "new": new}
    code, stdout, err = brl_in_process(*[a.format(**names) for a in argv])
    lines = err.strip().splitlines()
    assert code == 2 and stdout == "", (code, stdout, err)
    assert len(lines) == 1 and lines[0].startswith(f"brl {argv[0]}: error: "), err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert files(root, tmp_path, pendulum_run) == before  # nothing written, nothing replaced
    assert not new.exists() and not (tmp_path / "new.npz.txt").exists()


def test_brl_export_without_minari_names_the_install(pendulum_run, tmp_path, monkeypatch, brl_in_process):
    monkeypatch.setitem(sys.modules, "minari", None)  # import minari now raises ImportError
    code, _, err = brl_in_process("export", pendulum_run, "--minari", "brl/x-v0", "--data-path", tmp_path / "root")
    assert code == 2 and err.count("\n") == 1 and "pip install 'brl_mujoco[minari]'" in err
    assert not (tmp_path / "root" / "brl").exists()
