"""The benchmarks time what a campaign runs: each imports ``benchmarks/portable.py`` (the portable target;
benchmarks/portable.py says why) before any module that brings numpy in.

``bench_ray.py`` once imported pyarrow, and so numpy with its AVX-512 kernels, before railcert could switch
them off: its driver's determinism key then differed from its Ray workers', and the executor's identity probe
refused to send a case (benchmarks/README.md, "Measured again on the default engine").
"""

from __future__ import annotations

import ast
import pathlib

import pytest

BENCHMARKS = pathlib.Path(__file__).resolve().parents[1] / "benchmarks"
#: Compares Dr.Jit's native target with the pinned ones, each in a process of its own (its docstring); and the
#: module that pins the target itself.
NOT_PINNED = {"bench_determinism.py", "portable.py"}
#: Top-level packages that import numpy (or load kernels) when imported: none may come before ``portable``.
NUMPY_USERS = {"numpy", "pyarrow", "pandas", "scipy", "cv2", "matplotlib", "drjit", "mitsuba", "open3d", "railcert"}


def _top_level_imports(path: pathlib.Path) -> list[str]:
    """The top-level modules a file imports at module level, in order (``from __future__`` left out)."""
    names = []
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            names += [alias.name.split(".")[0] for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module != "__future__":
            names.append(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("path", sorted(p for p in BENCHMARKS.glob("*.py") if p.name not in NOT_PINNED),
                         ids=lambda p: p.name)
def test_a_benchmark_imports_the_portable_target_before_numpy(path):
    imports = _top_level_imports(path)
    users = [k for k, name in enumerate(imports) if name in NUMPY_USERS]
    if not users:
        return  # nothing of numpy's at module level (it runs railcert in child processes, or pins it later)
    pinned = imports.index("portable") if "portable" in imports else None
    assert pinned is not None and pinned < users[0], (
        f"{path.name}: imports {imports[users[0]]!r} at module level before `import portable`; put "
        "`import portable  # noqa: F401` above it (benchmarks/portable.py: numpy reads NPY_DISABLE_CPU_FEATURES "
        "once, when it is imported)")
