"""Motion data export (thesis §6.4.3) on a built case with a crossing person."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

import railcert
from railcert.harness import frames
from railcert.harness.motion import MOTION_COLUMNS, object_motion_table, static_object_pose, write_motion_parquet
from railcert.harness.scan import build_case_world
from railcert.harness.testing import RIG as railcert_rig, write_scenario



@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from pathlib import Path

    branch_line = railcert_rig
    path = tmp_path_factory.mktemp("motion") / "crossing.yaml"
    write_scenario(path, 
        "railcert: 1\ncampaign: motion-export\n"
        f"extends: {branch_line}\n"
        "description: a person crossing the track\n"
        "world:\n"
        "  objects:\n"
        "    - {name: crosser, kind: person, height_m: 1.8, at: {s_m: 40, lateral_m: -3}, motion: {lateral_mps: 1.5}}\n"
        "    - {name: crate, kind: box, size_m: [1.0, 0.8, 0.6], at: {s_m: 60, lateral_m: 3}}\n"
    )
    spec = railcert.load_scenario(path)
    return build_case_world(spec, railcert.expand(spec)[0])  # railcert.harness.expand is also a submodule


def _rows(table, name):
    rows = table.filter(table["name"].to_numpy(zero_copy_only=False) == name).to_pydict()
    return {key: np.asarray(value) for key, value in rows.items()}


def test_default_selection_and_columns(world):
    table = object_motion_table(world, [0.0, 1.0, 2.0])
    assert tuple(table.column_names) == MOTION_COLUMNS
    names = list(dict.fromkeys(table["name"].to_pylist()))
    assert names == ["crosser", "crate", "train", "sensor:roof_lidar"]
    assert table.num_rows == 4 * 3
    assert str(table.schema.field("object_id").type) == "int32"
    crosser = _rows(table, "crosser")
    assert set(crosser["kind"]) == {"person"} and set(crosser["object_id"]) == {world.object_id("crosser")}
    assert set(_rows(table, "train")["object_id"]) == {-1}


def test_crossing_person_moves_1_5_m_per_second_across_the_track(world):
    times = np.array([0.0, 1.0, 2.0])
    rows = _rows(object_motion_table(world, times, names=["crosser"]), "crosser")
    np.testing.assert_array_equal(rows["time_s"], times)
    xyz = np.stack([rows["x_m"], rows["y_m"], rows["z_m"]], axis=1)
    track = world.track.frame_at(np.array([40.0]))[0]
    along, lateral = track[:3, 0], track[:3, 1]
    step = np.diff(xyz, axis=0)
    np.testing.assert_allclose(step @ lateral, 1.5, atol=1e-9)
    np.testing.assert_allclose(step @ along, 0.0, atol=1e-9)
    np.testing.assert_allclose(xyz[0, :2], world.track.plan_point(np.array([40.0]), np.array([-3.0]))[0, :2], atol=1e-9)
    # orientation: the object pose's rotation, as a w >= 0 quaternion
    pose = world.object("crosser").pose_at(times)
    q = np.stack([rows["qw"], rows["qx"], rows["qy"], rows["qz"]], axis=1)
    np.testing.assert_allclose(q, frames.quaternion_from_rotation(pose[:, :3, :3]), atol=1e-15)
    assert np.all(q[:, 0] >= 0)


def test_train_advances_at_train_speed_and_sensor_rides_on_it(world):
    times = np.array([0.0, 1.0, 2.0])
    table = object_motion_table(world, times)
    train = _rows(table, "train")
    xyz = np.stack([train["x_m"], train["y_m"], train["z_m"]], axis=1)
    speed = world.spec.train.speed_mps
    assert speed == pytest.approx(40 / 3.6)
    np.testing.assert_allclose(np.linalg.norm(np.diff(xyz, axis=0), axis=1), speed, rtol=1e-9)
    sensor = _rows(table, "sensor:roof_lidar")
    expected = world.sensor_pose_at("roof_lidar", times)
    np.testing.assert_allclose(np.stack([sensor["x_m"], sensor["y_m"], sensor["z_m"]], axis=1), expected[:, :3, 3])
    np.testing.assert_allclose(sensor["z_m"] - train["z_m"], 3.9, atol=1e-9)  # level straight track
    assert set(sensor["kind"]) == {"sensor"}


def test_static_object_has_constant_footprint_pose(world):
    rows = _rows(object_motion_table(world, [0.0, 5.0], names=["crate", "rail_left"]), "crate")
    vertices = world.object("crate").vertices
    expected = static_object_pose(vertices)
    assert expected[2, 3] == pytest.approx(vertices[:, 2].min())
    for key, value in zip(("x_m", "y_m", "z_m"), expected[:3, 3]):
        np.testing.assert_allclose(rows[key], value)
    np.testing.assert_allclose(np.stack([rows["qw"], rows["qx"], rows["qy"], rows["qz"]], axis=1),
                               [[1, 0, 0, 0]] * 2)


def test_selection_errors(world):
    with pytest.raises(KeyError, match="nobody"):
        object_motion_table(world, [0.0], names=["nobody"])
    with pytest.raises(KeyError, match="front_camera"):
        object_motion_table(world, [0.0], names=["sensor:front_camera"])
    with pytest.raises(ValueError, match="twice"):
        object_motion_table(world, [0.0], names=["train", "train"])
    with pytest.raises(ValueError, match="finite"):
        object_motion_table(world, [np.nan])


def test_write_motion_parquet_round_trip(world, tmp_path):
    table = object_motion_table(world, np.linspace(0.0, 1.0, 5))
    path = write_motion_parquet(table, tmp_path / "out" / "motion.parquet")
    back = pq.read_table(path)
    assert back.equals(table)
    assert back.schema.metadata[b"quaternion"].startswith(b"Hamilton")
    assert [p.name for p in path.parent.iterdir()] == ["motion.parquet"]
