"""One portable arithmetic for every run: the same case gives the same bytes on any AVX2 or AVX-512 machine.

Three parts of railcert compile or pick machine code for the host CPU at run time, and each gives
different float bits on an AVX-512 host than on an AVX2 one:

* **Dr.Jit's LLVM back end** (Mitsuba's ``llvm_ad_rgb`` variant) compiles every kernel for the host
  (``LLVMGetHostCPUName``, akin to ``-march=native``): 16 lanes and ``vrsqrt14ps`` on AVX-512, 8 lanes
  and ``vrsqrtps`` on AVX2 (drjit-core ``src/llvm_core.cpp``, ``jitc_llvm_init``; ``src/llvm_eval.cpp``,
  ``VarKind::RSqrtApprox``).  :func:`pin_portable_target` sets ``jit_llvm_set_target("haswell",
  PORTABLE_FEATURES, 8)`` (on an AVX-512 host ``("x86-64-v4", PORTABLE_AVX512_FEATURES, 16)``, see
  "Determinism contract") through ctypes on the loaded ``libdrjit-core.so``.  It also switches off
  Dr.Jit's ``FastMath`` flag: with it, a float32 ``rsqrt`` is the hardware *estimate* plus one Newton
  step, and the estimate is implementation-defined (Intel and AMD tables differ, Intel SDM Vol. 2,
  RSQRTPS: "relative error ... <= 1.5 * 2^-12"); without it, ``rsqrt`` is an IEEE division and square
  root, correctly rounded on every CPU (drjit-core ``src/op.cpp``, ``jitc_var_rsqrt``).
* **numpy** dispatches ufunc loops (float32/float64 exp, log, sin, cos; sorting) to AVX-512 kernels on
  AVX-512 hosts.  ``NPY_DISABLE_CPU_FEATURES`` (read once, when numpy is imported) switches them off,
  leaving the AVX2/FMA3 (``X86_V3``) kernels an AVX2 host runs (numpy docs, "CPU build options" and
  "Runtime dispatch"; numpy >= 2.4 names the AVX-512 groups ``X86_V4``, ``AVX512_ICL``, ``AVX512_SPR``).
* **Embree** (inside Mitsuba) picks its kernels from CPUID.  It can**not** be pinned with Mitsuba 3.9.1:
  Mitsuba creates the device with the fixed string ``"threads=%i,user_threads=%i"``
  (``src/render/scene_embree.inl``, ``EmbreeAccel::init``), and Mitsuba's Embree fork reads no config
  file and no environment variable (``kernels/common/device.cpp`` parses only the compile-time
  ``EMBREE_CONFIG`` and that string).  See "Determinism contract" for what this leaves.

Determinism contract
--------------------
Every railcert process (the ``railcert`` CLI, each campaign worker, the pytest plugin and the test
suite; the benchmarks through ``benchmarks/portable.py``) calls :func:`pin_portable_target` before it
compiles a kernel.  Dr.Jit then compiles every CPU kernel for one of two targets with fast math
off: ``haswell`` with AVX2 and FMA at 8 lanes (x86-64-v3), or, on a host with every AVX-512 group
of x86-64-v4 (F, BW, CD, DQ, VL: the hosts Embree gives its ``avx512`` kernels), LLVM's ``x86-64-v4``
at 16 lanes (:func:`portable_target`; :data:`PORTABLE_TARGET_VARIABLE` chooses either by hand).  The
two give the same bytes: with fast math off the kernels use only operations IEEE 754 rounds
correctly (``+ - * /``, ``sqrt``, explicit ``fma``, comparisons, integer and bit operations,
gathers and scatters), none of which depends on the vector width, and railcert's kernels reduce
no float across lanes.  ``test_determinism.py::test_both_portable_targets_give_the_same_bytes``
checks it on every AVX-512 host the tests run on; on 2026-12-24 the six golden campaigns and the
seven golden camera frames were byte for byte the same under both (``benchmarks/README.md``, "The
benchmarks on the portable target").  The AVX-512 target saves a third of a camera frame and a
tenth of a LiDAR frame there.  numpy runs its AVX2/FMA3 kernels on every host (its AVX-512 ufunc
loops do give other bits).  Two runs of the same case agree byte for byte when their *determinism
keys* (:func:`determinism_key`, recorded in the manifest and the audit bundle) are equal.  The key
holds the pinned target (one name, ``haswell/8``, for both targets, since they give the same bytes;
:func:`determinism_info` says which one ran), the Dr.Jit, Mitsuba, LLVM and numpy versions, the
Embree kernel family the host gets (``avx2`` or ``avx512``) and the CPU vendor.  The last two are
in it because Embree cannot be pinned: it computes a hit's distance as ``T * rcp(den)``, with
``rcp`` a hardware estimate refined by one Newton step (``kernels/geometry/triangle_intersector_moeller.h``;
``common/simd/vfloat8_avx.h``).  The estimate is ``vrcpps`` on AVX2 and ``vrcp14ps`` on AVX-512,
and Intel and AMD give different ``vrcpps`` bits.  The distance still lands within a few float32
ulps of the exact one (:data:`EMBREE_T_RTOL`, measured by ``benchmarks/bench_determinism.py``),
about 35 µm at 100 m, but a LiDAR point or a threshold decision may move by that much.  The
camera renderer does not take Embree's distance and barycentrics: it recomputes both from the face
Embree names, in the pinned kernel (``railcert.sensors.camera.kernel.hit_on_face``), and draws each
pixel's shot noise from its own counter-based stream (``railcert.sensors.camera.radiometry.
shot_noise_electrons``), so what is left of Embree in a camera frame is which face a ray hits and
whether a shadow ray is blocked, decisions that differ between hosts only for rays through an edge.
Between hosts with different keys, ``railcert verify`` compares the
results.parquet columns named in :data:`RESULT_TOLERANCES` within ``(rtol, atol)``; every other
column must be equal, and a flipped verdict, count or outcome is a discrepancy to investigate,
never a tolerance.  CUDA runs (``cuda_ad_rgb``) are not covered: PTX and OptiX code is compiled
for the GPU at hand.

The pin has three limits:

* Dr.Jit's flags are per thread.  ``FastMath`` is off in the thread that called the pin, the
  thread every railcert process traces its kernels on.  Kernels traced on another thread still
  use the ``vrsqrtps`` estimate, and ``jit_fast_math`` in :func:`determinism_info` says which
  case holds in the calling thread.
* numpy reads ``NPY_DISABLE_CPU_FEATURES`` once, at import.  ``railcert.harness`` imports numpy,
  so this module sees it already imported.  Only an environment that sets the variable before
  Python starts (or ``railcert/__init__.py``, which imports no numpy) pins numpy in the process
  itself.  The pin always exports the variable, so worker processes spawned later start pinned.
  :func:`determinism_info` reports ``numpy.pinned`` from numpy's live dispatch table.  On an AVX2
  host it is true either way, because the host has no AVX-512 kernels to avoid.
* Dr.Jit ignores ``jit_llvm_set_target`` until its LLVM back end is up (``jitc_llvm_set_target``
  returns early), so the pin reads the target back and raises :class:`DeterminismError` when it
  did not take.  The target is part of every kernel's hash: kernels compiled natively before the
  pin, in memory or in the on-disk cache (``$HOME/.drjit``), are never reused for pinned ones.
"""

