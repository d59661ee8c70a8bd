"""The portable target (railcert.harness.determinism): in force everywhere, and the same bytes every time.

The root ``conftest.py`` pins this process; campaign workers pin themselves in ``_init_worker``.
"""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from railcert.harness import campaign, determinism
from railcert.harness.determinism import (PORTABLE_AVX512_CPU, PORTABLE_AVX512_FEATURES, PORTABLE_AVX512_VECTOR_WIDTH,
                                          PORTABLE_CPU, PORTABLE_FEATURES, PORTABLE_TARGET_VARIABLE,
                                          PORTABLE_VECTOR_WIDTH, RESULT_TOLERANCES, DeterminismError,
                                          determinism_info, host_isa, portable_target, tolerance_for)
from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.engines.mitsuba_engine import mitsuba_status
from railcert.sensors.engines.testing import box_mesh, grid_mesh
from railcert.sensors.lidar import draw_laser_bias, simulate, velodyne_spec
from railcert.sensors.range import FrameRequest, SceneOptics

from railcert.sensors.camera.tests import golden_cases



@pytest.fixture(autouse=True)
def _llvm_variant():
    """The pin is about Mitsuba's LLVM variant, which .ci/setup provides (libLLVM 19): its absence is a failure."""
    status = mitsuba_status()
    assert status[0] == "llvm_ad_rgb", f"Mitsuba's LLVM variant is not available ({status}); .ci/setup installs libllvm19"

#: A fresh railcert process: pin first, then one LiDAR rotation and one camera frame, bytes as hex.
FRESH_PROCESS = """
import json, sys
from railcert.harness.determinism import pin_portable_target, determinism_info
pin_portable_target()
from railcert.harness.tests.test_determinism import scan_and_frame
print(json.dumps({"key": determinism_info()["key"], "cpu": determinism_info()["jit"]["cpu"],
                  "digests": scan_and_frame()}))
"""


def scan_and_frame() -> dict:
    """SHA-256 digests of one HDL-64E rotation's points (Mitsuba engine, noise on) and one camera frame."""
    import hashlib

    engine = make_engine("mitsuba", [
        MeshInstance(0, *grid_mesh(4, 4, 160.0, 160.0)),
        MeshInstance(1, *box_mesh([8.0, -2.0, 0.0], [12.0, 2.0, 1.6])),
        MeshInstance(2, *box_mesh([-40.0, 5.0, 0.0], [-38.0, 9.0, 4.0])),
    ])
    pose = np.eye(4)
    pose[2, 3] = 1.8
    spec = velodyne_spec(noise=True)
    frame = simulate(spec, engine, lambda t: np.repeat(pose[None], len(np.atleast_1d(t)), 0),
                     scene=SceneOptics(reflectivity_by_object=np.array([0.3, 0.9, 0.05])),
                     request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(11),
                                          laser_bias_m=draw_laser_bias(spec, np.random.default_rng(7))))
    world, kwargs = golden_cases.cases()["clear_grey"]
    image, radiance = golden_cases.render_case(world, kwargs)
    return {name: hashlib.sha256(array.tobytes()).hexdigest()
            for name, array in (("points", frame.points), ("image", image), ("radiance", radiance))}


def _cpuinfo_flags() -> set[str]:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


def _run_fresh(script: str, env: dict | None = None) -> str:
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600,
                          env={**os.environ, **(env or {})})
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout.strip().splitlines()[-1]


def test_the_pin_is_in_force_in_the_test_process():
    info = determinism_info()
    assert info["pinned"], info["notes"]
    jit = info["jit"]
    assert (jit["cpu"], jit["features"], jit["vector_width"]) == portable_target()
    if not os.environ.get(PORTABLE_TARGET_VARIABLE):  # the host's best: AVX-512 where Embree runs avx512 kernels
        avx512 = info["host"]["embree_isa"] == "avx512"
        assert portable_target() == ((PORTABLE_AVX512_CPU, PORTABLE_AVX512_FEATURES, 16) if avx512
                                     else (PORTABLE_CPU, PORTABLE_FEATURES, 8))
    assert jit["fast_math"] is False
    assert info["numpy"]["pinned"] and not any(f.startswith("AVX512") or f == "X86_V4" for f in info["numpy"]["active"])
    # one key for both targets, named by the AVX2 one: they give the same bytes (the contract)
    assert info["key"].startswith(f"jit={PORTABLE_CPU}/{PORTABLE_VECTOR_WIDTH}/fastmath=0|")


