"""brl_mujoco.datasets and `brl datasets build / list / verify`: tiny builds of one small task.

Every build here is a non-standard one (2 episodes per kind, a coarse expert grid, a cheap NFQ
for the replay run) of the pendulum, so the module runs in seconds; the standard sizes are the
same code with `SIZES`.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

import brl_mujoco
from brl_mujoco import datasets
from brl_mujoco.config import load_learner
from brl_mujoco.data.minari_io import load_minari

minari = pytest.importorskip("minari")
pytest.importorskip("h5py")

TASK = "brl/PendulumSwingup-v0"
IDS = [datasets.dataset_id(TASK, kind) for kind in datasets.KINDS]


def cheap_nfq():
    nfq = load_learner("nfq")
    return replace(nfq, regressor=replace(nfq.regressor, params={**nfq.regressor.params, "n_epochs": 5}),
                   iterations_per_episode=1)  # fmt: skip


def build(root: Path) -> dict:
    return datasets.build_datasets(root, [TASK], episodes=2, quick=True, learner=cheap_nfq(), command="test build")


@pytest.fixture(autouse=True)
def datasets_root_in_tmp(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "default-root"))


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Path, dict, Path, dict]:
    """The same build twice, into two roots: (root, manifest, root2, manifest2)."""
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    return a, build(a), b, build(b)


def dataset_files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted((root / "brl").rglob("*")) if p.is_file()}


def test_building_twice_gives_byte_identical_datasets_and_the_same_manifest_hashes(built):
    a, manifest, b, manifest2 = built
    assert sorted(manifest["datasets"]) == sorted(IDS)
    files = dataset_files(a)
    assert files == dataset_files(b) and len(files) >= 2 * len(IDS)
    strip = {"build_seconds", "built"}  # wall time and date, the only fields that differ
    entries = {k: {f: v for f, v in e.items() if f not in strip} for k, e in manifest["datasets"].items()}
    assert entries == {k: {f: v for f, v in e.items() if f not in strip} for k, e in manifest2["datasets"].items()}
    assert manifest["command"] == "test build" and len(manifest["git_commit"]) >= 7
    for ds, entry in manifest["datasets"].items():
        assert entry["task"] == TASK and not entry["standard"] and entry["files"], ds
        assert entry["command"] == "test build" and entry["git_commit"] == manifest["git_commit"]
        assert all(len(f["sha256"]) == 64 and f["bytes"] > 0 for f in entry["files"].values())


def test_minaris_loader_reads_every_dataset_and_recovers_the_environment(built, monkeypatch):
    root, manifest, _, _ = built
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    assert sorted(minari.list_local_datasets()) == sorted(IDS)  # the manifest at the root is no dataset to Minari
    for ds in IDS:
        dataset = minari.load_dataset(ds)
        entry = manifest["datasets"][ds]
        assert (dataset.total_episodes, dataset.total_steps) == (entry["episodes"], entry["steps"])
        env = dataset.recover_environment()
        assert env.spec.id == TASK
        env.close()
    _, header = load_minari(datasets.dataset_id(TASK, "expert"), data_path=root)
    assert header["extra"]["kind"] == "expert" and header["seed"] == manifest["datasets"][IDS[2]]["seed"]
    assert manifest["datasets"][IDS[2]]["behaviour_score"] > manifest["datasets"][IDS[0]]["behaviour_score"] == 0.0
    replay, _ = load_minari(datasets.dataset_id(TASK, "replay"), data_path=root)
    assert replay.n_episodes == 2 and len(manifest["datasets"][IDS[3]]["run_scores"]) == 2


def test_verify_passes_then_names_a_corrupted_and_a_missing_file(built, tmp_path, brl_in_process):
    source, _, _, _ = built
    root = tmp_path / "root"
    shutil.copytree(source, root)
    code, out, err = brl_in_process("datasets", "verify", "--out", root)
    assert code == 0, err
    assert json.loads(out) == {"root": str(root.resolve()), "datasets": 4, "problems": 0}
    corrupted = root / IDS[1] / "data" / "main_data.hdf5"
    data = bytearray(corrupted.read_bytes())
    data[len(data) // 2] ^= 0xFF
    corrupted.write_bytes(bytes(data))
    missing = root / IDS[0] / "data" / "metadata.json"
    missing.unlink()
    code, out, err = brl_in_process("datasets", "verify", "--data-path", root)
    assert code == 1 and json.loads(out)["problems"] == 2
    lines = err.strip().splitlines()
    assert any(str(missing.resolve()) in line and "missing" in line for line in lines)
    assert any(str(corrupted.resolve()) in line and "SHA-256 differs" in line for line in lines)


def test_the_published_catalogue_records_a_build_and_renders_with_its_verification(built, tmp_path):
    """benchmarks/datasets.py --skip-build: the manifest's datasets, verify's verdict and the ids not built."""
    import importlib.util

    from brl_mujoco.report import RENDERERS

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "datasets.py"
    module_spec = importlib.util.spec_from_file_location("datasets_benchmark", script)
    bench = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(bench)
    root = tmp_path / "root"
    shutil.copytree(built[0], root)
    figures = bench.catalogue(root, 1.5, datasets.verify_datasets(root))
    manifest = built[1]
    assert sorted(figures["datasets"]) == sorted(IDS) and figures["problems"] == []
    assert figures["datasets"][IDS[2]]["files"] == manifest["datasets"][IDS[2]]["files"]
    assert f"{TASK} expert" not in figures["missing"] and "brl/MountainCar-v0 random" in figures["missing"]
    record = {"command": "python benchmarks/datasets.py", "git_commit": "0" * 40, "date": "2026-12-25",
              "machine": {"cpus": 2}, **figures}  # fmt: skip
    page = "\n".join(RENDERERS["datasets"](record))
    sha = manifest["datasets"][IDS[2]]["files"]["data/main_data.hdf5"]["sha256"][:16]
    assert f"| `{IDS[2]}` | 2 |" in page and f"`{sha}`" in page and "verify found no problem" in page
    assert "Missing: brl/CartPoleBalance-v0 expert" in page
    (root / IDS[0] / "data" / "metadata.json").unlink()
    figures = bench.catalogue(root, 1.5, datasets.verify_datasets(root))
    assert "verify found 1 problem(s)" in "\n".join(RENDERERS["datasets"]({**record, **figures}))


def test_list_prints_the_manifests_datasets(built, brl_in_process):
    root, _, _, _ = built
    code, out, err = brl_in_process("datasets", "list", "--out", root)
    assert code == 0, err
    rows = json.loads(out)
    assert [r["dataset"] for r in rows] == sorted(IDS)
    assert {r["kind"] for r in rows} == set(datasets.KINDS) and all(r["megabytes"] > 0 for r in rows)


@pytest.mark.parametrize(("argv", "needle"), [
    (["datasets", "frob"], "unknown action 'frob'; allowed: build, list, verify"),
    (["datasets", "build", "--tasks", "Nope", "--out", "{root}"], "unknown task 'Nope'"),
    (["datasets", "list", "--tasks", "MountainCar", "--out", "{root}"], "options of `brl datasets build`"),
    (["datasets", "verify", "--out", "{root}"], "no datasets manifest"),
    (["datasets", "list", "--out", "{root}"], "no datasets manifest"),
])  # fmt: skip
def test_bad_input_is_one_line_exit_2_and_builds_nothing(argv, needle, tmp_path, brl_in_process):
    root = tmp_path / "empty"
    code, out, err = brl_in_process(*[a.format(root=root) for a in argv])
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1, (code, out, err)
    assert err.startswith("brl datasets: error: ") and needle in err, err
    assert not root.exists() or not any(root.iterdir())


def test_dataset_ids_and_task_ids():
    assert datasets.dataset_id("brl/MountainCarStochastic-v0", "medium") == "brl/mountaincarstochastic-medium-v0"
    assert datasets.task_ids(["MountainCar"]) == ["brl/MountainCar-v0", "brl/MountainCarStochastic-v0"]
    assert datasets.task_ids(["brl/MountainCar-v0"]) == ["brl/MountainCar-v0"]
    assert len(datasets.task_ids()) == len(brl_mujoco.list_tasks())
    with pytest.raises(datasets.DatasetError, match="unknown dataset kind 'big'"):
        datasets.dataset_id(TASK, "big")


def test_the_published_catalogue_is_a_whole_standard_build_and_the_offline_rows_read_its_files():
    """benchmarks/results/datasets.json: every id and kind at its standard size, verified; offline.json's
    rows that name their dataset file's SHA-256 name the catalogue's (a row measured on other bytes fails)."""
    results = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
    published = json.loads((results / "datasets.json").read_text())
    assert published["problems"] == [] and published["missing"] == []
    entries = published["datasets"]
    assert sorted(entries) == sorted(datasets.dataset_id(t, k) for t in datasets.task_ids(None) for k in datasets.KINDS)
    for ds, e in entries.items():
        name = brl_mujoco.get_spec(e["task"]).name
        assert e["standard"] and e["episodes"] == datasets.SIZES[name][e["kind"]], ds
    offline = json.loads((results / "offline.json").read_text())
    named = [row for row in offline["rows"] if "sha256" in row]
    for row in named:
        assert row["sha256"] == entries[row["dataset"]]["files"]["data/main_data.hdf5"]["sha256"], row["dataset"]
