"""Order-independent random numbers of the LiDARs (per ray) and the cameras (per pixel): counter-based streams.

The LiDAR simulations keep a ray's randomness independent of which other
rays are simulated, so time slices merge byte for byte into the single pass
(thesis §6.5.2), and so a fused kernel can draw a ray's numbers where it
computes the ray (:mod:`railcert.sensors.lidar.velodyne_fast`).  A frame draws
exactly one 64-bit key from its generator per use (:func:`draw_key`: the
noise key, then the weather key) and derives every other number from it by
position:

.. math::

    u(k, p, j) = \\mathrm{mix}\\big(k + \\gamma\\,(p\\,2^{20} + j + 1)\\big) / 2^{64},

the ``(p 2^20 + j)``-th output of the SplitMix64 generator seeded with ``k``
(Steele, Lea and Flood, "Fast splittable pseudorandom number generators",
OOPSLA 2014, doi:10.1145/2660193.2660195: ``gamma = 0x9E3779B97F4A7C15`` and
the MurmurHash3-style finaliser ``mix``; SplitMix64 passes TestU01's BigCrush).
SplitMix64 is a counter-based generator -- its i-th output is a pure function
of the seed and i -- so ray ``p``'s draw ``j`` can be computed for any subset
of rays, in any order (the idea of Salmon et al., "Parallel random numbers: as
easy as 1, 2, 3", SC 2011, doi:10.1145/2063384.2063405).  ``p`` is the ray's
firing position in the full scan, ``j < 2**20`` its draw counter.

Eq. 6.2's normal of a ray is :func:`normals`: the inverse normal CDF of its
uniform (:func:`inverse_normal_cdf`), computed with IEEE-754's correctly
rounded operations only (``+ - * /``, ``sqrt``, integer and bit operations),
so numpy here and the Dr.Jit kernels (:func:`normals_dr`, the same operations
in the same order) give the same bits on every CPU.

A camera's photon shot noise is :func:`poisson_dr`: pixel ``p``'s count from its own
stream ``u(k, p, j)``, by inversion below a mean of 10 and by Hörmann's
transformed rejection (PTRS) above, so a pixel's count depends only on the key,
the pixel and its own mean -- a last-bit change of one pixel's mean changes at
most that pixel's count, and only where its uniform lies at the edge of an
acceptance or a CDF step.

Nothing here touches a global random state.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["MAX_DRAWS_PER_RAY", "POISSON_PTRS_MIN_MEAN", "draw_key", "float64_of_uint53_dr",
           "int64_of_integral_float64_dr", "inverse_normal_cdf", "normals", "normals_dr", "poisson_dr", "uniforms",
           "uniforms_dr"]

#: Draw counters per ray (``j`` in ``[0, 2**20)``).
MAX_DRAWS_PER_RAY = 1 << 20
_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_SHIFT = np.uint64(20)


def draw_key(rng: np.random.Generator) -> np.uint64:
    """A frame's key (noise or weather): exactly one ``rng.integers(0, 2**64, dtype=uint64)`` draw.

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    numpy.uint64
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng={type(rng).__name__}: a frame's key (noise, weather) is drawn from a "
                        "numpy.random.Generator; pass the frame's FrameRequest.rng")
    return np.uint64(rng.integers(0, 2**64, dtype=np.uint64))


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64's output function (in place on a uint64 array; wraps modulo 2**64)."""
    z ^= z >> _S30
    z *= _M1
    z ^= z >> _S27
    z *= _M2
    z ^= z >> _S31
    return z


def uniforms(key: np.uint64, ray_ids: npt.ArrayLike, counter: npt.ArrayLike) -> np.ndarray:
    """Uniform numbers in the open interval (0, 1), one per ``(ray_ids[i], counter[i])``.

    Parameters
    ----------
    key : numpy.uint64 or int
        From :func:`draw_key`.
    ray_ids : array_like of int, shape (N,)
        Firing positions in the full scan (>= 0).
    counter : int or array_like of int, shape (N,)
        Draw number of each ray, ``0 <= counter < MAX_DRAWS_PER_RAY``.

    Returns
    -------
    ndarray of shape (N,), float64
        ``((mix(...) >> 11) + 0.5) / 2**53``: 53 random bits, never 0 or 1 (safe under ``log``).
    """
    ray = np.asarray(ray_ids, dtype=np.int64)
    j = np.broadcast_to(np.asarray(counter, dtype=np.int64), ray.shape)
    if ray.size and (ray.min() < 0 or j.min() < 0 or j.max() >= MAX_DRAWS_PER_RAY):
        raise ValueError(f"ray ids must be >= 0 and draw counters in [0, {MAX_DRAWS_PER_RAY})")
    index = (ray.astype(np.uint64) << _SHIFT) + j.astype(np.uint64) + np.uint64(1)
    z = np.uint64(key) + index * _GAMMA
    _mix(z)
    return ((z >> _S11).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)


