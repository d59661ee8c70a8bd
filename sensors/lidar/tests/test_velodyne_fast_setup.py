"""The fused frame's per-frame set-up (issue 15): what it keeps across frames changes no frame.

``railcert.sensors.lidar.velodyne_fast`` makes the scene's tables, the laser bias and the spec's constants
into Dr.Jit arrays once per content; a scene with other reflectivities, classes or colours, another bias
or a changed constant must still give the general path's frame byte for byte, and an array changed in
place after a frame must not reach the next frame through the cache.
"""

import numpy as np
import pytest

from railcert.harness.frames import pose_matrix, rotation_rpy
from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.engines.testing import box_mesh, grid_mesh
from railcert.sensors.lidar import draw_laser_bias, simulate, velodyne_fast, velodyne_spec
from railcert.sensors.lidar.testing import assert_same_frame, linear_pose_fn
from railcert.sensors.range import FrameRequest, SceneOptics, device

MESHES = [
    MeshInstance(0, *grid_mesh(8, 8, 400.0, 400.0)),
    MeshInstance(1, *box_mesh([8.0, -2.0, 0.0], [12.0, 2.0, 1.6])),
    MeshInstance(2, *box_mesh([-20.0, 5.0, 0.0], [-18.0, 9.0, 4.0])),
]
POSE = linear_pose_fn(pose_matrix(rotation_rpy(0.0, -0.01, 0.2), [0.0, 0.0, 1.8]), [10.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def engines():
    return make_engine("mitsuba", MESHES), make_engine("mitsuba", MESHES, fused=False)


def _scene(reflectivity, classes=(0, 3, 5), rgb=((10, 20, 30), (40, 50, 60), (70, 80, 90))):
    return SceneOptics(reflectivity_by_object=np.array(reflectivity, dtype=np.float32),
                       semantic_class_by_object=np.array(classes, dtype=np.int16),
                       rgb_by_object=np.array(rgb, dtype=np.uint8), object_table=[])


def _pair(engines, spec, scene, bias, start_s=0.2):
    return tuple(simulate(spec, engine, POSE, scene=scene,
                          request=FrameRequest(start_time_s=start_s, rng=np.random.default_rng(3), laser_bias_m=bias))
                 for engine in engines)


def test_other_scenes_biases_and_constants_give_their_own_frames(engines):
    spec = velodyne_spec(model="velodyne-vlp16", noise=True)
    bias = draw_laser_bias(spec, np.random.default_rng(1))
    frames = []
    for scene, b, s in ((_scene([0.3, 0.9, 0.6]), bias, spec),
                        (_scene([0.3, 0.0, 0.6]), bias, spec),  # a black box returns nothing (eq. 6.1: rho > 0)
                        (_scene([0.3, 0.9, 0.6], classes=(0, 4, 5), rgb=((1, 2, 3), (4, 5, 6), (7, 8, 9))), bias, spec),
                        (_scene([0.3, 0.9, 0.6]), bias + 0.01, spec),
                        (_scene([0.3, 0.9, 0.6]), bias, velodyne_spec(model="velodyne-vlp16", noise=True,
                                                                      min_range_m=11.0)),
                        (_scene([0.3, 0.9, 0.6]), bias, spec)):  # the first again: the cached arrays
        fused, general = _pair(engines, s, scene, b)
        assert_same_frame(fused, general)
        frames.append(fused)
    points = [frame.points for frame in frames]
    assert points[5].tobytes() == points[0].tobytes()
    assert len(points[1]) < len(points[0]) and 1 not in points[1]["object_id"] and 1 in points[0]["object_id"]
    assert not np.array_equal(points[2]["semantic_class"], points[0]["semantic_class"])
    assert not np.array_equal(points[2]["r"], points[0]["r"])
    assert not np.array_equal(points[3]["distance_noisy_m"], points[0]["distance_noisy_m"])
    assert len(points[4]) < len(points[0])


def test_a_cached_table_is_a_copy_of_its_content():
    import drjit as dr  # heavy: only this test builds Dr.Jit arrays itself
    import mitsuba as mi  # heavy: the engine's variant

    m = mi
    values = np.array([0.25, 0.5, 0.75], dtype=np.float32)
    first = device.device_array_by_content(m.Float, values)
    assert device.device_array_by_content(m.Float, values.copy()) is first  # the same content, the same array
    values[1] = 0.125  # changed in place after its array was made
    assert device.device_array_by_content(m.Float, values) is not first
    assert dr.gather(m.Float, first, m.UInt32(1))[0] == 0.5  # the cached array kept its own copy
    assert device.device_array_by_content(m.Float, values.astype(np.float64)) is not device.device_array_by_content(
        m.Float, values)  # dtype is part of the key


def test_constants_are_shared_by_value_and_role_only():
    import mitsuba as mi  # heavy: the engine's variant
    import drjit as dr  # heavy: opaque scalars

    m = mi
    a = device.opaque_constant(dr, m, 120.0, "max_range_m")
    assert device.opaque_constant(dr, m, np.float64(120.0), "max_range_m") is a
    assert device.opaque_constant(dr, m, 120.0, "d_upper_m") is not a
    assert device.opaque_constant(dr, m, -0.0, "slope") is not device.opaque_constant(dr, m, 0.0, "slope")
    assert device.opaque_constant(dr, m, 0.1, "sigma_ray_m")[0] == float(np.float32(0.1))
    first = device.opaque_index(dr, m, 0, "first")
    assert device.opaque_index(dr, m, np.int64(0), "first") is first and first[0] == 0
    assert device.opaque_index(dr, m, 0, "first_ray") is not first  # another role, another variable
    assert device.opaque_index(dr, m, 2082, "n_seq")[0] == 2082


def test_the_block_poses_reach_the_kernel_either_way(engines, monkeypatch):
    # written through Dr.Jit's numpy view (the default here) or copied into aligned numpy memory (the fallback)
    spec = velodyne_spec(model="velodyne-hdl32e", noise=True)
    bias = draw_laser_bias(spec, np.random.default_rng(2))
    scene = _scene([0.3, 0.9, 0.6])
    fused, general = _pair(engines, spec, scene, bias, start_s=0.45)
    assert_same_frame(fused, general)
    monkeypatch.setattr(device, "numpy_view_writes_through", lambda dr, m: False)
    fallback, _ = _pair(engines, spec, scene, bias, start_s=0.45)
    assert_same_frame(fallback, general)