from __future__ import annotations

import ctypes
import dataclasses
import os
import platform
import sys
from pathlib import Path

import numpy
# numpy's dispatch tables have no public spelling; numpy.show_runtime() prints the same information
from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__

from railcert import NUMPY_AVX512_TARGETS as _PACKAGE_NUMPY_AVX512_TARGETS
from railcert.harness.errors import RailcertError
from railcert.harness.identity import installed_version
from railcert.sensors.engines.mitsuba_engine import configure_libllvm, mitsuba_status

__all__ = [
    "PORTABLE_CPU", "PORTABLE_FEATURES", "PORTABLE_VECTOR_WIDTH", "PORTABLE_AVX512_CPU", "PORTABLE_AVX512_FEATURES",
    "PORTABLE_AVX512_VECTOR_WIDTH", "PORTABLE_TARGET_VARIABLE", "NUMPY_AVX512_TARGETS",
    "EMBREE_T_RTOL", "RESULT_TOLERANCES", "DeterminismError", "DeterminismInfo",
    "pin_portable_target", "portable_target", "determinism_info", "determinism_key", "host_isa", "numpy_dispatch",
    "tolerance_for",
]

#: LLVM CPU of the portable target: Haswell, the first Intel core with AVX2 and FMA3 (x86-64-v3).
PORTABLE_CPU = "haswell"
#: LLVM feature string of the portable target.  These are the x86-64-v3 features (psABI 1.0,
#: "micro-architecture levels"), with AVX-512 off outright so that no host feature leaks in.
PORTABLE_FEATURES = ("+avx,+avx2,+bmi,+bmi2,+f16c,+fma,+lzcnt,+movbe,+popcnt,+sse4.1,+sse4.2,+ssse3,"
                     "-avx512f")