def test_the_target_variable_chooses_a_level_and_refuses_what_cannot_run(monkeypatch):
    avx2_host, avx512_host = {"embree_isa": "avx2"}, {"embree_isa": "avx512"}
    monkeypatch.delenv(PORTABLE_TARGET_VARIABLE, raising=False)
    assert portable_target(avx2_host) == (PORTABLE_CPU, PORTABLE_FEATURES, PORTABLE_VECTOR_WIDTH)
    assert portable_target(avx512_host) == (PORTABLE_AVX512_CPU, PORTABLE_AVX512_FEATURES,
                                            PORTABLE_AVX512_VECTOR_WIDTH)
    monkeypatch.setenv(PORTABLE_TARGET_VARIABLE, "x86-64-v3")
    assert portable_target(avx512_host) == (PORTABLE_CPU, PORTABLE_FEATURES, PORTABLE_VECTOR_WIDTH)
    monkeypatch.setenv(PORTABLE_TARGET_VARIABLE, "x86-64-v4")
    with pytest.raises(DeterminismError, match="RAILCERT_PORTABLE_TARGET=x86-64-v4: this host lacks AVX-512"):
        portable_target(avx2_host)
    monkeypatch.setenv(PORTABLE_TARGET_VARIABLE, "avx512")
    with pytest.raises(DeterminismError, match="RAILCERT_PORTABLE_TARGET='avx512': not a portable target; valid: "
                                               "x86-64-v3, x86-64-v4, or unset"):
        portable_target(avx512_host)


@pytest.mark.skipif(host_isa()["embree_isa"] != "avx512",
                    reason="the AVX-512 target runs only on a host with AVX-512 F/BW/CD/DQ/VL")
def test_both_portable_targets_give_the_same_bytes():
    """The contract's claim for AVX-512 hosts: their 16-lane target computes what the 8-lane AVX2 one does."""
    runs = {level: json.loads(_run_fresh(FRESH_PROCESS, {PORTABLE_TARGET_VARIABLE: level}))
            for level in ("x86-64-v3", "x86-64-v4")}
    assert (runs["x86-64-v3"]["cpu"], runs["x86-64-v4"]["cpu"]) == (PORTABLE_CPU, PORTABLE_AVX512_CPU)
    assert runs["x86-64-v4"]["digests"] == runs["x86-64-v3"]["digests"]
    assert runs["x86-64-v4"]["key"] == runs["x86-64-v3"]["key"] == determinism_info()["key"]


def test_the_pin_is_in_force_in_a_spawned_campaign_worker():
    context = multiprocessing.get_context("spawn")  # as run_campaign starts its workers
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=context, initializer=campaign._init_worker,
                                                initargs=(1,)) as pool:
        worker = pool.submit(determinism_info).result(timeout=600)
    assert worker["pinned"], worker["notes"]
    assert worker["key"] == determinism_info()["key"]
    assert worker["jit"]["fast_math"] is False
    # the worker inherited numpy's switch before it imported numpy
    assert set(determinism.NUMPY_AVX512_TARGETS) <= set(worker["numpy"]["disabled"].split())


def test_determinism_info_reports_the_host_and_the_native_target():
    info = determinism_info()
    flags = _cpuinfo_flags()
    host = info["host"]
    assert (host["avx2"], host["fma"], host["avx512f"], host["avx512vl"]) == \
        tuple(f in flags for f in ("avx2", "fma", "avx512f", "avx512vl"))
    # Embree's pick (common/sys/sysinfo.h): AVX2 needs AVX2, FMA3, BMI1, BMI2 and LZCNT (Linux: abm)
    avx2 = all(f in flags for f in ("avx2", "fma", "bmi1", "bmi2", "abm"))
    avx512 = avx2 and all(f in flags for f in ("avx512f", "avx512cd", "avx512dq", "avx512bw", "avx512vl"))
    assert info["embree"]["isa"] == ("avx512" if avx512 else "avx2" if avx2 else host["embree_isa"])
    assert info["embree"]["pinned"] is False
    # Dr.Jit's own width rule (drjit-core llvm_core.cpp): 16 lanes with AVX512VL, else 8 with AVX
    native_cpu, native_features, native_width = info["jit"]["native"]
    assert native_width == (16 if "avx512vl" in flags else 8)
    assert ("+avx512f" in native_features) == ("avx512f" in flags)
    assert info["jit"]["llvm"].split(".")[0] == "19"
    assert set(info["numpy"]["active"]) <= set(info["numpy"]["dispatch"])
    assert info["versions"]["drjit"] == __import__("drjit").__version__
    json.dumps(info)  # the manifest stores it as it is


