"""Mitsuba's scene of keyed static instances, kept per process (issue 15): the casts of one scene, built once."""

from __future__ import annotations

import numpy as np
import pytest

from railcert.sensors.engines import MeshInstance, make_engine, mitsuba_engine
from railcert.sensors.engines.testing import box_mesh, icosphere


@pytest.fixture(autouse=True)
def no_kept_scenes():
    mitsuba_engine.clear_shared_scenes()
    yield
    mitsuba_engine.clear_shared_scenes()


def _world(key: str = "k") -> list[MeshInstance]:
    """A ground box and spheres with keys (the static world), two spheres and a box without (a case's objects)."""
    keyed = [MeshInstance(0, *box_mesh([-20.0, -20.0, -1.0], [20.0, 20.0, 0.0]), geometry_key=f"{key}/ground")]
    # 4 x 5,120 keyed triangles against 412 of the case's own: below MAX_OWN_FRACTION, so two scenes
    keyed += [MeshInstance(i, *icosphere(4, 0.6, [3.0 * i - 6.0, 2.0, 0.6]), geometry_key=f"{key}/{i}")
              for i in range(1, 5)]
    own = [MeshInstance(7, *icosphere(2, 0.5, [0.0, -2.0, 0.5])), MeshInstance(8, *icosphere(1, 0.3, [-3.0, 2.0, 1.4])),
           MeshInstance(9, *box_mesh([2.0, -3.0, 0.0], [2.8, -2.2, 0.9]))]
    return keyed + own


def _plain(meshes: list[MeshInstance]) -> list[MeshInstance]:
    return [MeshInstance(m.object_id, m.vertices, m.faces, m.motion) for m in meshes]