#: Lanes per Dr.Jit LLVM packet: one AVX2 register of float32.
PORTABLE_VECTOR_WIDTH = 8

#: LLVM CPU of the second portable target, for hosts with every AVX-512 group of x86-64-v4 (F, BW, CD,
#: DQ, VL: the hosts Embree gives its ``avx512`` kernels): the psABI level itself, no vendor's core.
PORTABLE_AVX512_CPU = "x86-64-v4"
#: Its features: the AVX2 target's with the x86-64-v4 AVX-512 groups on (and no later AVX-512 group).
PORTABLE_AVX512_FEATURES = ("+avx,+avx2,+bmi,+bmi2,+f16c,+fma,+lzcnt,+movbe,+popcnt,+sse4.1,+sse4.2,+ssse3,"
                            "+avx512f,+avx512bw,+avx512cd,+avx512dq,+avx512vl")
#: Lanes per packet there: one AVX-512 register of float32.
PORTABLE_AVX512_VECTOR_WIDTH = 16
#: The environment variable that chooses the target: ``x86-64-v3`` (the AVX2 target on any host) or
#: ``x86-64-v4`` (the AVX-512 target; such a host only); unset, the host's best of the two.
PORTABLE_TARGET_VARIABLE = "RAILCERT_PORTABLE_TARGET"
_TARGETS = {"x86-64-v3": (PORTABLE_CPU, PORTABLE_FEATURES, PORTABLE_VECTOR_WIDTH),
            "x86-64-v4": (PORTABLE_AVX512_CPU, PORTABLE_AVX512_FEATURES, PORTABLE_AVX512_VECTOR_WIDTH)}

#: numpy's dispatch targets beyond AVX2 as ``NPY_DISABLE_CPU_FEATURES`` names them (numpy >= 2.4
#: groups AVX-512 F/CD/BW/DQ/VL as X86_V4; constraints.txt pins numpy 2.5.5).  The pin computes the
#: value from numpy's own table; this literal is for an environment or ``railcert/__init__.py`` that
#: sets the variable before numpy is imported (``test_determinism.py`` checks it against the table).
NUMPY_AVX512_TARGETS = _PACKAGE_NUMPY_AVX512_TARGETS  # defined once, in railcert/__init__.py

#: Relative distance within which two hosts' Embree hit distances agree (the same triangle hit).
#: ``benchmarks/bench_determinism.py`` measured Embree's float32 distance against the exact (float64)
#: distance to the hit triangle's plane over the 82,150 hits of one HDL-64E rotation (AMD EPYC, AVX2
#: kernels): 3.5e-7 (4.2 ulps) at most, 2.0e-7 at the 99.9 % quantile.  Only the reciprocal differs
#: between hosts: ``vrcpps`` + one Newton step lies within 2 ulps of ``1/x`` for every float32
#: mantissa, and ``vrcp14ps`` + one step within 0.03 ulp.  That gives at most about 3 ulps, 3.6e-7
#: (``benchmarks/README.md``, "Determinism across CPUs").
EMBREE_T_RTOL = 3.6e-7

#: ``{column: (rtol, atol)}`` for comparing results.parquet rows of replays on hosts whose
#: :func:`determinism_key` differs (``railcert verify``).  A column not listed must be equal.
#: Distances and times of a case come from the train's dynamics (float64, no ISA-dependent code)
#: at the frame where a detection happened, so they agree to float64 rounding unless that frame
#: changes.  A changed frame is a flipped decision and must not hide in a tolerance.  Point
#: precision and recall are ratios of point counts, and a point may cross a clearance or
#: cluster boundary when Embree's distance moves by :data:`EMBREE_T_RTOL`.  The atol of 2e-3
#: admits about 2 points in 1,000 (the reference detector's frames have more than 1,000
#: labelled points).
RESULT_TOLERANCES: dict[str, tuple[float, float]] = {
    "first_detection_m": (1e-12, 1e-9),
    "first_detection_s": (1e-12, 1e-9),
    "first_visible_m": (1e-12, 1e-9),
    "first_visible_s": (1e-12, 1e-9),
    "braking_point_m": (1e-12, 1e-9),
    "duration_s": (1e-12, 1e-9),
    "stop_margin_m": (1e-12, 1e-9),
    "impact_speed_kmh": (1e-12, 1e-9),
    "detection_to_standstill_s": (1e-12, 1e-9),
    "point_precision": (0.0, 2e-3),
    "point_recall": (0.0, 2e-3),
}

