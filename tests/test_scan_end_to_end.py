"""A shipped campaign case becomes a world and a LiDAR frame with exact ground truth."""

import json
import pathlib

import numpy as np
import pytest

from railcert import expand, load_scenario
from railcert.harness.cli import main
from railcert.harness.scan import build_case_world, scan_case
from railcert.harness.world.export import read_ply, rgb_to_object_id
from railcert.harness.testing import RIG as railcert_rig, write_scenario

ROOT = pathlib.Path(__file__).resolve().parents[1]
PERSON = ROOT / "scenarios" / "person_on_track.yaml"


@pytest.fixture(scope="module")
def first_case():
    spec = load_scenario(PERSON)
    case = expand(spec)[0]
    return spec, case, build_case_world(spec, case)


@pytest.fixture(scope="module")
def frames(first_case):
    spec, case, world = first_case
    return {engine: scan_case(spec, case, "roof_lidar", world=world, engine_name=engine)
            for engine in ("mitsuba", "open3d")}


def test_person_points_carry_the_person_id(first_case, frames):
    _, _, world = first_case
    person_id = world.object_id("person")
    for frame in frames.values():
        person = frame.points[frame.points["object_id"] == person_id]
        assert len(person) >= 3
        # a 1.2 m person standing 60 m ahead of a sensor 3.9 m above the rails
        assert np.all(np.abs(person["distance_m"] - 59.5) < 1.0)
        assert np.all((person["z_m"] > -3.9 - 0.05) & (person["z_m"] < -3.9 + 1.25))
        assert set(person["semantic_class"].tolist()) == {int(world.object("person").semantic_class)}


def test_engines_give_the_same_frame(frames):
    a, b = frames["mitsuba"].points, frames["open3d"].points
    assert len(a) == len(b)
    assert np.mean(a["object_id"] == b["object_id"]) > 0.9999
    same = a["object_id"] == b["object_id"]
    assert np.percentile(np.abs(a["distance_m"][same] - b["distance_m"][same]), 99.99) < 1e-3


def test_scan_is_deterministic(first_case, frames):
    spec, case, world = first_case
    again = scan_case(spec, case, "roof_lidar", world=world, engine_name="open3d")
    assert again.points.tobytes() == frames["open3d"].points.tobytes()


