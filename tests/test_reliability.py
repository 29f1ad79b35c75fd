"""Run directories under hostile conditions: full and read-only disks, symlinks, edited files, two writers.

Every case is a real ``brl`` command in a subprocess (in parallel where they are independent) on
copies of two tiny runs the module fixture trains: ``full`` (finished) and ``partial`` (stopped
with SIGINT after its first episode, so a resume has work to do). A bad case must end in one
``brl <command>: error: ...`` line with exit status 2 and leave every file as it was. A full
disk is a small tmpfs where this machine can mount one (root), and is always also injected: the
command runs with ``os.fsync`` raising ENOSPC at its N-th save in the run directory.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from brl_mujoco.metrics_file import read_metrics_csv

BRL = [sys.executable, "-m", "brl_mujoco.cli"]
TASK = "brl/PendulumSwingup-v0"
TINY = [TASK, "--learner", "nfq", "--episodes", "2", "--seed", "0", "--record-every", "2",
        "--set", "learner.regressor.n_epochs=20"]  # fmt: skip
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}

# `brl` with os.fsync failing (errno BRL_TEST_ERRNO) from the BRL_TEST_FAIL_AT-th fsync of a file under
# BRL_TEST_UNDER on: how a full disk shows when a write's blocks are allocated at the flush.
INJECTED = """
import errno, os, sys
under, at, code = os.environ["BRL_TEST_UNDER"], int(os.environ["BRL_TEST_FAIL_AT"]), os.environ["BRL_TEST_ERRNO"]
real, seen = os.fsync, [0]
def fsync(fd):
    target = os.readlink(f"/proc/self/fd/{fd}")
    if target.startswith(under) and not os.path.isdir(target):
        seen[0] += 1
        if seen[0] >= at:
            number = getattr(errno, code)
            raise OSError(number, os.strerror(number))
    return real(fd)