#: Per-sensor columns (``first_detection_m_by_<sensor>``) follow the column they refine.
_PER_SENSOR_SUFFIX = "_by_"

#: Mangled names of the drjit-core C++ API (``include/drjit-core/jit.h``); the wheel exports no C names.
_JIT_SYMBOLS = {
    "set_target": ("_Z19jit_llvm_set_targetPKcS0_j", "jit_llvm_set_target"),
    "target_cpu": ("_Z19jit_llvm_target_cpuv", "jit_llvm_target_cpu"),
    "target_features": ("_Z24jit_llvm_target_featuresv", "jit_llvm_target_features"),
    "vector_width": ("_Z21jit_llvm_vector_widthv", "jit_llvm_vector_width"),
    "llvm_version": ("_Z16jit_llvm_versionPiS_S_", "jit_llvm_version"),
}

#: Embree kernel families in Mitsuba 3.9.1's build (``ext/CMakeLists.txt``: SSE4.2, AVX, AVX2,
#: AVX512SKX on x86-64), best first, with the /proc/cpuinfo flags of the CPUID bits Embree requires
#: (``common/sys/sysinfo.h``: AVX2 = AVX + AVX2 + FMA3 + BMI1 + BMI2 + LZCNT, AVX512 = AVX2 + F, DQ,
#: CD, BW, VL).  Linux names LZCNT ``abm``.
_EMBREE_FAMILIES = (
    ("avx512", ("avx2", "fma", "bmi1", "bmi2", "abm", "avx512f", "avx512cd", "avx512dq", "avx512bw", "avx512vl")),
    ("avx2", ("avx2", "fma", "bmi1", "bmi2", "abm")),
    ("avx", ("avx",)),
    ("sse4.2", ("sse4_2",)),
)


class DeterminismError(RailcertError):
    """The portable target could not be put in force."""


@dataclasses.dataclass(frozen=True)
class DeterminismInfo:
    """What :func:`pin_portable_target` put in force (and what it could not).

    ``jit_*``: Dr.Jit's LLVM target after the pin (None when Mitsuba runs no LLVM variant);
    ``numpy_pinned``: numpy runs no AVX-512 kernel; ``embree_isa``: the kernel family Embree
    picks on this host (not pinnable); ``notes``: one line per limit that applies here.
    """

    jit_cpu: str | None
    jit_features: str | None
    jit_vector_width: int | None
    jit_fast_math: bool | None
    numpy_pinned: bool
    numpy_disabled: str
    embree_isa: str | None
    pinned: bool
    notes: tuple[str, ...]


_STATE: dict[str, object] = {}


def _cpuinfo_flags() -> tuple[str | None, set[str]]:
    """The CPU vendor and flags of the first processor in /proc/cpuinfo (Linux)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None, set()
    vendor, flags = None, set()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "vendor_id" and vendor is None:
            vendor = value.strip()
        elif key == "flags":
            flags = set(value.split())
            break
    return vendor, flags


def host_isa() -> dict:
    """The host's vector ISA from /proc/cpuinfo.

    Returns
    -------
    dict
        ``machine``, ``vendor`` (``GenuineIntel``, ``AuthenticAMD``, ...), ``avx2``, ``fma``,
        ``avx512f``, ``avx512vl`` (bools), ``embree_isa`` (the Embree family the host gets).
    """
    vendor, flags = _cpuinfo_flags()
    embree = next((name for name, need in _EMBREE_FAMILIES if all(f in flags for f in need)), None)
    return {"machine": platform.machine(), "vendor": vendor, "avx2": "avx2" in flags, "fma": "fma" in flags,
            "avx512f": "avx512f" in flags, "avx512vl": "avx512vl" in flags, "embree_isa": embree}


def _numpy_disable_value() -> str:
    """``NPY_DISABLE_CPU_FEATURES`` naming every AVX-512 target of this numpy's dispatch table."""
    return " ".join(f for f in __cpu_dispatch__ if _is_avx512(f))


