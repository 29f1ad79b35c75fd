"""Rerun recordings: files verify, hold the documented entities and timelines, and the poses are right."""

from __future__ import annotations

import errno
import json
import os

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from brl_mujoco.paths import assets_dir
from brl_mujoco.record import (
    RecordingVerificationError,
    RolloutRecorder,
    entity_path,
    read_component,
    record_rollout,
    summarize_recording,
    verify_recording,
)


@pytest.fixture(autouse=True)
def strict_rerun():
    """Make Rerun raise on bad archetype input instead of only warning, during these tests."""
    import rerun as rr

    previous = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(previous)


def random_policy(n_actions: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return lambda obs: int(rng.integers(n_actions))


def fake_q(n_actions: int, with_std: bool):
    def q_function(obs_batch: np.ndarray):
        q = np.tile(np.arange(n_actions, dtype=float), (len(obs_batch), 1)) + obs_batch[:, :1]
        return q, (np.full_like(q, 0.5) if with_std else None)

    return q_function


def rotate(quat_xyzw, v) -> np.ndarray:
    """Rotate `v` by a Rerun (x, y, z, w) quaternion, independently of MuJoCo."""
    x, y, z, w = quat_xyzw
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


@pytest.mark.parametrize(
    ("env_id", "with_std", "max_steps"),
    [("brl/CartPoleSwingup-v0", True, 60), ("brl/MountainCar-v0", False, 80)],
)
def test_rollout_recording(tmp_path, env_id, with_std, max_steps):
    env = gym.make(env_id)
    spec = env.unwrapped.task_spec
    path = tmp_path / "rollout.rrd"
    config = {"learner": "nfq", "gamma": np.float64(0.99), "hidden": (5, 5)}
    summary = record_rollout(env, random_policy(spec.n_actions), path, seed=3, max_steps=max_steps,
                             q_function=fake_q(spec.n_actions, with_std), config=config)  # fmt: skip
    model = env.unwrapped.physics.model.ptr
    moving = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, model.nbody)]
    env.close()
    assert 0 < summary["steps"] <= max_steps
    assert summary["frames"] == summary["steps"] + 1
    assert summary["entered"] in (None, "goal", "failure")
    assert np.isfinite(summary["total_cost"])
    verify_recording(path)

    contents = summarize_recording(path)
    frames, steps = summary["frames"], summary["steps"]
    for body in moving:
        entry = contents[entity_path("world", body)]
        assert entry["rows"] == frames  # one pose per frame: the start state and one per step
        assert entry["timelines"] == ["sim_time", "step"]
        assert "Transform3D:quaternion" in entry["components"]
    assert contents[entity_path("world", "world", "floor")]["static_rows"] == 1
    assert contents[entity_path("series", "cost")]["rows"] == steps
    assert contents[entity_path("series", "action")]["rows"] == steps
    for label in spec.action_labels:
        assert contents[entity_path("series", "q", label)]["rows"] == frames
        assert (entity_path("series", "q_std", label) in contents and
                contents[entity_path("series", "q_std", label)]["rows"] == frames) == with_std  # fmt: skip
    for feature in spec.features:
        assert contents[entity_path("series", "observation", feature)]["rows"] == frames

    # Both timelines carry the frames in order: step 0..T and sim_time in control periods.
    index, _ = read_component(path, entity_path("world", moving[0]), "Transform3D:translation")
    np.testing.assert_array_equal(index, np.arange(frames))
    times, costs = read_component(path, entity_path("series", "cost"), "Scalars:scalars", index="sim_time")
    np.testing.assert_allclose(times / 1e9, spec.control_period * np.arange(1, steps + 1), atol=1e-6)
    assert np.isclose(sum(c[0] for c in costs), summary["total_cost"])

    _, text = read_component(path, "/config", "TextDocument:text")  # static rows are skipped...
    assert text == []
    from rerun.chunk import RrdReader

    (doc,) = [c.to_record_batch().column("TextDocument:text").to_pylist()[0] for c in RrdReader(path).stream()
              if c.entity_path == "/config"]  # fmt: skip
    assert json.loads(doc[0]) == {"learner": "nfq", "gamma": 0.99, "hidden": [5, 5]}
    assert len(RrdReader(path).blueprints()) == 1


