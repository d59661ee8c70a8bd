"""The LiDARs' counter-based noise: Acklam's quantile, numpy and Dr.Jit bit for bit, normal statistics."""

from __future__ import annotations

import numpy as np
from scipy import special, stats

from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.engines.testing import box_mesh
from railcert.sensors.range import streams

KEY = np.uint64(0x5EED_0F_0123456789)


def _quantile_grid() -> np.ndarray:
    """(0, 1) densely, with both tails to the uniforms' extremes (2**-54) and both sides of p_low."""
    tail = np.concatenate([10.0 ** -np.arange(1.0, 16.0, 0.01), [2.0**-54, 2.0**-53]])
    body = np.linspace(1e-6, 1 - 1e-6, 200_001)
    edge = streams._ACKLAM_P_LOW * (1 + np.linspace(-1e-3, 1e-3, 2001))
    u = np.concatenate([tail, 1 - tail[tail < 0.5], body, edge, 1 - edge])
    return u[(u > 0) & (u < 1) & (np.abs(u - 0.5) > 1e-9)]


def test_quantile_is_the_float32_rounding_of_the_normal_quantile():
    u = _quantile_grid()
    z = streams.inverse_normal_cdf(u)
    assert z.dtype == np.float32
    reference = special.ndtri(u)
    relative = np.abs(z.astype(np.float64) - reference) / np.abs(reference)
    assert relative.max() < 1e-6, f"worst u={u[np.argmax(relative)]!r}: relative error {relative.max():.3g}"
    # symmetric: z(1 - u) = -z(u) wherever 1 - u is exact
    exact = u[u >= 0.5]
    np.testing.assert_array_equal(streams.inverse_normal_cdf(1.0 - exact), -streams.inverse_normal_cdf(exact))


def test_log_of_the_tails_matches_numpy():
    x = np.concatenate([10.0 ** -np.arange(0.0, 16.3, 0.003), [2.0**-54]]).astype(np.float32)
    ours = streams._log(x).astype(np.float64)
    np.testing.assert_allclose(ours, np.log(x.astype(np.float64)), rtol=3e-7, atol=1e-7)


def test_normals_are_standard_normal():
    z = streams.normals(KEY, np.arange(1_000_000)).astype(np.float64)
    n = len(z)
    assert abs(z.mean()) < 5 / np.sqrt(n)
    assert abs(z.std() - 1) < 5 / np.sqrt(2 * n)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    # tails: the share beyond 3 sigma as the normal's, within 5 binomial standard deviations
    p3 = 2 * special.ndtr(-3.0)
    assert abs(np.mean(np.abs(z) > 3) - p3) < 5 * np.sqrt(p3 * (1 - p3) / n)


def test_draws_are_order_independent_and_the_counters_independent():
    ids = np.arange(200_000)
    perm = np.random.default_rng(3).permutation(ids)
    full = streams.normals(KEY, ids)
    np.testing.assert_array_equal(streams.normals(KEY, perm), full[perm])
    np.testing.assert_array_equal(streams.normals(KEY, ids[5000:7000]), full[5000:7000])
    second = streams.normals(KEY, ids, 1)
    assert abs(np.corrcoef(full, second)[0, 1]) < 5 / np.sqrt(len(ids))
    mixed = streams.normals(KEY, ids, np.arange(len(ids)) % 2)
    np.testing.assert_array_equal(mixed, np.where(ids % 2 == 1, second, full))
    assert not np.array_equal(streams.normals(KEY + np.uint64(1), ids[:100]), full[:100])


def test_drjit_twin_gives_the_same_bits():
    engine = make_engine("mitsuba", [MeshInstance(0, *box_mesh([4.0, -1.0, 0.0], [6.0, 1.0, 2.0]))])
    hook = engine.fused_trace()
    # the default engine's LLVM variant is part of every install (.ci/setup brings libLLVM): no skip
    assert hook is not None, "the Mitsuba engine has no fused trace here: its LLVM variant did not load"
    dr, m = hook.dr, hook.m
    offset = 123_456
    ids = np.arange(offset, offset + 300_000)
    for counter in (0, 1):
        lanes = dr.arange(m.UInt32, len(ids)) + dr.opaque(m.UInt32, offset)
        ours = streams.normals_dr(dr, m, dr.opaque(m.UInt64, int(KEY)), lanes, counter).numpy()
        reference = streams.normals(KEY, ids, counter)
        assert ours.view(np.uint32).tobytes() == reference.view(np.uint32).tobytes()


# -- Poisson counts (a camera's shot noise) ------------------------------------------------------------------------


def _poisson(mean, ids=None, key=KEY):
    import drjit as dr  # heavy: Dr.Jit's JIT, only for the Poisson tests
    import drjit.llvm as jit  # heavy, as above

    mean = np.asarray(mean, dtype=np.float64)
    ids = np.arange(len(mean)) if ids is None else np.asarray(ids)
    counts = streams.poisson_dr(dr, jit, dr.opaque(jit.UInt64, int(key)), jit.UInt32(ids.astype(np.uint32)),
                                jit.Float64(mean))
    return counts.numpy()