def _is_avx512(target: str) -> bool:
    return target.startswith("AVX512") or target == "X86_V4"


def numpy_dispatch() -> dict:
    """numpy's live dispatch: which targets it was built for and which run here.

    Returns
    -------
    dict
        ``version``, ``baseline`` and ``dispatch`` (lists of target names), ``active`` (the dispatch
        targets this process runs), ``disabled`` (``NPY_DISABLE_CPU_FEATURES``), ``pinned`` (no
        AVX-512 target active).
    """
    active = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    avx512 = [f for f in active if _is_avx512(f)]
    return {"version": numpy.__version__, "baseline": list(__cpu_baseline__), "dispatch": list(__cpu_dispatch__),
            "active": active, "disabled": os.environ.get("NPY_DISABLE_CPU_FEATURES", ""), "pinned": not avx512}


def _drjit_core():
    """The loaded ``libdrjit-core.so`` (the same handle Dr.Jit uses: dlopen counts references)."""
    import drjit  # optional heavy dependency: only where Mitsuba runs

    path = Path(drjit.__file__).with_name("libdrjit-core.so")
    if not path.is_file():
        raise DeterminismError(f"libdrjit_core={path}: Dr.Jit's core library is not where drjit {drjit.__version__} "
                               "keeps it; the JIT target cannot be pinned. Install the drjit wheel that "
                               "constraints.txt names.")
    return ctypes.CDLL(str(path))


def _symbol(lib, key: str):
    for name in _JIT_SYMBOLS[key]:
        try:
            return getattr(lib, name)
        except AttributeError:
            continue
    raise DeterminismError(f"symbol={_JIT_SYMBOLS[key][1]}: libdrjit-core exports no such function; the JIT "
                           "target cannot be pinned with this Dr.Jit. Install the drjit that constraints.txt names.")


def _jit_target(lib) -> tuple[str | None, str | None, int]:
    cpu, features, width = _symbol(lib, "target_cpu"), _symbol(lib, "target_features"), _symbol(lib, "vector_width")
    cpu.restype = features.restype = ctypes.c_char_p
    width.restype = ctypes.c_uint32
    decode = lambda raw: raw.decode() if raw is not None else None  # noqa: E731
    return decode(cpu()), decode(features()), int(width())


def _set_jit_target(lib, cpu: str, features: str | None, width: int) -> None:
    setter = _symbol(lib, "set_target")
    setter.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    setter.restype = None
    setter(cpu.encode(), features.encode() if features is not None else None, width)


def portable_target(host: dict | None = None) -> tuple[str, str, int]:
    """The Dr.Jit target the pin puts in force on this host: ``(cpu, features, vector_width)``.

    :data:`PORTABLE_TARGET_VARIABLE` chooses it by level; unset, a host with Embree's ``avx512``
    family (every AVX-512 group of x86-64-v4) gets the AVX-512 target, any other the AVX2 one.
    Both give the same bytes ("Determinism contract"): :func:`determinism_key` names both by the AVX2
    one, and :func:`determinism_info` records which ran.

    Raises
    ------
    DeterminismError
        The variable names no level, or ``x86-64-v4`` on a host without those AVX-512 groups.
    """
    host = host_isa() if host is None else host
    chosen = os.environ.get(PORTABLE_TARGET_VARIABLE, "").strip()
    if not chosen:
        return _TARGETS["x86-64-v4" if host["embree_isa"] == "avx512" else "x86-64-v3"]
    if chosen not in _TARGETS:
        raise DeterminismError(f"{PORTABLE_TARGET_VARIABLE}={chosen!r}: not a portable target; valid: "
                               f"{', '.join(_TARGETS)}, or unset for the host's best")
    if chosen == "x86-64-v4" and host["embree_isa"] != "avx512":
        raise DeterminismError(f"{PORTABLE_TARGET_VARIABLE}=x86-64-v4: this host lacks AVX-512 F/BW/CD/DQ/VL "
                               "(its kernels would not run); use x86-64-v3 or unset it")
    return _TARGETS[chosen]


def _llvm_variant() -> bool:
    """Whether Mitsuba will run its LLVM (CPU) variant here."""

    return mitsuba_status()[0] == "llvm_ad_rgb"