def test_numpy_starts_without_avx512_when_the_switch_comes_first():
    """A process whose environment has the switch before numpy's import runs only X86_V3 and below."""
    from numpy._core._multiarray_umath import __cpu_dispatch__

    # the literal for environments set before Python starts names exactly this numpy's AVX-512 targets
    assert determinism.NUMPY_AVX512_TARGETS == tuple(f for f in __cpu_dispatch__ if f.startswith("AVX512")
                                                     or f == "X86_V4")
    script = ("from numpy._core._multiarray_umath import __cpu_features__ as f, __cpu_dispatch__ as d; "
              "import json; print(json.dumps([x for x in d if f[x]]))")
    active = json.loads(_run_fresh(script, {"NPY_DISABLE_CPU_FEATURES": " ".join(determinism.NUMPY_AVX512_TARGETS)}))
    assert not any(f.startswith("AVX512") or f == "X86_V4" for f in active)
    assert ("X86_V3" in active) == ("avx2" in _cpuinfo_flags())


def test_the_pin_exports_numpys_switch_even_after_numpy_was_imported():
    script = ("import os, numpy; from railcert.harness.determinism import pin_portable_target; "
              "pin_portable_target(); print(os.environ['NPY_DISABLE_CPU_FEATURES'])")
    exported = _run_fresh(script, {"NPY_DISABLE_CPU_FEATURES": "AVX512_SPR"}).split()
    assert exported == ["AVX512_SPR", "X86_V4", "AVX512_ICL"]  # the user's value first, nothing twice


def test_fast_math_is_off_only_in_the_thread_that_pinned():
    """Dr.Jit's flags are per thread (drjit-core internal.h, ``tls.flags``): the documented limit."""
    import drjit as dr

    seen = {}
    thread = threading.Thread(target=lambda: seen.update(fast_math=dr.flag(dr.JitFlag.FastMath)))
    thread.start()
    thread.join()
    assert dr.flag(dr.JitFlag.FastMath) is False and seen["fast_math"] is True


def test_a_lidar_scan_and_a_camera_frame_give_the_same_bytes_twice_and_in_a_fresh_process():
    first, second = scan_and_frame(), scan_and_frame()
    assert first == second
    fresh = json.loads(_run_fresh(FRESH_PROCESS))
    assert fresh["key"] == determinism_info()["key"]
    assert fresh["digests"] == first


def test_kernels_compiled_before_the_pin_are_not_reused():
    """Native kernels first, then the pin: the pinned bytes are a fresh pinned process's bytes."""
    script = ("import json\nfrom railcert.harness.tests.test_determinism import scan_and_frame\n"
              "native = scan_and_frame()\n"
              "from railcert.harness.determinism import pin_portable_target\npin_portable_target()\n"
              "print(json.dumps({'native': native, 'pinned': scan_and_frame()}))")
    late = json.loads(_run_fresh(script))
    assert late["pinned"] == scan_and_frame()
    # on this machine fast math visibly changes the camera's radiance (Dr.Jit's rsqrt estimate)
    assert late["native"]["radiance"] != late["pinned"]["radiance"]


def test_result_tolerances_name_results_columns_and_refine_per_sensor():
    assert tolerance_for("first_detection_m_by_front_lidar") == RESULT_TOLERANCES["first_detection_m"]
    assert tolerance_for("detected") == (0.0, 0.0) and tolerance_for("false_alarms_by_front_lidar") == (0.0, 0.0)
    assert all(rtol >= 0 and atol >= 0 for rtol, atol in RESULT_TOLERANCES.values())
    # a flipped point among a thousand is within the precision tolerance, a flipped verdict never
    assert RESULT_TOLERANCES["point_recall"][1] >= 1e-3
