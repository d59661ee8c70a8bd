"""The static-world cache (railcert.harness.world.static_cache): a hit is byte for byte a fresh build."""

import dataclasses

import numpy as np
import pytest

from railcert.harness.scenario.model import TerrainSpec
from railcert.harness.world import build_world
from railcert.harness.world import static_cache
from railcert.harness.world.primitives import Part


def _flat_busy(busy_spec):
    """The busy spec (curves, cant, masts, a signal, a platform, trees, three objects) on flat terrain."""
    return dataclasses.replace(busy_spec(), terrain=TerrainSpec())


def _arrays(world) -> list:
    return [(obj.name, obj.vertices.tobytes(), obj.faces.tobytes(), obj.material) for obj in world.objects]


@pytest.fixture(autouse=True)
def cold_cache():
    static_cache.clear_static_parts()
    yield
    static_cache.clear_static_parts()


def test_a_world_built_from_the_cache_is_the_world_built_cold(busy_spec):
    spec = _flat_busy(busy_spec)
    cold = _arrays(build_world(spec, rng=np.random.default_rng(5)))
    assert len(static_cache._PARTS) == 1
    warm = _arrays(build_world(spec, rng=np.random.default_rng(5)))
    assert warm == cold
    other_seed = build_world(spec, rng=np.random.default_rng(6))  # another case of the same campaign
    assert len(static_cache._PARTS) == 1
    static_cache.clear_static_parts()
    assert _arrays(build_world(spec, rng=np.random.default_rng(6))) == _arrays(other_seed)


def test_the_ballast_trees_and_objects_stay_per_case(busy_spec):
    spec = _flat_busy(busy_spec)
    one = {obj.name: obj.vertices.tobytes() for obj in build_world(spec, rng=np.random.default_rng(1)).objects}
    two = {obj.name: obj.vertices.tobytes() for obj in build_world(spec, rng=np.random.default_rng(2)).objects}
    differ = {name for name in one if one[name] != two.get(name)}
    assert {"ballast", "stone"} <= differ and any(name.startswith("tree_") for name in differ)
    assert not differ & {"ground", "sleepers", "rail_left", "rail_right", "rail_left_head", "rail_right_head"}


def test_a_drawn_terrain_is_part_of_the_key(busy_spec):
    first = build_world(busy_spec(), rng=np.random.default_rng(1))  # heightfield terrain, masts on it
    second = build_world(busy_spec(), rng=np.random.default_rng(2))
    assert len(static_cache._PARTS) == 2  # the draws differ: two static worlds
    assert first.objects[0].vertices.tobytes() != second.objects[0].vertices.tobytes()
    static_cache.clear_static_parts()
    assert _arrays(build_world(busy_spec(), rng=np.random.default_rng(2))) == _arrays(second)


def test_a_case_cannot_change_what_the_next_case_gets(straight_spec):
    world = build_world(straight_spec(), rng=np.random.default_rng(3), section_m=40.0)
    cached = static_cache._PARTS[next(iter(static_cache._PARTS))]
    assert all(not part.vertices.flags.writeable and not part.faces.flags.writeable for part in cached)
    assert not np.shares_memory(world.objects[0].vertices, cached[0].vertices)


def test_the_cache_is_bounded_and_keys_hash_every_input():
    built = []

    def build(n):
        return lambda: built.append(n) or [Part(f"p{n}", "ground", np.zeros((3, 3)), np.zeros((1, 3), np.int32), None)]

    keys = [static_cache.static_key("track", float(n), np.arange(n)) for n in range(static_cache.MAX_ENTRIES + 1)]
    for n, key in enumerate(keys):
        static_cache.static_parts(key, build(n))
    assert len(static_cache._PARTS) == static_cache.MAX_ENTRIES and keys[0] not in static_cache._PARTS
    static_cache.static_parts(keys[-1], build(99))
    assert 99 not in built
    assert static_cache.static_key(1) != static_cache.static_key(1.0)
    assert static_cache.static_key(np.zeros(2)) != static_cache.static_key(np.zeros((1, 2)))
    assert static_cache.static_key(np.zeros(2)) != static_cache.static_key(np.zeros(2, np.float32))