# -- eq. 6.2's normals: Acklam's inverse normal CDF on basic IEEE operations ------------------------------------
# P. J. Acklam, "An algorithm for computing the inverse normal cumulative distribution function" (2003; the
# coefficients as published on his web page and reproduced in many libraries): relative error below 1.15e-9
# over (0, 1), checked against scipy.special.ndtri in sensors/range/tests/test_streams.py.
_ACKLAM_A = (-3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02, 1.383577518672690e+02,
             -3.066479806614716e+01, 2.506628277459239e+00)
_ACKLAM_B = (-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02, 6.680131188771972e+01,
             -1.328068155288572e+01)
_ACKLAM_C = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00, -2.549732539343734e+00,
             4.374664141464968e+00, 2.938163982698783e+00)
_ACKLAM_D = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00, 3.754408661907416e+00)
_ACKLAM_P_LOW = 0.02425
#: log(m) = 2 artanh(s) = 2 (s + s^3/3 + ... + s^9/9), s = (m - 1)/(m + 1), |s| <= 0.1716 for m in
#: [sqrt(1/2), sqrt(2)): the first omitted term, 2 s^11/11, is below 3e-9 of log(m), under float32's rounding.
_ARTANH_COEFFICIENTS = tuple(1.0 / k for k in (9, 7, 5, 3))
_LN2 = 0.6931471805599453
_SQRT2 = 1.4142135623730951
_F32 = np.float32


def _horner(coefficients: tuple[float, ...], x: object, last: object = None) -> object:
    """``((c0 x + c1) x + ...) x + c_n``, plus ``* x + last`` when given: one multiply and one add per step.

    Works on numpy arrays and Dr.Jit arrays of the same precision alike (float64 / ``Float64`` for the
    central region, float32 / ``Float`` for the tails; both round the Python floats to that precision; no
    fused multiply-add: the same rounding in both).
    """
    value = coefficients[0] * x + coefficients[1]
    for c in coefficients[2:]:
        value = value * x + c
    if last is not None:
        value = value * x + last
    return value


def _log(x: np.ndarray) -> np.ndarray:
    """Natural logarithm of positive normal float32 ``x`` (N,) from its exponent and an artanh series."""
    bits = np.ascontiguousarray(x, dtype=np.float32).view(np.uint32)
    exponent = (bits >> np.uint32(23)).astype(np.int32) - 127
    mantissa = ((bits & np.uint32(0x007FFFFF)) | np.uint32(0x3F800000)).view(np.float32)  # [1, 2)
    high = mantissa > _F32(_SQRT2)
    mantissa = np.where(high, mantissa * _F32(0.5), mantissa)  # exact: to [sqrt(1/2), sqrt(2))
    exponent = exponent + high
    s = (mantissa - _F32(1.0)) / (mantissa + _F32(1.0))
    s2 = s * s
    series = _horner(_ARTANH_COEFFICIENTS, s2, 1.0)
    return exponent.astype(np.float32) * _F32(_LN2) + _F32(2.0) * s * series


def inverse_normal_cdf(u: npt.ArrayLike) -> np.ndarray:
    """The standard normal quantile of ``u`` in (0, 1), float32, on basic IEEE operations only.

    Parameters
    ----------
    u : array_like of float, shape (N,)
        In the open interval (0, 1) (as :func:`uniforms` gives).

    Returns
    -------
    ndarray of shape (N,), float32

    Notes
    -----
    Acklam's rational approximation (relative error < 1.15e-9): for ``p_low <= u <= 1 - p_low`` (``p_low =
    0.02425``), with ``q = u - 1/2`` and ``r = q^2``,

    .. math:: z = q\\,A(r) / B(r),

    and in the tails, with ``t = \\min(u, 1 - u)`` and ``q = \\sqrt{-2 \\ln t}``,

    .. math:: z = \\pm\\,C(q) / D(q)

    (``+`` below one half), ``A ... D`` polynomials of degree 5, 5 (with 1), 5 and 4 (with 1).  The
    logarithm is computed here from the float's exponent and an artanh series (:func:`_log`) instead of
    libm's, and both regions are evaluated for every element and selected, as a vector kernel does.  The
    central region is float64 (its polynomials cancel to 1e-2 of their terms near ``p_low``: float32 would
    lose four digits there), the tails float32 (eight lanes to an AVX2 register; the noise is float32
    anyway): the result is the float32 rounding of the quantile to within a relative 1e-6
    (``sensors/range/tests/test_streams.py``).
    """
    u = np.asarray(u, dtype=np.float64)
    q = u - 0.5
    r = q * q
    central = (q * _horner(_ACKLAM_A, r) / _horner(_ACKLAM_B, r, 1.0)).astype(np.float32)
    tail_p = np.minimum(u, 1.0 - u).astype(np.float32)  # the tails in float32
    t = np.sqrt(_F32(-2.0) * _log(tail_p))
    tail = _horner(_ACKLAM_C, t) / _horner(_ACKLAM_D, t, 1.0)
    tail = np.where(u < 0.5, tail, -tail)
    return np.where(tail_p < _F32(_ACKLAM_P_LOW), tail, central)


