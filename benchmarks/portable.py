"""A benchmark's own process on the portable target, as every railcert process (the determinism contract).

``import portable`` before numpy, at the top of each benchmark that runs railcert's kernels in its own
process: ``import railcert`` sets ``NPY_DISABLE_CPU_FEATURES`` before numpy reads it, and
:func:`railcert.harness.determinism.pin_portable_target` pins Dr.Jit's LLVM target (``haswell`` at 8 lanes, or
``x86-64-v4`` at 16 on an AVX-512 host; fast math off) before the first kernel compiles. The ``railcert`` CLI,
each campaign worker and the test suite do the same, so what a benchmark times (or tabulates: the track
detector's accuracy table) is what a campaign runs.

Why it is here: until the fourteenth session (2026-12-24) the benchmarks ran Dr.Jit's native target. On the
AVX2 hosts of the earlier sessions that was ``znver3`` at 8 lanes with fast math on, within the run-to-run
spread of the pinned one (benchmarks/README.md, "Determinism across CPUs"); on an AVX-512 host it is 16 lanes,
and the camera's ``rsqrt`` the hardware estimate, so kernels and bytes were not the campaign's.
``benchmarks/bench_determinism.py`` alone compares Dr.Jit's native target with the pinned ones, in processes
of its own, and does not import this.
"""

from __future__ import annotations

import pathlib
import sys

if "numpy" in sys.modules:  # numpy chose its kernels at its import: too late to pin them
    raise ImportError("import portable before numpy (benchmarks/portable.py): numpy reads "
                      "NPY_DISABLE_CPU_FEATURES once, when it is imported")

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import railcert  # noqa: E402,F401  (first: sets NPY_DISABLE_CPU_FEATURES before anything imports numpy)
from railcert.harness.determinism import pin_portable_target  # noqa: E402

#: What the pin put in force (``jit_cpu``, ``jit_vector_width``, ``embree_isa``, ...).
INFO = pin_portable_target()
