"""Both ray engines agree on a full railway world (hit/miss, object id, distance)."""

import textwrap

import numpy as np
import pytest

from railcert import expand, load_scenario
from railcert.harness.scan import build_case_world
from railcert.sensors.engines import make_engine

WORLD = textwrap.dedent("""
    railcert: 1
    campaign: engines-agree
    world:
      track:
        gauge_m: 1.435
        rail_profile: 60E1
        alignment:
          - {straight_m: 40}
          - {clothoid_m: 40, from_radius_m: .inf, to_radius_m: 400, turn: left, cant_mm: 60}
          - {arc_m: 200, radius_m: 400, turn: left, cant_mm: 60}
      train: {speed_kmh: 40}
      terrain: {kind: heightfield, amplitude_m: 0.4, wavelength_m: 30}
      trackside:
        masts: {spacing_m: 40, lateral_m: 2.8, side: both}
        platforms: [{from_s_m: 30, to_s_m: 90, side: right, edge_lateral_m: 1.7}]
        trees: {per_100m: 8, min_lateral_m: 6, max_lateral_m: 15}
      objects:
        - {name: crosser, kind: person, height_m: 1.8, at: {s_m: 45, lateral_m: -3}, motion: {lateral_mps: 1.5}}
        - {name: deer, kind: animal, at: {s_m: 70, lateral_m: 0.4}}
        - {name: crate, kind: box, size_m: [1.0, 0.8, 0.6], at: {s_m: 30, lateral_m: 0.0}}
""")


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    path = tmp_path_factory.mktemp("world") / "w.yaml"
    path.write_text(WORLD)
    spec = load_scenario(path)
    return build_case_world(spec, expand(spec)[0])


def test_engines_agree_on_100k_rays(world):
    assert world.triangle_count >= 150_000
    rng = np.random.default_rng(20121)
    n = 100_000
    s = rng.uniform(0.0, 120.0, n)
    origins = world.track.track_point(s, rng.uniform(-2.0, 2.0, n), rng.uniform(1.0, 5.0, n))
    directions = rng.normal(size=(n, 3))
    directions[:, 0] = np.abs(directions[:, 0]) + 0.5  # mostly ahead along the track
    directions[:, 2] = -np.abs(directions[:, 2])        # mostly down at the scene
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    times = rng.uniform(0.0, 4.0, n)  # the crossing person moves
    meshes = world.to_mesh_instances()
    hits = {name: make_engine(name, meshes).cast(origins, directions, times) for name in ("mitsuba", "open3d")}
    a, b = hits["mitsuba"], hits["open3d"]
    assert np.mean(a.hit) > 0.9  # the test looks at the scene, not the sky
    assert np.mean(a.object_id == b.object_id) >= 0.9999
    same = (a.object_id == b.object_id) & a.hit
    close = np.abs(a.t_hit[same] - b.t_hit[same]) <= 1e-3
    assert np.mean(close) >= 0.9999
    ids = set(np.unique(a.object_id[a.hit]).tolist())
    for name in ("crosser", "deer", "crate", "rail_left_head", "sleepers", "ballast", "ground"):
        assert world.object_id(name) in ids, name