def normals(key: np.uint64, ray_ids: npt.ArrayLike, counter: npt.ArrayLike = 0) -> np.ndarray:
    """Standard normal numbers, one per ``(ray_ids[i], counter[i])``, float32 (eq. 6.2's ``z``).

    Parameters
    ----------
    key : numpy.uint64 or int
        The frame's noise key (:func:`draw_key`).
    ray_ids : array_like of int, shape (N,)
        Firing positions in the full scan (>= 0).
    counter : int or array_like of int, shape (N,)
        Draw number of each ray (0: a return's normal; 1: a second return's).

    Returns
    -------
    ndarray of shape (N,), float32
        ``float32(inverse_normal_cdf(uniforms(key, ray_ids, counter)))``; :func:`normals_dr` gives the same bits.
    """
    return inverse_normal_cdf(uniforms(key, ray_ids, counter)).astype(np.float32)


def uniforms_dr(m: object, key: object, ids: object, counter: object) -> object:
    """:func:`uniforms` inside a Dr.Jit kernel, the same bits: ``m.Float64`` lanes in (0, 1).

    ``m`` is a module with Dr.Jit's ``UInt64``, ``Int32`` and ``Float64`` (Mitsuba's variant module or
    ``drjit.llvm``); ``key`` an ``m.UInt64``; ``ids`` ``m.UInt32`` lanes; ``counter`` an int literal or
    ``m.UInt32`` lanes below :data:`MAX_DRAWS_PER_RAY`.
    """
    u64 = m.UInt64
    index = (u64(ids) << 20) + u64(counter) + u64(1)
    z = key + index * u64(int(_GAMMA))
    z = z ^ (z >> 30)
    z = z * u64(int(_M1))
    z = z ^ (z >> 27)
    z = z * u64(int(_M2))
    z = z ^ (z >> 31)
    return (float64_of_uint53_dr(m, z >> 11) + 0.5) * (1.0 / 9007199254740992.0)


# -- exact conversions the portable target has no instruction for ------------------------------------------------
# The AVX2 portable Dr.Jit target (x86-64-v3, railcert.harness.determinism; an AVX-512 host's x86-64-v4 target
# gives the same bytes): uint64 -> float64 and float64 -> int64 are AVX-512DQ instructions, which LLVM replaces
# lane by lane with scalar code on AVX2.  Measured on an AVX-512 host (2026-12-24, 1M lanes, 24 conversions
# each): three float64 -> int64 per lane 16.7 ms pinned to AVX2 against 1.8 ms native.  These build both from
# int32 conversions, which AVX2 has, with the same results.

def float64_of_uint53_dr(m: object, bits53: object) -> object:
    """``m.Float64(bits53)`` for ``m.UInt64`` lanes below ``2**53``, exactly, from int32 conversions.

    The two halves (26 and 27 bits) are each converted exactly and summed exactly (the sum is below
    ``2**53``), so the result is the conversion's, bit for bit.
    """
    return m.Float64(m.Int32(bits53 >> 26)) * 67108864.0 + m.Float64(m.Int32(bits53 & m.UInt64(0x3FFFFFF)))


def int64_of_integral_float64_dr(dr: object, m: object, x: object) -> object:
    """``m.Int64(x)`` for ``m.Float64`` lanes holding integers of magnitude below ``2**63``, exactly.

    ``x = 2**32 h + l`` with ``h = floor(x / 2**32)`` and ``0 <= l < 2**32``: the scale by a power of two,
    the floor and ``x - 2**32 h`` (an integer below ``2**32``, so representable) are exact, ``h`` and
    ``l - 2**31`` fit an int32, and ``(h << 32) + l`` in two's complement is the int64 of ``x``, negative
    ``x`` included.  Lanes outside the range (or not integers) give another value than ``m.Int64(x)``;
    callers pass floors of bounded coordinates (the camera's texture cells).
    """
    high = dr.floor(x * (1.0 / 4294967296.0))
    low = x - high * 4294967296.0
    return (m.Int64(m.Int32(high)) << 32) + m.Int64(m.Int32(low - 2147483648.0)) + 2147483648