def pin_portable_target() -> DeterminismInfo:
    """Put the portable target in force for this process (idempotent; call before the first kernel).

    Exports ``NPY_DISABLE_CPU_FEATURES`` for the processes this one starts (numpy read it already
    here; see "Determinism contract"), points Dr.Jit at libLLVM, pins its LLVM target to
    :func:`portable_target`'s (:data:`PORTABLE_CPU`, :data:`PORTABLE_FEATURES`, :data:`PORTABLE_VECTOR_WIDTH`,
    or the ``PORTABLE_AVX512_*`` ones on an AVX-512 host) and turns
    ``FastMath`` off in the calling thread.  Without Mitsuba's LLVM variant (no Mitsuba, or a
    CUDA GPU) only numpy is pinned.

    Returns
    -------
    DeterminismInfo

    Raises
    ------
    DeterminismError
        The host lacks AVX2 or FMA (the portable target would not run), :data:`PORTABLE_TARGET_VARIABLE`
        names no level or one this host cannot run, or Dr.Jit did not take the target.
    """
    host = host_isa()
    x86 = host["machine"] in ("x86_64", "AMD64")
    if x86 and host["vendor"] is not None and not (host["avx2"] and host["fma"]):
        raise DeterminismError(f"host_isa=avx2:{host['avx2']},fma:{host['fma']}: the portable target needs AVX2 "
                               "and FMA (x86-64-v3); run railcert on a CPU from 2013 (Haswell, Zen) or later.")
    notes = []
    disable = _numpy_disable_value()
    user = os.environ.get("NPY_DISABLE_CPU_FEATURES", "")
    merged = " ".join(dict.fromkeys((user + " " + disable).split()))
    os.environ["NPY_DISABLE_CPU_FEATURES"] = merged  # for the processes this one starts
    if not numpy_dispatch()["pinned"]:  # numpy read the variable at its import, before the pin
        notes.append("numpy was imported before the pin and runs AVX-512 kernels in this process; set "
                     f"NPY_DISABLE_CPU_FEATURES='{merged}' before Python starts (child processes have it)")


    configure_libllvm()  # Dr.Jit reads DRJIT_LIBLLVM_PATH when `import drjit` starts its back end
    jit = (None, None, None)
    fast_math = None
    if not x86:
        notes.append(f"machine={host['machine']}: the portable target is x86-64 (haswell); Dr.Jit keeps its "
                     "native target here, and bytes compare only with hosts of the same key")
    elif _llvm_variant():
        import drjit as dr  # optional heavy dependency

        target = portable_target(host)
        lib = _drjit_core()
        if "native" not in _STATE:
            _STATE["native"] = _jit_target(lib)
        _set_jit_target(lib, *target)
        jit = _jit_target(lib)
        if jit != target:
            raise DeterminismError(f"jit_target={jit}: Dr.Jit did not take the portable target {target}; its "
                                   "LLVM back end is not up. Check DRJIT_LIBLLVM_PATH (libLLVM 19).")
        dr.set_flag(dr.JitFlag.FastMath, False)
        fast_math = bool(dr.flag(dr.JitFlag.FastMath))
    else:
        notes.append("Mitsuba runs no LLVM variant here (no Mitsuba, or a CUDA GPU): no JIT target to pin")
    notes.append(f"Embree cannot be pinned with Mitsuba 3.9.1: it runs its {host['embree_isa']} kernels here")
    numpy_ok = numpy_dispatch()["pinned"]
    info = DeterminismInfo(jit_cpu=jit[0], jit_features=jit[1], jit_vector_width=jit[2], jit_fast_math=fast_math,
                           numpy_pinned=numpy_ok, numpy_disabled=merged, embree_isa=host["embree_isa"],
                           pinned=x86 and numpy_ok and (jit[0] is None or fast_math is False), notes=tuple(notes))
    _STATE["info"] = info
    return info


def _versions() -> dict:
    out = {}
    for dist in ("drjit", "mitsuba", "numpy"):
        out[dist] = installed_version(dist)
    return out