def test_uniforms_drjit_twin_gives_the_same_bits_with_lane_counters():
    import drjit as dr  # heavy, as above
    import drjit.llvm as jit  # heavy, as above

    ids = np.arange(50_000)
    counter = (ids * 7919) % streams.MAX_DRAWS_PER_RAY
    ours = streams.uniforms_dr(jit, dr.opaque(jit.UInt64, int(KEY)), jit.UInt32(ids.astype(np.uint32)),
                               jit.UInt32(counter.astype(np.uint32))).numpy()
    assert ours.tobytes() == streams.uniforms(KEY, ids, counter).tobytes()


def test_poisson_counts_follow_the_poisson_pmf():
    """Chi-square against the pmf on both sides of the inversion/PTRS switch (400,000 draws, fixed key)."""
    n = 400_000
    for mean in (0.4, 3.0, 9.99, 10.0, 31.5, 500.0, 5000.0):
        counts = _poisson(np.full(n, mean))
        assert np.array_equal(counts, np.round(counts)) and counts.min() >= 0
        lo, hi = int(stats.poisson.ppf(1e-4, mean)), int(stats.poisson.isf(1e-4, mean))
        binned = np.clip(counts.astype(np.int64), lo - 1, hi + 1) - (lo - 1)  # below lo, lo..hi, above hi
        observed = np.bincount(binned, minlength=hi - lo + 3)
        pmf = stats.poisson.pmf(np.arange(lo, hi + 1), mean)
        expected = n * np.concatenate([[stats.poisson.cdf(lo - 1, mean)], pmf, [stats.poisson.sf(hi, mean)]])
        keep = expected > 0
        chi2 = stats.chisquare(observed[keep], expected[keep] * observed[keep].sum() / expected[keep].sum())
        assert chi2.pvalue > 1e-3, f"mean={mean}: chi-square p={chi2.pvalue:.3g}"
        assert abs(counts.mean() - mean) < 5 * np.sqrt(mean / n), f"mean={mean}: sample mean {counts.mean()}"
    assert not _poisson(np.zeros(1000)).any()


def test_a_pixels_count_depends_on_its_own_stream_and_mean_only():
    rng = np.random.default_rng(4)
    mean = np.exp(rng.uniform(np.log(0.1), np.log(5000.0), 100_000))
    full = _poisson(mean)
    # any subset, in any order, draws the same counts
    subset = rng.permutation(len(mean))[:7000]
    np.testing.assert_array_equal(_poisson(mean[subset], ids=subset), full[subset])
    # a last-bit change of every mean moves few counts (each one only on a CDF step or an acceptance edge)
    nudged = _poisson(np.nextafter(mean, np.inf))
    assert np.mean(nudged != full) < 1e-3
    # one pixel's mean changed a lot: no other count moves
    changed = mean.copy()
    changed[123] *= 3.0
    moved = np.flatnonzero(_poisson(changed) != full)
    assert set(moved.tolist()) <= {123}
    assert not np.array_equal(_poisson(mean[:100], key=KEY + np.uint64(1)), full[:100])


# -- exact conversions built from int32 ones (the portable AVX2 target has no instruction for them) --------------


def test_float64_of_uint53_is_the_conversion_bit_for_bit():
    import drjit.llvm as jit  # heavy, as above

    rng = np.random.default_rng(53)
    edges = [0, 1, (1 << 26) - 1, 1 << 26, (1 << 27) + 5, (1 << 52) - 1, 1 << 52, (1 << 53) - 1]
    bits = np.concatenate([np.array(edges, dtype=np.uint64), rng.integers(0, 1 << 53, 100_000, dtype=np.uint64)])
    ours = streams.float64_of_uint53_dr(jit, jit.UInt64(bits)).numpy()
    assert ours.tobytes() == bits.astype(np.float64).tobytes()


def test_int64_of_integral_float64_is_the_conversion_for_every_magnitude_below_2_63():
    import drjit as dr  # heavy, as above
    import drjit.llvm as jit  # heavy, as above

    rng = np.random.default_rng(63)
    edges = [0.0, -0.0, 1.0, -1.0, 2.0**31 - 1, 2.0**31, -2.0**31, -2.0**31 - 1, 2.0**32 - 1, 2.0**32, -2.0**32,
             -2.0**32 - 1, 2.0**52 + 1, -(2.0**52) - 1, 2.0**53, 2.0**62, -(2.0**62), 2.0**63 - 1024, -(2.0**63)]
    values = np.concatenate([np.array(edges), np.floor(rng.uniform(-1e7, 1e7, 50_000)),
                             np.floor(rng.uniform(-2.0**62, 2.0**62, 50_000)),
                             np.floor(np.ldexp(rng.uniform(-1.0, 1.0, 50_000), rng.integers(0, 63, 50_000)))])
    ours = streams.int64_of_integral_float64_dr(dr, jit, jit.Float64(values)).numpy()
    np.testing.assert_array_equal(ours, values.astype(np.int64))