os.fsync = fsync
from brl_mujoco.cli import main
main(sys.argv[1:])
"""


def start(*args: str | Path, inject: dict[str, str] | None = None) -> subprocess.Popen[str]:
    command = [sys.executable, "-c", INJECTED] if inject else BRL
    return subprocess.Popen([*command, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**ENV, **(inject or {})})  # fmt: skip


def finish(proc: subprocess.Popen[str], timeout: float = 180) -> tuple[int, str, str]:
    stdout, stderr = proc.communicate(timeout=timeout)
    return proc.returncode, stdout, stderr


def brl(*args: str | Path, inject: dict[str, str] | None = None) -> tuple[int, str, str]:
    return finish(start(*args, inject=inject))


def assert_one_line_error(command: str, result: tuple[int, str, str], *needles: str) -> None:
    rc, _, stderr = result
    # Off a terminal `brl train` prints a line per finished episode; the error is the one line after them.
    lines = [line for line in stderr.strip().splitlines() if not re.match(r"episode \d+/\d+  ", line)]
    assert rc == 2, (rc, stderr)
    assert len(lines) == 1 and lines[0].startswith(f"brl {command}: error: "), stderr
    for needle in needles:
        assert needle in stderr, (needle, stderr)


def files(folder: Path) -> dict[Path, bytes]:
    """The saved files under `folder` (the lock file, which a `brl train` rewrites with its PID, aside)."""
    return {p: p.read_bytes() for p in folder.rglob("*") if p.is_file() and not p.is_symlink() and p.name != ".lock"}


def learning_columns(run: Path) -> list[dict[str, float]]:
    return [{k: v for k, v in row.items() if k != "wall_seconds"} for row in read_metrics_csv(run / "metrics.csv")]


def saved_episodes(run: Path) -> int:
    try:
        return json.loads((run / "checkpoint" / "state.json").read_text())["episodes"]
    except (OSError, ValueError, KeyError):
        return 0


def verify_all(run: Path) -> list[str]:
    """The recordings of `run`, each verified by `rerun rrd verify`."""
    from brl_mujoco.record import verify_recording

    names = []
    for path in sorted((run / "recordings").glob("*.rrd")):
        verify_recording(path)
        names.append(path.name)
    return names


def no_temporaries(run: Path) -> bool:
    return not [p for p in run.rglob("*") if p.name.startswith(".tmp-") or p.name.endswith(".tmp")]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("reliability")
    full, partial = root / "full", root / "partial"
    procs = {"full": start("train", *TINY, "--out", full), "partial": start("train", *TINY, "--out", partial)}
    deadline = time.monotonic() + 120
    while saved_episodes(partial) < 1:
        assert procs["partial"].poll() is None, procs["partial"].communicate()
        assert time.monotonic() < deadline, "no checkpoint within 120 s"
        time.sleep(0.05)
    procs["partial"].send_signal(signal.SIGINT)
    out = {name: finish(p) for name, p in procs.items()}
    assert out["full"][0] == 0, out["full"]
    assert out["partial"][0] == 130 and saved_episodes(partial) == 1, out["partial"]
    return {"full": full, "partial": partial, "root": root}


def copy_run(runs, name: str, to: Path) -> Path:
    shutil.copytree(runs[name], to, symlinks=True)
    return to


# -- mounts ------------------------------------------------------------------------------------------
@contextlib.contextmanager
def tmpfs(path: Path, size_kib: int) -> Iterator[Path]:
    """A tmpfs of `size_kib` KiB at `path` (skips the test where mounting is not allowed)."""
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(path)],
                          capture_output=True, text=True, check=False)  # fmt: skip
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip()}); the injected-ENOSPC test covers a full disk")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True, check=False)


def remount(path: Path, options: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{options}", str(path)], check=True, capture_output=True)


def used_kib(folder: Path) -> int:
    return sum(-(-p.stat().st_size // 4096) * 4 for p in folder.rglob("*") if p.is_file()) + 64


# -- 1. a full disk ----------------------------------------------------------------------------------
def test_a_recording_whose_flush_failed_is_never_moved_into_place(runs, tmp_path, monkeypatch):
    """Rerun only logs a failed final flush; the recording is verified before it replaces anything."""
    from brl_mujoco.data import load_batch
    from brl_mujoco.record import RolloutRecorder, verify_recording
    from brl_mujoco.replay import record_policy, record_training_episode
    from brl_mujoco.rundir import RunDir

    run = RunDir(copy_run(runs, "full", tmp_path / "run"))
    config, exp, _ = run.load_best_policy()
    batch = load_batch(run.batch_path)[0]
    close = RolloutRecorder.close

    def close_then_lose_the_footer(self):  # what a disk that filled up during the final flush leaves
        close(self)
        with open(self.path, "rb+") as fh:
            fh.truncate(self.path.stat().st_size - 100)

    monkeypatch.setattr(RolloutRecorder, "close", close_then_lose_the_footer)
    targets = [run.best_recording, run.recordings_dir / "episode-0002.rrd"]
    before = {p: p.read_bytes() for p in targets}
    try:
        with pytest.raises(OSError, match="best-policy.rrd"):
            record_policy(config, exp.fqi, run.best_recording)
        with pytest.raises(OSError, match="episode-0002.rrd"):
            record_training_episode(config, batch, 2, targets[1])
    finally:
        exp.close()
    assert {p: p.read_bytes() for p in targets} == before and no_temporaries(run.path)
    for p in targets:
        verify_recording(p)


def test_resume_rerecords_recordings_that_fail_verification(runs, tmp_path):
    run = copy_run(runs, "full", tmp_path / "run")
    episode = run / "recordings" / "episode-0002.rrd"
    episode.write_bytes(episode.read_bytes()[:-100])  # a truncated recording, committed by an older version
    rc, _, stderr = brl("train", "--resume", run)
    assert rc == 0, stderr
    assert verify_all(run) == ["best-policy.rrd", "episode-0002.rrd"]
    from brl_mujoco.record import summarize_recording

    assert summarize_recording(episode) == summarize_recording(runs["full"] / "recordings" / "episode-0002.rrd")


def test_an_injected_enospc_at_any_save_is_one_line_and_the_run_resumes(runs, tmp_path):
    """ENOSPC at the N-th file saved: a run of TINY saves 21 (3 creating it, 9 and 6 after its two episodes,
    episode 2's recording, the best policy's, metrics.csv); N = 1 its first state, 7 episode 1's state, 9
    its learning curve, 10 its learning-curve recording, 19 episode 2's recording, 20 the best policy's
    recording."""
    points = (1, 7, 9, 10, 19, 20)
    paths = {n: tmp_path / f"fail-at-{n}" for n in points}
    procs = {n: start("train", *TINY, "--out", path, inject={"BRL_TEST_UNDER": str(path), "BRL_TEST_FAIL_AT": str(n),
                                                             "BRL_TEST_ERRNO": "ENOSPC"})
             for n, path in paths.items()}  # fmt: skip
    failed = {n: finish(p) for n, p in procs.items()}
    for n, result in failed.items():
        assert_one_line_error("train", result, "No space left on device")
        assert no_temporaries(paths[n]), n
        verify_all(paths[n])  # whatever recording was committed is whole
    resumable = [n for n in points if (paths[n] / "config.json").is_file()]
    assert resumable and resumable[-1] == points[-1]
    resumed = {n: start("train", "--resume", paths[n]) for n in resumable}
    for n, proc in resumed.items():
        rc, _, stderr = finish(proc)
        assert rc == 0, (n, stderr)
        assert learning_columns(paths[n]) == learning_columns(runs["full"]), n
        assert verify_all(paths[n]) == ["best-policy.rrd", "episode-0002.rrd"], n
    for n in set(points) - set(resumable):  # failed while creating it: nothing half made is left
        assert not paths[n].exists() or not any(paths[n].iterdir()), n


def test_replay_on_a_full_disk_keeps_the_good_recording(runs, tmp_path):
    size = used_kib(runs["full"]) + 60  # room for less than one more best-policy recording
    with tmpfs(tmp_path / "disk", size) as disk:
        run = copy_run(runs, "full", disk / "run")
        before = files(run)
        result = brl("replay", run, "--best")
        assert_one_line_error("replay", result, "best-policy.rrd", "No space left on device")
        assert files(run) == before and no_temporaries(run)
        verify_all(run)


def test_training_into_a_full_disk_fails_in_one_line_and_resumes_when_there_is_room(runs, tmp_path):
    sizes = (96, 320)
    with contextlib.ExitStack() as stack:
        disks = {kib: stack.enter_context(tmpfs(tmp_path / f"disk-{kib}", kib)) for kib in sizes}
        procs = {kib: start("train", *TINY, "--out", disk / "run") for kib, disk in disks.items()}
        for kib, proc in procs.items():
            run = disks[kib] / "run"
            assert_one_line_error("train", finish(proc), "No space left on device")
            assert no_temporaries(run), kib
            verify_all(run)  # no truncated recording was committed
            remount(disks[kib], "size=16m")
        resumed = {kib: start("train", "--resume", disks[kib] / "run") for kib in sizes}
        for kib, proc in resumed.items():
            run = disks[kib] / "run"
            rc, _, stderr = finish(proc)
            assert rc == 0, (kib, stderr)
            assert learning_columns(run) == learning_columns(runs["full"]), kib
            assert verify_all(run) == ["best-policy.rrd", "episode-0002.rrd"], kib


# -- 5. a read-only disk -----------------------------------------------------------------------------
def test_a_read_only_disk_is_one_line_in_every_command(runs, tmp_path):
    with tmpfs(tmp_path / "disk", used_kib(runs["full"]) + 2048) as disk:
        run = copy_run(runs, "partial", disk / "run")
        remount(disk, "ro")
        before = files(run)
        cases = {
            "train": (["train", *TINY, "--out", disk / "new"], "Read-only file system"),
            "resume": (["train", "--resume", run], "Read-only file system"),
            "replay": (["replay", run, "--episode", "1"], "Read-only file system"),
            "replay-out": (["replay", runs["full"], "--best", "--out", disk / "best.rrd"], "Read-only file system"),
        }
        procs = {name: start(*args) for name, (args, _) in cases.items()}
        for name, proc in procs.items():
            args, needle = cases[name]
            assert_one_line_error(args[0], finish(proc), needle)
        evaluated = brl("evaluate", run, "--starts", "2")  # reading needs no writes
        assert evaluated[0] == 0, evaluated[2]
        assert files(run) == before


# -- 2, 4, 5. symlinks and edited files ---------------------------------------------------------------
def _edit_json(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")


def _rewrite_batch(path: Path, **changes) -> None:
    """Rewrite batch.npz with a valid zip and array checksums, but a changed header."""
    import zipfile

    with np.load(path, allow_pickle=False) as npz:
        entries = {k: npz[k] for k in npz.files}
    header = json.loads(str(entries.pop("header")))
    for key, value in changes.items():
        if key == "episodes":
            header["extra"]["episodes"] = value
        else:
            header[key] = value
    entries["header"] = np.array(json.dumps(header, sort_keys=True))
    with zipfile.ZipFile(path, "w") as zf:
        for name, arr in entries.items():
            with zf.open(f"{name}.npy", "w") as fh:
                np.lib.format.write_array(fh, arr, allow_pickle=False)


def _point_outside(run: Path, folder: str, outside: Path, decoys: dict[str, bytes]) -> None:
    """Replace `run/folder` by a symlink to a copy of it in `outside`, with decoy files there."""
    shutil.copytree(run / folder, outside)
    for name, data in decoys.items():
        (outside / name).write_bytes(data)
    shutil.rmtree(run / folder)
    (run / folder).symlink_to(outside, target_is_directory=True)


def test_edited_and_symlinked_run_directories_are_refused(runs, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    cases = {}

    def case(name: str, base: str, tamper, command: list[str], needles: list[str]) -> None:
        run = copy_run(runs, base, tmp_path / name)
        tamper(run)
        cases[name] = (run, [command[0], *(str(run) if a == "RUN" else a for a in command[1:])], needles)

    resume, evaluate = ["train", "--resume", "RUN"], ["evaluate", "RUN", "--starts", "2"]
    # 4: the checkpoint is tied to config.json, the options, its own content and the batch header.
    case("state-metrics", "full", lambda r: _edit_json(
        r / "checkpoint" / "state.json", lambda s: s["metrics"][0].update(mean_test_cost=-1.0)),
        resume, ["state.json", "edited"])  # fmt: skip
    case("state-deleted", "partial", lambda r: (r / "checkpoint" / "state.json").unlink(), resume,
         ["state.json", "missing"])  # fmt: skip
    case("config-seed", "full", lambda r: _edit_json(r / "config.json", lambda c: c.update(seed=1)), resume,
         ["config.json", "changed"])  # fmt: skip
    case("config-horizon", "partial", lambda r: _edit_json(
        r / "config.json", lambda c: c["learner"].update(discount_horizon=c["learner"]["discount_horizon"] * 2)),
        resume, ["config.json", "changed"])  # fmt: skip
    case("options", "partial", lambda r: _edit_json(r / "options.json", lambda o: o.update(record_every=1)), resume,
         ["options.json", "changed"])  # fmt: skip
    case("header-seed", "full", lambda r: _rewrite_batch(r / "batch.npz", seed=7), resume, ["batch.npz", "header"])
    case("header-episodes", "partial", lambda r: _rewrite_batch(r / "batch.npz", episodes=5), resume,
         ["batch.npz", "header"])  # fmt: skip
    # 5: evaluate and replay check the best policy against config.json, and a bad network is one line.
    case("evaluate-task", "full", lambda r: _edit_json(r / "config.json", lambda c: c.update(task="brl/CartPoleBalance-v0")),
         evaluate, ["config.json"])  # fmt: skip
    case("policy-shape", "full", lambda r: _edit_json(
        r / "best_policy" / "policy.json", lambda p: p["regressors"][0]["params"].update(hidden_layer_sizes=[7])),
        evaluate, ["policy.json", "does not load"])  # fmt: skip
    # 2: nothing outside the run directory is read or deleted.
    case("policy-file", "full", lambda r: _edit_json(
        r / "best_policy" / "policy.json", lambda p: p.update(file="../../partial/checkpoint/state.json")),
        evaluate, ["policy.json", "not a file name of best_policy/"])  # fmt: skip
    case("symlink-checkpoint", "partial", lambda r: _point_outside(
        r, "checkpoint", outside / "checkpoint", {"q-000077.safetensors": b"someone else's"}),
        resume, ["checkpoint", "symbolic link"])  # fmt: skip
    case("symlink-recordings", "partial", lambda r: _point_outside(
        r, "recordings", outside / "recordings", {".tmp-1-2-theirs.rrd": b"someone else's"}),
        resume, ["recordings", "symbolic link"])  # fmt: skip
    case("symlink-best", "full", lambda r: _point_outside(r, "best_policy", outside / "best_policy", {}),
         ["replay", "RUN", "--best"], ["best_policy", "symbolic link"])  # fmt: skip

    snapshot = {name: files(run) for name, (run, _, _) in cases.items()}
    outside_before = files(outside)
    procs = {name: start(*command) for name, (_, command, _) in cases.items()}
    for name, proc in procs.items():
        run, command, needles = cases[name]
        result = finish(proc)
        assert result[0] == 2, (name, result)
        assert_one_line_error(command[0], result, *needles)
        assert files(run) == snapshot[name], name
    assert files(outside) == outside_before


# -- 7. one writer at a time ---------------------------------------------------------------------------
def test_two_resumes_of_one_run_do_not_both_run(runs, tmp_path):
    run = copy_run(runs, "partial", tmp_path / "run")
    first, second = start("train", "--resume", run), start("train", "--resume", run)
    results = {first.pid: finish(first), second.pid: finish(second)}
    codes = sorted(rc for rc, _, _ in results.values())
    assert codes == [0, 2], results
    (winner,) = [pid for pid, (rc, _, _) in results.items() if rc == 0]
    (loser,) = [r for r in results.values() if r[0] == 2]
    assert_one_line_error("train", loser, "in use", f"PID {winner}")
    assert learning_columns(run) == learning_columns(runs["full"])


def test_a_locked_run_directory_is_refused_naming_the_holder(runs, tmp_path):
    run = copy_run(runs, "partial", tmp_path / "run")
    before = files(run)
    with open(run / ".lock", "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        lock.seek(0)
        lock.truncate()
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        result = brl("train", "--resume", run)
    assert_one_line_error("train", result, "in use", f"PID {os.getpid()}", str(run))
    assert files(run) == before and (run / ".lock").read_text() == f"{os.getpid()}\n"


@pytest.mark.parametrize("label", ["..", ".", ".hidden", ""])
def test_sweep_labels_must_be_safe_path_components(label):
    from brl_mujoco.sweep import SweepFileError, parse_sweep

    text = f'tasks = ["PendulumSwingup"]\nseeds = 1\nepisodes = 1\n[learners."{label}"]\nbase = "nfq"\n'
    with pytest.raises(SweepFileError, match=re.escape(f"key 'learners.{label}'") + ".*folder") as info:
        parse_sweep(text, "bad.toml")
    assert "\n" not in str(info.value)
    cells = parse_sweep(text.replace(f'"{label}"', '"nfq a/b"'), "ok.toml").cells
    assert [c.path for c in cells] == ["PendulumSwingup-v0/nfq_a_b/seed-0"]
