"""The static-world cache (railcert.harness.world.static_cache): a hit is byte for byte a fresh build."""

import dataclasses

import numpy as np
import pytest

from railcert.harness.scenario.model import TerrainSpec
from railcert.harness.world import build_world
from railcert.harness.expand import ballast_rng
from railcert.harness.world import static_cache
from railcert.harness.world import world as world_module
from railcert.harness.world.track_geometry import build_ballast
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


def _static_names(world) -> set:
    return {obj.name for obj in world.objects if obj.geometry_key is not None}


def test_with_the_campaign_ballast_stream_the_whole_static_world_is_shared_and_keyed(busy_spec):
    spec = _flat_busy(busy_spec)
    one = build_world(spec, rng=np.random.default_rng(1), ballast_rng=ballast_rng(7))
    two = build_world(spec, rng=np.random.default_rng(2), ballast_rng=ballast_rng(7))  # another case
    keyed = _static_names(one)
    assert {"ground", "ballast", "sleepers", "rail_left", "rail_right_head"} <= keyed and keyed == _static_names(two)
    assert not any(name.startswith("tree_") for name in keyed) and "stone" not in keyed
    by_name = {obj.name: obj for obj in two.objects}
    differ = set()
    for obj in one.objects:
        if (obj.vertices.tobytes(), obj.faces.tobytes()) != (by_name[obj.name].vertices.tobytes(),
                                                             by_name[obj.name].faces.tobytes()):
            differ.add(obj.name)
        assert obj.geometry_key == by_name[obj.name].geometry_key
    # keyed: shared; the trees and the objects: the case's draws
    assert not differ & keyed and "stone" in differ and any(name.startswith("tree_") for name in differ)
    instances = one.to_mesh_instances()
    assert [m.geometry_key for m in instances] == [obj.geometry_key for obj in one.objects]
    static_cache.clear_static_parts()  # a hit is what building it gives
    assert _arrays(build_world(spec, rng=np.random.default_rng(2), ballast_rng=ballast_rng(7))) == _arrays(two)


def test_another_campaign_seed_is_another_ballast_and_without_the_stream_nothing_is_keyed(busy_spec):
    spec = _flat_busy(busy_spec)
    seven = build_world(spec, rng=np.random.default_rng(1), ballast_rng=ballast_rng(7))
    eight = build_world(spec, rng=np.random.default_rng(1), ballast_rng=ballast_rng(8))
    assert seven.objects[1].name == "ballast" and seven.objects[1].geometry_key != eight.objects[1].geometry_key
    assert seven.objects[1].vertices.tobytes() != eight.objects[1].vertices.tobytes()
    assert seven.objects[0].geometry_key == eight.objects[0].geometry_key  # the ground does not draw
    alone = build_world(spec, rng=np.random.default_rng(1))
    assert _static_names(alone) == set()
    # then the ballast is the case's own draw, from its world stream's first child, as before the campaign stream
    frames = alone.track.frame_at(world_module._stations(alone.track, *alone.section_s_m))
    expected = build_ballast(alone.bed, frames, np.random.default_rng(1).spawn(4)[0])[0]
    assert alone.objects[1].vertices.tobytes() == expected.vertices.tobytes()