def _rays(count: int = 4000, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    origins = np.tile([0.0, 0.0, 6.0], (count, 1)) + rng.normal(0.0, 0.5, (count, 3))
    directions = np.column_stack([rng.uniform(-1, 1, count), rng.uniform(-1, 1, count), -np.ones(count)])
    return origins, directions / np.linalg.norm(directions, axis=1, keepdims=True)


def _fields(hits) -> list[bytes]:
    return [hits.t_hit.tobytes(), hits.object_id.tobytes(), hits.primitive_id.tobytes(), hits.normal.tobytes(),
            hits.uv.tobytes()]


@pytest.mark.parametrize("coherent", [True, False])
def test_keyed_instances_give_bit_for_bit_the_casts_of_one_scene(coherent):
    origins, directions = _rays()
    keyed = make_engine("mitsuba", _world(), coherent=coherent)
    plain = make_engine("mitsuba", _plain(_world()), coherent=coherent)
    assert len(keyed._groups) == 2 and len(plain._groups) == 1
    hits = keyed.cast(origins, directions)
    assert set(np.unique(hits.object_id)) >= {0, 1, 7, 8, 9}  # both scenes are hit, the case's objects in front
    assert _fields(hits) == _fields(plain.cast(origins, directions))
    assert keyed.cast_raw(origins, directions).tobytes() == plain.cast_raw(origins, directions).tobytes()


def test_with_a_moving_instance_the_nearest_hit_is_over_both_scenes_and_the_actor():
    def motion(times):
        poses = np.tile(np.eye(4), (len(times), 1, 1))
        poses[:, :3, 3] = np.column_stack([np.asarray(times) * 2.0, np.zeros(len(times)), np.full(len(times), 0.5)])
        return poses

    actor = MeshInstance(12, *icosphere(2, 0.5, [0.0, 0.0, 0.0]), motion=motion)
    origins, directions = _rays()
    times = np.linspace(0.0, 1.0, len(origins))
    keyed = make_engine("mitsuba", [*_world(), actor])
    plain = make_engine("mitsuba", [*_plain(_world()), actor])
    hits = keyed.cast(origins, directions, times)
    assert 12 in hits.object_id
    assert _fields(hits) == _fields(plain.cast(origins, directions, times))


def test_the_scene_of_the_keyed_instances_is_built_once_per_process_and_bounded():
    first, second = make_engine("mitsuba", _world()), make_engine("mitsuba", _world())
    assert first._groups[0] is second._groups[0] and first._groups[1] is not second._groups[1]
    other = make_engine("mitsuba", _world("other"))
    assert other._groups[0] is not first._groups[0]
    for n in range(mitsuba_engine.MAX_SHARED_SCENES):
        make_engine("mitsuba", _world(f"more{n}"))
    assert len(mitsuba_engine._SHARED_GROUPS) == mitsuba_engine.MAX_SHARED_SCENES
    assert make_engine("mitsuba", _world())._groups[0] is not first._groups[0]  # the oldest went out
    # the same keys under other object ids are another scene (the ids are in its tables)
    renumbered = [MeshInstance(m.object_id + 20, m.vertices, m.faces, geometry_key=m.geometry_key)
                  for m in _world("more0")[:5]]
    hits = make_engine("mitsuba", renumbered).cast([[0.0, 0.0, 5.0]], [[0.0, 0.0, -1.0]])
    assert hits.object_id.tolist() == [20]


def test_an_exact_tie_between_the_two_scenes_goes_to_the_static_world():
    vertices, faces = box_mesh([-1.0, -1.0, -1.0], [1.0, 1.0, 0.0])
    bulk = MeshInstance(9, *icosphere(3, 0.5, [5.0, 5.0, 5.0]), geometry_key="bulk")  # keeps the own part small
    ray = ([[0.2, 0.1, 2.0]], [[0.0, 0.0, -1.0]])
    alone = make_engine("mitsuba", [MeshInstance(3, vertices, faces)]).cast(*ray).t_hit
    for keyed_id, own_id in ((3, 4), (4, 3)):
        meshes = [MeshInstance(keyed_id, vertices, faces, geometry_key="floor"), bulk,
                  MeshInstance(own_id, vertices, faces)]
        engine = make_engine("mitsuba", meshes)
        hits = engine.cast(*ray)
        assert len(engine._groups) == 2
        assert hits.object_id.tolist() == [keyed_id] and hits.t_hit.tobytes() == alone.tobytes()


def test_a_large_own_part_keeps_one_scene_of_everything():
    meshes = _world()
    own_triangles = sum(len(m.faces) for m in meshes if m.geometry_key is None)
    keyed_triangles = sum(len(m.faces) for m in meshes if m.geometry_key is not None)
    assert own_triangles <= mitsuba_engine.MAX_OWN_FRACTION * keyed_triangles
    big = MeshInstance(10, *icosphere(4, 0.4, [6.0, -2.0, 0.4]))  # 5,120 more of the case's own
    engine = make_engine("mitsuba", [*meshes, big])
    assert len(engine._groups) == 1 and not mitsuba_engine._SHARED_GROUPS
    origins, directions = _rays()
    plain = make_engine("mitsuba", _plain([*meshes, big]))
    assert _fields(engine.cast(origins, directions)) == _fields(plain.cast(origins, directions))


def test_a_key_is_a_string_on_a_static_instance():
    vertices, faces = box_mesh([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"MeshInstance 1: geometry_key=5 must be a str on a static instance"):
        MeshInstance(1, vertices, faces, geometry_key=5)
    with pytest.raises(ValueError, match=r"geometry_key='k' must be a str on a static instance, or None"):
        MeshInstance(1, vertices, faces, motion=lambda t: np.tile(np.eye(4), (len(t), 1, 1)), geometry_key="k")


@pytest.mark.parametrize("coherent", [True, False])
def test_a_scene_of_many_instances_is_one_mesh_with_the_hits_of_a_mesh_per_instance(coherent):
    # dr.freeze traverses every Mitsuba shape at each replay of a fused sensor kernel, so a scene's instances are
    # one mesh; its hits must be those of the scene of one mesh per instance, bit for bit
    import drjit as dr
    import mitsuba as mi

    meshes = _plain(_world())
    engine = make_engine("mitsuba", meshes, coherent=coherent)
    assert [len(group.scene.shapes()) for group in engine._groups] == [1]
    with mitsuba_engine._variant_scope(mi, engine.variant):
        m = getattr(mi, engine.variant)
        reference = mi.load_dict({"type": "scene", **{f"s{i}": engine._mesh(f"s{i}", inst.vertices, inst.faces)
                                                      for i, inst in enumerate(meshes)}}, optimize=False)
        origins, directions = (a.astype(np.float32) for a in _rays())
        pi = reference.ray_intersect_preliminary(engine._ray(origins, directions), coherent=coherent)
        valid = pi.is_valid().numpy()
        shape = dr.reinterpret_array(m.UInt32, pi.shape).numpy()
        registry = dr.reinterpret_array(m.UInt32, reference.shapes_dr()).numpy()
        instance_of = {int(r): int(s.id()[1:]) for r, s in zip(registry, reference.shapes())}
        t, prim, uv = pi.t.numpy(), pi.prim_index.numpy(), np.stack([c.numpy() for c in pi.prim_uv], axis=1)
    hits = engine.cast(origins, directions)
    assert valid.mean() > 0.5 and len({instance_of[int(s)] for s in shape[valid]}) == len(meshes)
    assert hits.t_hit.tobytes() == t.tobytes()
    ids = np.array([meshes[instance_of[int(s)]].object_id if ok else -1 for s, ok in zip(shape, valid)])
    assert np.array_equal(hits.object_id, ids)
    assert np.array_equal(hits.primitive_id, np.where(valid, prim.astype(np.int32), -1))
    assert hits.uv[valid].tobytes() == uv[valid].tobytes()