def normals_dr(dr: object, m: object, key: object, ray_ids: object, counter: int = 0) -> object:
    """:func:`normals` inside a Dr.Jit kernel: the same operations in the same order, so the same bits.

    Parameters
    ----------
    dr, m : the ``drjit`` module and Mitsuba's variant module (its ``UInt32``, ``UInt64``, ``Float64``,
        ``Float`` types): passed in, so this module does not import Dr.Jit.
    key : m.UInt64
        The frame's noise key, opaque (``dr.opaque``: the kernel does not change from frame to frame).
    ray_ids : m.UInt32
        Firing positions in the full scan.
    counter : int
        The draw number (0 or 1), a literal.

    Returns
    -------
    m.Float
        Float32 normals, lane by lane.
    """
    u = uniforms_dr(m, key, ray_ids, counter)
    q = u - 0.5
    r = q * q
    central = m.Float(q * _horner(_ACKLAM_A, r) / _horner(_ACKLAM_B, r, 1.0))
    tail_p = m.Float(dr.minimum(u, 1.0 - u))

    def in_the_tails(u, tail_p, central):
        # the logarithm of _log, on the float's bits
        bits = dr.reinterpret_array(m.UInt32, tail_p)
        exponent = m.Int32(bits >> 23) - 127
        mantissa = dr.reinterpret_array(m.Float, (bits & m.UInt32(0x007FFFFF)) | m.UInt32(0x3F800000))
        high = mantissa > _F32(_SQRT2)
        mantissa = dr.select(high, mantissa * 0.5, mantissa)
        exponent = exponent + dr.select(high, m.Int32(1), m.Int32(0))
        s = (mantissa - 1.0) / (mantissa + 1.0)
        s2 = s * s
        log_t = m.Float(exponent) * _F32(_LN2) + 2.0 * s * _horner(_ARTANH_COEFFICIENTS, s2, 1.0)
        t = dr.sqrt(-2.0 * log_t)
        tail = _horner(_ACKLAM_C, t) / _horner(_ACKLAM_D, t, 1.0)
        return dr.select(u < 0.5, tail, -tail)

    # the tails only where a packet of lanes has one (4.85 % of the lanes, a third of the packets): the lanes
    # that take it compute what the numpy twin computes and selects, so the bits are the same
    return dr.if_stmt((u, tail_p, central), tail_p < _F32(_ACKLAM_P_LOW), in_the_tails,
                      lambda u, tail_p, central: central, mode="symbolic")


# -- Poisson counts on the streams (a camera's shot noise) ------------------------------------------------------
#: Means below this are drawn by inversion of the CDF with one uniform, others by PTRS (numpy's threshold too).
POISSON_PTRS_MIN_MEAN = 10.0
#: Inversion stops here: P(X > 60) < 1e-23 for a mean below 10, and the pmf's running sum saturates below 1.
_INVERSION_MAX_COUNT = 60
#: Stirling series of log Gamma (numpy's ``random_loggam``, distributions.c), highest order first.
_LOGGAM_A = (-1.39243221690590e+00, 1.796443723688307e-01, -2.955065359477124e-02, 6.410256410256410e-03,
             -1.917526917526918e-03, 8.417508417508418e-04, -5.952380952380952e-04, 7.936507936507937e-04,
             -2.777777777777778e-03, 8.333333333333333e-02)
_LOG_2PI = 1.8378770664093453


def _log_gamma_dr(dr: object, x: object) -> object:
    """``log Gamma(x)`` of Float64 lanes ``x >= 1``: numpy's ``random_loggam`` (the series at ``x + n >= 7``)."""
    shift = dr.select(x < 7.0, dr.floor(7.0 - x), 0.0)
    x0 = x + shift
    x2 = (1.0 / x0) * (1.0 / x0)
    value = _horner(_LOGGAM_A, x2) / x0 + 0.5 * _LOG_2PI + (x0 - 0.5) * dr.log(x0) - x0
    for step in range(1, 8):  # back down to x: log Gamma(y) = log Gamma(y + 1) - log y
        value = dr.select(shift >= step, value - dr.log(x0 - step), value)
    return dr.select((x == 1.0) | (x == 2.0), 0.0, value)