def test_scan_cli_writes_parquet_and_pcd(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    import open3d as o3d
    from railcert.sensors.lidar.io import read_parquet, read_pcd

    assert main(["scan", str(PERSON), "--case", "first", "--sensor", "roof_lidar",
                 "--out", str(tmp_path / "x.parquet")]) == 0
    frame = read_parquet(tmp_path / "x.parquet")
    person_id = next(entry.object_id for entry in frame.object_table if entry.name == "person")
    assert np.count_nonzero(frame.points["object_id"] == person_id) >= 3

    assert main(["scan", str(PERSON), "--case", "first", "--sensor", "roof_lidar", "--engine", "open3d",
                 "--pcd-data", "ascii", "--out", str(tmp_path / "x.pcd")]) == 0
    clean, noisy = read_pcd(tmp_path / "x.pcd"), read_pcd(tmp_path / "x_noisy.pcd")
    assert clean.points.shape == noisy.points.shape == (len(frame.points),)
    cloud = o3d.io.read_point_cloud(str(tmp_path / "x.pcd"))
    np.testing.assert_allclose(np.asarray(cloud.points)[:, 0], frame.points["x_m"], atol=1e-4)
    # the rig's forward sector of ±60°: 694 of the rotation's 2083 firing sequences, 64 lasers each
    assert "points from 44416 rays" in capsys.readouterr().out


def test_scan_cli_errors(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    assert main(["scan", str(PERSON), "--case", "first", "--sensor", "roof", "--out", str(tmp_path / "x.pcd")]) == 2
    assert "--sensor=roof: no such sensor" in capsys.readouterr().err
    assert main(["scan", str(PERSON), "--case", "zz", "--sensor", "roof_lidar", "--out", str(tmp_path / "x.pcd")]) == 2
    assert "--case=zz: no case of campaign 'person-on-track' has this id" in capsys.readouterr().err
    assert main(["scan", str(PERSON), "--case", "first", "--sensor", "roof_lidar", "--out", str(tmp_path / "x.las")]) == 2
    assert "unknown format '.las' for a LiDAR; allowed: .parquet, .pcd, .ply, .evd" in capsys.readouterr().err


def test_world_cli_writes_ply_with_ids(tmp_path, first_case, monkeypatch):
    monkeypatch.chdir(ROOT)
    _, _, world = first_case
    assert main(["world", str(PERSON), "--case", "first", "--out", str(tmp_path / "scene.ply")]) == 0
    vertices, faces, rgb = read_ply(tmp_path / "scene.ply")
    ids = rgb_to_object_id(rgb)
    assert set(np.unique(ids).tolist()) == set(range(len(world.objects)))
    table = json.loads((tmp_path / "scene.objects.json").read_text())
    rows = table["objects"] if isinstance(table, dict) else table
    assert any(row["name"] == "person" and row["kind"] == "person" for row in rows)
    assert len(faces) == world.triangle_count


RIG_EXTRA = """
railcert: 1
campaign: rig-extra
extends: {rig}
world:
  sensors:
    front_lux: {{model: ibeo-lux, mount: {{x_m: 1.0, z_m: 0.6, pitch_deg: 1.5}}, rate_hz: 12.5, layers: 4}}
    tof: {{model: tof-sr4000, mount: {{x_m: 1.0, z_m: 1.2, pitch_deg: 10}}, rate_hz: 30}}
    kinect: {{model: kinect-v1, mount: {{x_m: 1.0, z_m: 1.2, pitch_deg: 10}}, rate_hz: 30}}
  objects:
    - {{name: person, kind: person, height_m: 1.7, at: {{s_m: 4, lateral_m: 0.0}}}}
"""


def test_scan_ibeo_and_tof(tmp_path, monkeypatch, capsys):
    import numpy as np
    from PIL import Image

    from railcert.sensors.lidar.io import read_parquet

    path = tmp_path / "rig.yaml"
    write_scenario(path, RIG_EXTRA.format(rig=railcert_rig))
    assert main(["scan", str(path), "--case", "first", "--sensor", "front_lux", "--engine", "open3d",
                 "--out", str(tmp_path / "lux.parquet")]) == 0
    frame = read_parquet(tmp_path / "lux.parquet")
    person = next(e.object_id for e in frame.object_table if e.name == "person")
    assert frame.sensor_model == "ibeo-lux" and set(np.unique(frame.points["laser_id"])) <= {0, 1, 2, 3}
    assert np.count_nonzero(frame.points["object_id"] == person) > 10
    assert main(["scan", str(path), "--case", "first", "--sensor", "tof", "--engine", "open3d",
                 "--out", str(tmp_path / "tof.png")]) == 0
    depth = np.array(Image.open(tmp_path / "tof.png"))
    ids = np.array(Image.open(tmp_path / "tof_ids.png"))
    assert depth.shape == ids.shape == (144, 176) and depth.dtype == np.uint16
    on_person = ids == person + 1
    assert on_person.sum() > 100
    # the person stands 3 m ahead of the camera: depth16 = 65535 d / max_distance (2 x 4.9965 m at 30 MHz)
    person_depth = depth[on_person & (depth > 0)].astype(float) * (2 * 4.9965) / 65535
    assert 2.6 < np.median(person_depth) < 3.4
    assert main(["scan", str(path), "--case", "first", "--sensor", "tof", "--out", str(tmp_path / "tof.evd")]) == 2
    assert "unknown format '.evd' for a depth camera; allowed: .png, .npz, .pcd, .ply" in capsys.readouterr().err


def test_scan_kinect(tmp_path):
    import numpy as np

    path = tmp_path / "rig.yaml"
    write_scenario(path, RIG_EXTRA.format(rig=railcert_rig))
    assert main(["scan", str(path), "--case", "first", "--sensor", "kinect", "--engine", "open3d",
                 "--out", str(tmp_path / "kinect.npz")]) == 0
    images = np.load(tmp_path / "kinect.npz")
    assert images["depth_m"].shape == (480, 640) and "extra_disparity_px" in images
    spec = load_scenario(path)
    world = build_case_world(spec, expand(spec)[0])
    on_person = images["object_id"] == world.object_id("person")
    depth = images["depth_m"][on_person & images["valid"]]
    assert len(depth) > 500 and 2.6 < np.median(depth) < 3.4  # the person stands 3 m ahead of the camera
    # the same case and sensor give the same pattern and frame
    assert main(["scan", str(path), "--case", "first", "--sensor", "kinect", "--engine", "open3d",
                 "--out", str(tmp_path / "again.npz")]) == 0
    np.testing.assert_array_equal(np.load(tmp_path / "again.npz")["range_m"], images["range_m"])


MIRROR = """
railcert: 1
campaign: mirror
extends: {rig}
world:
  sensors:
    roof_lidar: {{sector_deg: [-20, 20]}}
  objects:
    # a 45-degree mirror 20 m ahead turns the beams to the left, where a box stands
    - {{name: mirror, kind: box, size_m: [0.05, 3.0, 3.0], facing_deg: -45, at: {{s_m: 20, lateral_m: 0.0}},
       material: {{mirror: true}}}}
    - {{name: target, kind: box, size_m: [2.0, 1.0, 3.0], at: {{s_m: 20, lateral_m: 12.0}}}}
    - {{name: textured, kind: box, size_m: [0.5, 0.5, 1.0], at: {{s_m: 40, lateral_m: -3.0}},
       material: {{reflectivity: 0.3, texture: {{kind: voronoi, scale_m: 0.2, amplitude: 0.5, seed: 3}}}}}}
"""


def test_mirror_ghost_points_from_a_scenario(tmp_path):
    import numpy as np

    path = tmp_path / "mirror.yaml"
    write_scenario(path, MIRROR.format(rig=railcert_rig))
    spec = load_scenario(path)
    case = expand(spec)[0]
    world = build_case_world(spec, case)
    assert world.object("mirror").material.mirror and world.object("textured").material.texture["kind"] == "voronoi"
    frame = scan_case(spec, case, "roof_lidar", world=world, engine_name="open3d")
    target = world.object_id("target")
    ghosts = frame.points[frame.points["object_id"] == target]
    assert len(ghosts) > 10
    assert np.all(frame.mirror_object_id[frame.points["object_id"] == target] == world.object_id("mirror"))
    # a ghost lies along the original beam, beyond the mirror: behind it as seen from the sensor
    assert np.all(ghosts["x_m"] > 20.0)


def test_depthmap_and_motion_cli(tmp_path):
    import numpy as np
    import pyarrow.parquet as pq

    from railcert.sensors.depth.depthmap import read_pfm

    assert main(["depthmap", str(PERSON), "--case", "first", "--sensor", "roof_lidar", "--size", "320x240",
                 "--fov-deg", "30", "--engine", "open3d", "--out", str(tmp_path / "depth.pfm")]) == 0
    depth = read_pfm(tmp_path / "depth.pfm")
    assert depth.shape == (240, 320) and np.isfinite(depth[-1]).all() and not np.isfinite(depth[0]).any()  # ground below, sky above
    assert main(["motion", str(PERSON), "--case", "first", "--times", "0:1:0.25",
                 "--out", str(tmp_path / "motion.parquet")]) == 0
    rows = pq.read_table(tmp_path / "motion.parquet").to_pylist()
    train = [r for r in rows if r["name"] == "train"]
    assert [r["time_s"] for r in train] == [0.0, 0.25, 0.5, 0.75]
    assert train[-1]["x_m"] - train[0]["x_m"] == pytest.approx(0.75 * 10 / 3.6)  # the first case runs at 10 km/h