def determinism_info() -> dict:
    """The determinism state of this process, read live (JSON-serialisable).

    For the manifest and the audit bundle: ``{"determinism": determinism_info()}``.

    Returns
    -------
    dict
        ``pinned`` (the pin is in force: JIT target, fast math off in this thread, numpy without
        AVX-512), ``key`` (:func:`determinism_key`), ``jit`` (``variant``, ``cpu``, ``features``,
        ``vector_width``, ``fast_math``, ``llvm``, ``native``: the host target Dr.Jit found, None
        before a pin), ``host`` (:func:`host_isa`), ``numpy`` (:func:`numpy_dispatch`), ``embree``
        (``isa``, ``pinned``: False, ``reason``), ``versions``, ``notes``.
    """
    host = host_isa()
    jit = {"variant": None, "cpu": None, "features": None, "vector_width": None, "fast_math": None, "llvm": None,
           "native": None}
    if "drjit" in sys.modules or _STATE:  # reading the target imports Dr.Jit: only where it runs
        if _llvm_variant():
            import drjit as dr  # optional heavy dependency

            lib = _drjit_core()
            cpu, features, width = _jit_target(lib)
            version = _symbol(lib, "llvm_version")
            parts = [ctypes.c_int(-1), ctypes.c_int(-1), ctypes.c_int(-1)]
            version(*(ctypes.byref(p) for p in parts))
            native = _STATE.get("native")
            jit = {"variant": "llvm_ad_rgb", "cpu": cpu, "features": features, "vector_width": width,
                   "fast_math": bool(dr.flag(dr.JitFlag.FastMath)), "llvm": ".".join(str(p.value) for p in parts),
                   "native": list(native) if native else None}
        else:

            jit["variant"] = mitsuba_status()[0]
    npy = numpy_dispatch()
    target_ok = (jit["variant"] != "llvm_ad_rgb"
                 or ((jit["cpu"], jit["features"], jit["vector_width"]) in _TARGETS.values()
                     and jit["fast_math"] is False))
    info = _STATE.get("info")
    return {
        "pinned": bool(target_ok and npy["pinned"] and info is not None),
        "key": _key(jit, npy, host),
        "jit": jit,
        "host": host,
        "numpy": npy,
        "embree": {"isa": host["embree_isa"], "pinned": False,
                   "reason": "Mitsuba 3.9.1 creates Embree's device with a fixed config string "
                             "(threads, user_threads); Embree picks its kernels from CPUID"},
        "versions": _versions(),
        "notes": list(info.notes) if info is not None else ["pin_portable_target() was not called"],
    }


def _key(jit: dict, npy: dict, host: dict) -> str:
    versions = _versions()
    numpy_top = "avx512" if not npy["pinned"] else ("x86-64-v3" if any(f in npy["active"] for f in
                                                                      ("X86_V3", "AVX2")) else "baseline")
    cpu, width = jit["cpu"], jit["vector_width"]
    if (cpu, jit["features"], width) == _TARGETS["x86-64-v4"]:
        # the AVX-512 target computes the AVX2 target's bytes ("Determinism contract"): one key names both, by
        # the AVX2 target; determinism_info()["jit"] says which of the two ran
        cpu, width = PORTABLE_CPU, PORTABLE_VECTOR_WIDTH
    target = (f"{cpu}/{width}/fastmath={int(bool(jit['fast_math']))}"
              if jit["variant"] == "llvm_ad_rgb" else str(jit["variant"]))
    portable = {name: features for name, features, _ in _TARGETS.values()}
    if jit["variant"] == "llvm_ad_rgb" and jit["cpu"] in portable and jit["features"] != portable[jit["cpu"]]:
        target += "/features=" + str(jit["features"])
    return (f"jit={target}|llvm={jit['llvm']}|drjit={versions['drjit']}|mitsuba={versions['mitsuba']}|"
            f"numpy={versions['numpy']}:{numpy_top}|embree={host['embree_isa']}|vendor={host['vendor']}")


def determinism_key() -> str:
    """One line naming everything that decides a run's bytes; equal keys, equal bytes.

    Of the form ``jit=haswell/8/fastmath=0|llvm=19.1.7|drjit=1.5.0|mitsuba=3.9.1|numpy=2.5.5:x86-64-v3|
    embree=avx2|vendor=AuthenticAMD`` (the versions are this machine's).  ``jit=haswell/8`` also on an
    AVX-512 host pinned to ``x86-64-v4`` at 16 lanes: the two targets give the same bytes.
    """
    return determinism_info()["key"]


def tolerance_for(column: str) -> tuple[float, float]:
    """``(rtol, atol)`` for one results.parquet column between hosts of different keys; (0, 0): equal.

    ``first_detection_m_by_front_lidar`` follows ``first_detection_m``.
    """
    if column in RESULT_TOLERANCES:
        return RESULT_TOLERANCES[column]
    base = column.split(_PER_SENSOR_SUFFIX)[0]
    return RESULT_TOLERANCES.get(base, (0.0, 0.0))