def poisson_dr(dr: object, m: object, key: object, ids: object, mean: object) -> object:
    """Poisson counts in a Dr.Jit kernel, lane ``i``'s drawn from the stream of ``ids[i]`` alone.

    A camera's photon shot noise (:func:`railcert.sensors.camera.radiometry.emva1288_digitise`): a pixel's
    count is a function of the key, its id and its own mean only, so the count does not depend on which
    other pixels are drawn or on their means, and a last-bit change of one pixel's mean changes that
    pixel's count only where its uniform lies on the edge of a CDF step or an acceptance.

    Parameters
    ----------
    dr, m : the ``drjit`` module and a module of its array types (``UInt32``, ``UInt64``, ``Int32``,
        ``Float64``, ``Bool``: ``drjit.llvm`` or Mitsuba's variant module).
    key : m.UInt64
        From :func:`draw_key`, opaque (``dr.opaque``) so that one kernel serves every frame.
    ids : m.UInt32
        Each lane's stream (a pixel's flat index).
    mean : m.Float64
        Poisson means, finite and ``>= 0``.

    Returns
    -------
    m.Float64
        Integral counts.

    Notes
    -----
    Means below :data:`POISSON_PTRS_MIN_MEAN` take the smallest ``n`` with ``u_0 <= sum_{j<=n} e^-m m^j / j!``
    (inversion, one uniform).  Larger means take Hörmann's transformed rejection with squeeze, PTRS: try ``i``
    draws ``U = u_{2i} - 1/2``, ``V = u_{2i+1}``, ``k = floor((2a/u_s + b) U + m + 0.43)`` with
    ``u_s = 1/2 - |U|``, ``b = 0.931 + 2.53 sqrt(m)``, ``a = -0.059 + 0.02483 b``, and accepts on the squeeze
    ``u_s >= 0.07, V <= v_r`` or where ``log V + log(1/alpha) - log(a/u_s^2 + b) <= -m + k log m - log k!``
    (numpy's ``random_poisson_ptrs``, the same constants).  The pinned Dr.Jit target
    (:mod:`railcert.harness.determinism`) makes ``log`` and every other operation the same bits on every
    host.

    References
    ----------
    W. Hörmann, "The transformed rejection method for generating Poisson random variables", Insurance:
    Mathematics and Economics 12(1), 39-45, 1993, doi:10.1016/0167-6687(93)90997-4.
    """
    f64 = m.Float64
    small = mean < POISSON_PTRS_MIN_MEAN
    # inversion (small means): one uniform, the running sum of the pmf
    u0 = uniforms_dr(m, key, ids, 0)
    pmf = dr.select(small, dr.exp(-mean), 0.0)
    count = dr.zeros(f64, dr.width(ids))

    def inversion_open(count, pmf, cdf):
        return small & (u0 > cdf) & (count < _INVERSION_MAX_COUNT)

    def inversion_step(count, pmf, cdf):
        count = count + 1.0
        pmf = pmf * (mean / count)
        return count, pmf, cdf + pmf

    count, _, _ = dr.while_loop((count, pmf, f64(pmf)), inversion_open, inversion_step)
    # PTRS (the other means)
    big_mean = dr.select(small, POISSON_PTRS_MIN_MEAN, mean)
    log_mean = dr.log(big_mean)
    b = 0.931 + 2.53 * dr.sqrt(big_mean)
    a = -0.059 + 0.02483 * b
    log_inv_alpha = dr.log(1.1239 + 1.1328 / (b - 3.4))
    vr = 0.9277 - 3.6224 / (b - 2.0)

    def ptrs_open(count, attempt, done):
        return ~done  # measured: 1.33 tries per count at a mean of 10, 1.13 at 5000 (at most 10 in 200,000)

    def ptrs_try(count, attempt, done):
        U = uniforms_dr(m, key, ids, 2 * attempt) - 0.5
        V = uniforms_dr(m, key, ids, 2 * attempt + 1)
        us = 0.5 - dr.abs(U)
        k = dr.floor((2.0 * a / us + b) * U + big_mean + 0.43)
        squeeze = (us >= 0.07) & (V <= vr)
        testable = (k >= 0.0) & ~((us < 0.013) & (V > us))
        lhs = dr.log(V) + log_inv_alpha - dr.log(a / (us * us) + b)
        rhs = -big_mean + k * log_mean - _log_gamma_dr(dr, dr.maximum(k, 0.0) + 1.0)
        accept = squeeze | (testable & (lhs <= rhs))
        return dr.select(accept, k, count), attempt + 1, done | accept

    count, _, _ = dr.while_loop((count, m.UInt32(0), m.Bool(small)), ptrs_open, ptrs_try)
    return count