def test_quaternion_conversion(tmp_path):
    """The pole at angle pi/2 (leaning to +x): the logged rotation takes the body's +z to +x."""
    model = mujoco.MjModel.from_xml_path(str(assets_dir() / "cartpole.xml"))
    data = mujoco.MjData(model)
    path = tmp_path / "pole.rrd"
    with RolloutRecorder(path, model) as recorder:
        for step, angle in enumerate([0.0, np.pi / 2]):
            data.qpos[model.joint("hinge").qposadr[0]] = angle
            mujoco.mj_kinematics(model, data)
            recorder.log_step(step, 0.1 * step, data)
    verify_recording(path)
    _, quats = read_component(path, entity_path("world", "pole"), "Transform3D:quaternion")
    np.testing.assert_allclose(rotate(quats[0][0], [0, 0, 1]), [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(rotate(quats[1][0], [0, 0, 1]), [1, 0, 0], atol=1e-6)
    # And agrees with MuJoCo's own rotation matrix of the body.
    np.testing.assert_allclose(rotate(quats[1][0], [0, 1, 0]), data.xmat[model.body("pole").id].reshape(3, 3)[:, 1],
                               atol=1e-6)  # fmt: skip


def test_two_recorders_in_one_process(tmp_path):
    """Interleaved writes to two recorders give two valid files with their own content."""
    models = {name: mujoco.MjModel.from_xml_path(str(assets_dir() / f"{name}.xml")) for name in ("cartpole", "pendulum")}
    datas = {name: mujoco.MjData(m) for name, m in models.items()}
    recorders = {name: RolloutRecorder(tmp_path / f"{name}.rrd", m, action_labels=["a", "b"]) for name, m in models.items()}
    for step in range(20):
        for name, recorder in recorders.items():
            mujoco.mj_step(models[name], datas[name])
            recorder.log_step(step, datas[name].time, datas[name], action=step % 2, cost=0.01, q_values=[1.0, 2.0])
    for recorder in recorders.values():
        recorder.close()
        recorder.close()  # idempotent
    ids = set()
    for name in recorders:
        verify_recording(tmp_path / f"{name}.rrd")
        contents = summarize_recording(tmp_path / f"{name}.rrd")
        assert contents[entity_path("world", "pole")]["rows"] == 20
        assert (entity_path("world", "cart") in contents) == (name == "cartpole")
        from rerun.chunk import RrdReader

        (store,) = RrdReader(tmp_path / f"{name}.rrd").recordings()
        ids.add(store.recording_id)
    assert len(ids) == 2


GEOMETRY_MJCF = """
<mujoco>
  <asset>
    <material name="red" rgba="1 0 0 1"/>
    <texture name="checker" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0 0 0" width="16" height="16"/>
    <material name="floor" texture="checker" rgba="1 1 1 1"/>
    <mesh name="tetra" vertex="0 0 0  1 0 0  0 1 0  0 0 1"/>
    <hfield name="terrain" nrow="2" ncol="2" elevation="0 0 0 0" size="1 1 0.1 0.1"/>
  </asset>
  <worldbody>
    <geom name="ground" type="plane" size="0 0 1" material="floor"/>
    <geom name="finite_plane" type="plane" size="2 3 1" pos="0 0 -1"/>
    <geom name="terrain" type="hfield" hfield="terrain"/>
    <geom name="ghost" type="sphere" size="0.1" rgba="1 1 1 0"/>
    <body name="bolted" pos="1 0 0">
      <geom name="post" type="cylinder" size="0.02 0.5"/>
    </body>
    <body name="thing" pos="0 0 1" euler="0.3 0.2 0.1">
      <freejoint/>
      <geom name="box" type="box" size="0.1 0.2 0.3" pos="0.5 0 0" euler="0 0 0.7" material="red"/>
      <geom name="sphere" type="sphere" size="0.1" rgba="0 1 0 1" material="red"/>
      <geom name="capsule" type="capsule" size="0.05 0.2"/>
      <geom name="cylinder" type="cylinder" size="0.05 0.2"/>
      <geom name="ellipsoid" type="ellipsoid" size="0.1 0.2 0.3"/>
      <geom type="mesh" mesh="tetra"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_geometry_types(tmp_path):
    model = mujoco.MjModel.from_xml_string(GEOMETRY_MJCF)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    path = tmp_path / "geoms.rrd"
    with RolloutRecorder(path, model) as recorder:
        for step in range(3):
            recorder.log_step(step, data.time, data)
            mujoco.mj_step(model, data)
    verify_recording(path)
    contents = summarize_recording(path)
    mesh_geom = int(np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)[0])
    expected = {
        ("world", "ground"): "Mesh3D",
        ("world", "finite_plane"): "Mesh3D",
        ("thing", "box"): "Boxes3D",
        ("thing", "sphere"): "Ellipsoids3D",
        ("thing", "capsule"): "Capsules3D",
        ("thing", "cylinder"): "Cylinders3D",
        ("thing", "ellipsoid"): "Ellipsoids3D",
        ("thing", f"geom_{mesh_geom}"): "Mesh3D",
    }
    for (body, geom), archetype in expected.items():
        entry = contents[entity_path("world", body, geom)]
        assert entry["static_rows"] == 1 and entry["rows"] == 0
        assert f"{archetype}:vertex_positions" in entry["components"] or f"{archetype}:colors" in entry["components"]
    assert entity_path("world", "world", "terrain") not in contents  # height fields are not drawn
    assert entity_path("world", "world", "ghost") not in contents  # zero alpha
    assert contents[entity_path("world", "thing")]["rows"] == 3
    bolted = contents[entity_path("world", "bolted")]  # welded to the world: one static pose
    assert (bolted["rows"], bolted["static_rows"]) == (0, 1)

    def static(geom: str, component: str):
        from rerun.chunk import RrdReader

        for chunk in RrdReader(path).stream():
            if chunk.entity_path == entity_path("world", *geom.split("/")) and chunk.is_static:
                return chunk.to_record_batch().column(component).to_pylist()[0]
        raise KeyError(geom)

    def unpack(rgba_u32: int) -> list[int]:
        return [(rgba_u32 >> shift) & 0xFF for shift in (24, 16, 8, 0)]

    assert unpack(static("thing/box", "Boxes3D:colors")[0]) == [255, 0, 0, 255]  # material colour
    assert unpack(static("thing/sphere", "Ellipsoids3D:colors")[0]) == [0, 255, 0, 255]
    assert unpack(static("world/ground", "Mesh3D:albedo_factor")[0])[:3] == [128, 128, 128]  # checker mean
    np.testing.assert_allclose(static("thing/box", "Boxes3D:half_sizes")[0], [0.1, 0.2, 0.3], rtol=1e-6)
    box = model.geom("box").id
    np.testing.assert_allclose(static("thing/box", "Transform3D:translation")[0], model.geom_pos[box], atol=1e-6)
    # The box's world pose from the logged body and geom poses equals MuJoCo's geom_xpos.
    _, body_pose = read_component(path, entity_path("world", "thing"), "Transform3D:quaternion")
    _, body_pos = read_component(path, entity_path("world", "thing"), "Transform3D:translation")
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    world = np.asarray(body_pos[0][0]) + rotate(body_pose[0][0], model.geom_pos[box])
    np.testing.assert_allclose(world, data.geom_xpos[box], atol=1e-6)
    vertices = np.asarray(static(f"thing/geom_{mesh_geom}", "Mesh3D:vertex_positions"))
    assert vertices.shape == (4, 3)
    plane = np.asarray(static("world/finite_plane", "Mesh3D:vertex_positions"))
    np.testing.assert_allclose(np.abs(plane).max(axis=0), [2, 3, 0])


def test_bad_input_is_rejected(tmp_path):
    model = mujoco.MjModel.from_xml_path(str(assets_dir() / "cartpole.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    other = mujoco.MjData(mujoco.MjModel.from_xml_path(str(assets_dir() / "mountain_car.xml")))
    recorder = RolloutRecorder(tmp_path / "bad.rrd", model, action_labels=["left", "none", "right"])
    with pytest.raises(ValueError, match="3 entries"):
        recorder.log_step(0, 0.0, data, q_values=[1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        recorder.log_step(0, 0.0, data, q_values=[1.0, np.nan, 2.0])
    with pytest.raises(ValueError, match="finite"):
        recorder.log_step(0, 0.0, data, cost=float("inf"))
    with pytest.raises(ValueError, match="non-negative"):
        recorder.log_step(0, 0.0, data, q_std=[1.0, -1.0, 0.0])
    with pytest.raises(ValueError, match="action must be in 0..2"):
        recorder.log_step(0, 0.0, data, action=3)
    with pytest.raises(ValueError, match="does not belong"):
        recorder.log_step(0, 0.0, other)
    with pytest.raises(ValueError, match="step"):
        recorder.log_step(-1, 0.0, data)
    recorder.log_step(0, 0.0, data, action=1, cost=0.0, q_values=[1.0, 2.0, 3.0])
    recorder.close()
    with pytest.raises(RuntimeError, match="closed"):
        recorder.log_step(1, 0.02, data)
    verify_recording(tmp_path / "bad.rrd")  # the rejected calls left nothing behind
    assert summarize_recording(tmp_path / "bad.rrd")[entity_path("world", "pole")]["rows"] == 1

    with pytest.raises(TypeError, match="JSON"):
        RolloutRecorder(tmp_path / "cfg.rrd", model, config={"f": object()})
    with pytest.raises(TypeError, match="MjModel"):
        RolloutRecorder(tmp_path / "x.rrd", "cartpole.xml")
    env = gym.make("brl/CartPoleSwingup-v0")
    with pytest.raises(ValueError, match=r"shape \(1, 3\)"):
        record_rollout(env, random_policy(3), tmp_path / "q.rrd", seed=0, q_function=lambda x: (np.zeros((1, 2)), None))
    with pytest.raises(TypeError, match="brl_mujoco environment"):
        record_rollout(gym.make("CartPole-v1"), random_policy(2), tmp_path / "gym.rrd")
    env.close()


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (every write fails with ENOSPC)")
def test_a_failed_write_raises_like_any_file_write():
    """Rerun's own file writer only logs a full disk (and leaves a file without its footer); the
    recorder writes the finished recording itself, so the failure is an OSError with its errno."""
    env = gym.make("brl/MountainCar-v0")
    try:
        with pytest.raises(OSError) as info:
            record_rollout(env, random_policy(2), "/dev/full", seed=0, max_steps=5)
    finally:
        env.close()
    assert info.value.errno == errno.ENOSPC


def test_verify_rejects_broken_files(tmp_path):
    broken = tmp_path / "broken.rrd"
    broken.write_bytes(b"not an rrd file at all")
    with pytest.raises(RecordingVerificationError, match="rejected"):
        verify_recording(broken)
    with pytest.raises(FileNotFoundError):
        verify_recording(tmp_path / "missing.rrd")
