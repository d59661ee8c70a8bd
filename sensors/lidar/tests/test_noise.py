"""Noise model, thesis eq. 6.2, and the wall experiment of §6.3.1.1 (Figures 52-53), with fixed seeds."""

import numpy as np
import pytest
from scipy import stats

from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.lidar import LidarSpecError, draw_laser_bias, simulate, velodyne_spec
from railcert.sensors.lidar.testing import static_pose_fn, wall_x
from railcert.sensors.range import FrameRequest, SceneOptics

WALL_M = 3.0


@pytest.fixture(scope="module")
def wall_engine():
    """The thesis's wall three metres in front of the scanner (a 3 m x 40 m x 30 m plane x = 3)."""
    return make_engine("open3d", [MeshInstance(0, *wall_x(WALL_M, 20.0, -15.0, 15.0))])


def _scan(spec, engine, rng_seed=11, bias=None, bias_seed=5):
    if bias is None and spec.noise:
        bias = draw_laser_bias(spec, np.random.default_rng(bias_seed))
    return simulate(spec, engine, static_pose_fn(np.eye(4)), scene=SceneOptics(reflectivity_by_object=np.array([0.6])),
                    request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(rng_seed), laser_bias_m=bias))


def test_wall_errors_have_the_configured_mean_and_spread(wall_engine):
    spec = velodyne_spec()
    frame = _scan(spec, wall_engine)
    p = frame.points
    lasers = p["laser_id"].astype(int)
    error = p["distance_noisy_m"].astype(np.float64) - p["distance_m"]
    residual = error - frame.laser_bias_m[lasers]
    assert len(p) > 40_000
    # epsilon_ray ~ N(0, 0.02 m): Kolmogorov-Smirnov and a chi-square variance test
    assert stats.kstest(residual / spec.sigma_ray_m, "norm").pvalue > 0.01
    chi2 = float(np.sum(residual**2) / spec.sigma_ray_m**2)
    dof = len(residual)
    assert stats.chi2.sf(chi2, dof) > 0.005 and stats.chi2.cdf(chi2, dof) > 0.005
    assert abs(residual.mean()) < 4 * spec.sigma_ray_m / np.sqrt(dof)
    # per-laser bias visible as distinct per-laser means (one-way ANOVA), each at its drawn bias
    groups = [error[lasers == k] for k in np.unique(lasers)]
    assert len(groups) >= 40
    assert stats.f_oneway(*groups).pvalue < 1e-12
    for k in np.unique(lasers):
        e = error[lasers == k]
        assert abs(e.mean() - frame.laser_bias_m[k]) < 5 * spec.sigma_ray_m / np.sqrt(len(e)), k


def test_bias_is_drawn_from_n_0_sigma_bias_per_instance():
    spec = velodyne_spec()
    assert spec.sigma_bias_m == pytest.approx(0.065903, abs=5e-7)  # from 64e_utexas.yaml's dist_correction
    biases = np.concatenate([draw_laser_bias(spec, np.random.default_rng(seed)) for seed in range(300)])
    assert stats.kstest(biases / spec.sigma_bias_m, "norm").pvalue > 0.01
    chi2 = float(np.sum(biases**2) / spec.sigma_bias_m**2)
    assert stats.chi2.sf(chi2, len(biases)) > 0.005 and stats.chi2.cdf(chi2, len(biases)) > 0.005
    # one instance: same stream state -> same bias; it is a per-instance, not per-frame, quantity
    np.testing.assert_array_equal(draw_laser_bias(spec, np.random.default_rng(3)), draw_laser_bias(spec, np.random.default_rng(3)))


def test_normal_distance_to_the_wall(wall_engine):
    """Figure 53: the normal distance of a noisy point is the range error times the beam's cosine to the normal."""
    frame = _scan(velodyne_spec(), wall_engine)
    p = frame.points
    u = frame.xyz() / p["distance_m"][:, None]
    normal_distance = p["x_noisy_m"].astype(np.float64) - WALL_M
    error = p["distance_noisy_m"].astype(np.float64) - p["distance_m"]
    np.testing.assert_allclose(normal_distance, error * u[:, 0], atol=2e-5)
    # obliquely hit points have smaller normal distances than range errors
    assert np.mean(np.abs(normal_distance)) < np.mean(np.abs(error))


def test_same_bias_across_frames_new_ray_noise(wall_engine):
    spec = velodyne_spec("velodyne-vlp16", sigma_bias_m=0.05)
    bias = draw_laser_bias(spec, np.random.default_rng(8))
    a = _scan(spec, wall_engine, rng_seed=1, bias=bias)
    b = _scan(spec, wall_engine, rng_seed=2, bias=bias)
    c = simulate(spec, wall_engine, static_pose_fn(np.eye(4)),
                 scene=SceneOptics(reflectivity_by_object=np.array([0.6])),
                 request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(1),
                                      rng_bias=np.random.default_rng(8)))
    np.testing.assert_array_equal(a.points, c.points)  # rng_bias in the same state == the drawn bias
    np.testing.assert_array_equal(a.points["distance_m"], b.points["distance_m"])
    assert not np.array_equal(a.points["distance_noisy_m"], b.points["distance_noisy_m"])
    np.testing.assert_array_equal(a.laser_bias_m, b.laser_bias_m)


def test_noise_off_gives_clean_noisy_columns(wall_engine):
    frame = _scan(velodyne_spec(noise=False), wall_engine, bias=None)
    p = frame.points
    assert len(p) > 0
    np.testing.assert_array_equal(p["distance_noisy_m"], p["distance_m"])
    for axis in "xyz":
        np.testing.assert_array_equal(p[f"{axis}_noisy_m"], p[f"{axis}_m"])
    assert np.all(frame.laser_bias_m == 0)


def test_noise_needs_explicit_streams(wall_engine):
    spec = velodyne_spec()
    with pytest.raises(LidarSpecError, match="laser_bias_m=draw_laser_bias"):
        simulate(spec, wall_engine, static_pose_fn(np.eye(4)),
                 scene=SceneOptics(reflectivity_by_object=np.array([0.6])),
                 request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(0)))
    with pytest.raises(LidarSpecError, match="rng must be a numpy.random.Generator"):
        simulate(spec, wall_engine, static_pose_fn(np.eye(4)),
                 scene=SceneOptics(reflectivity_by_object=np.array([0.6])),
                 request=FrameRequest(start_time_s=0.0, rng=None, laser_bias_m=np.zeros(64)))
    with pytest.raises(LidarSpecError, match=r"laser_bias_m must have shape \(64,\)"):
        simulate(spec, wall_engine, static_pose_fn(np.eye(4)),
                 scene=SceneOptics(reflectivity_by_object=np.array([0.6])),
                 request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(0), laser_bias_m=np.zeros(16)))


def test_same_seeds_same_bytes(wall_engine):
    spec = velodyne_spec("velodyne-vlp16", sigma_bias_m=0.05)
    a = _scan(spec, wall_engine, rng_seed=4)
    b = _scan(spec, wall_engine, rng_seed=4)
    assert a.points.tobytes() == b.points.tobytes()
