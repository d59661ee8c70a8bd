"""One scan interval in time slices run as tasks on an executor, merged into exactly the single pass (issue 15).

``railcert scan FILE --case ID --sensor NAME --out OUT --slices N [--executor process|ray] [--workers W]
[--address ADDR]``: a huge frame (a LiDAR rotation of millions of rays, a depth camera's long sequence) split
into ``N`` slices of its scan interval (thesis §6.5.2 scalability: :func:`railcert.harness.scan.scan_case`'s
``time_slice=(k, N)``), each slice a task of an executor of the registry
(:data:`railcert.harness.executors.EXECUTORS`: the local process pool, or Ray tasks on a cluster), each worker
prepared as a campaign's (:func:`railcert.harness.caserun.init_worker`: the portable target pinned), and the
slices merged by :func:`railcert.harness.scan.delivered_slices`, byte for byte the single pass's frame and
failure note (``tests/test_scan_slices_on_executors.py``, and on a Ray cluster ``tests/test_ray_executor.py``).

Before any slice runs the driver refuses what a slice would refuse
(:func:`railcert.harness.scan.check_sliced_scan`: a slice count the scan cannot be split into, failures
acting on the frame without ``failures=False``) and resolves the engine once, so every worker simulates
with the driver's (a worker without libLLVM does not fall back to another engine).  A slice that raises a
railcert error re-raises it here (as the single pass would); one whose worker dies twice, or that runs past
``timeout_s``, or raises anything else, is a :class:`SliceError` (exit 3: the scan is incomplete), and the
slices still running are cancelled.
"""

from __future__ import annotations

import os
from typing import Any

from railcert.harness.campaign import case_resources
from railcert.harness.caserun import init_worker
from railcert.harness.errors import RailcertError
from railcert.harness.executor import Task, cores_per_worker
from railcert.harness.executors import DEFAULT_EXECUTOR, open_executor
from railcert.harness.expand import Case, expand, find_case
from railcert.harness.memo import BoundedMemo
from railcert.harness.outcomes import EXIT_CRASHED
from railcert.harness.scan import (DeliveredScan, ScanError, build_case_world, check_sliced_scan, delivered_slices,
                                   scan_case_delivered)
from railcert.harness.scenario import DEFAULT_MAX_CASES, ScenarioSpec, load_scenario
from railcert.harness.scenario.schema import suggest
from railcert.harness.world.world import World
from railcert.sensors.engines import default_engine_name, make_engine

__all__ = ["scan_in_slices", "scan_slice", "SliceError"]


class SliceError(RailcertError):
    """A slice of a scan did not finish on its executor: its worker died twice, it timed out, or it raised
    something other than a railcert error (exit 3: the scan is incomplete, nothing is written)."""

    exit_code = EXIT_CRASHED


#: What one worker keeps between its slices: the loaded scenario and the case's world and engine (slices of one
#: scan go to a handful of workers; each builds the world and its acceleration structure once).
_WORKER_SCANS = BoundedMemo(1)


def scan_slice(path: str, loader: tuple, case_id: str, sensor_name: str, engine_name: str, time_s: float,
               n_frames: int, failures: bool, k: int, n_slices: int) -> DeliveredScan:
    """The task of one slice, in a worker: :func:`railcert.harness.scan.scan_case_delivered` of slice ``k``
    (0-based) of ``n_slices``.  ``loader``: ``(max_cases, scenario_root, max_texture_mpixel)`` of
    :func:`railcert.harness.scenario.load_scenario`."""

    def build() -> tuple[Any, Any, Any, Any]:
        max_cases, scenario_root, max_texture_mpixel = loader
        spec = load_scenario(path, max_cases=max_cases, scenario_root=scenario_root,
                             max_texture_mpixel=max_texture_mpixel)
        case = find_case(expand(spec), case_id)
        world = build_case_world(spec, case)
        return spec, case, world, make_engine(engine_name, world.to_mesh_instances())

    spec, case, world, engine = _WORKER_SCANS.get_or_build((path, loader, case_id, engine_name), build)
    return scan_case_delivered(spec, case, sensor_name, time_s=time_s, failures=failures, engine=engine,
                               world=world, time_slice=(k, n_slices), n_frames=n_frames)


def scan_in_slices(path: str | os.PathLike, case_id: str, sensor_name: str, n_slices: int, *, time_s: float = 0.0,
                   n_frames: int = 1, failures: bool = True, engine_name: str | None = None,
                   executor: str = DEFAULT_EXECUTOR, workers: int | None = None, address: str | None = None,
                   timeout_s: float | None = None, max_cases: int = DEFAULT_MAX_CASES,
                   scenario_root: str | os.PathLike | None = None, max_texture_mpixel: float | None = None,
                   prepared: tuple[ScenarioSpec, Case, World] | None = None) -> DeliveredScan:
    """The scan of ``sensor_name`` in case ``case_id`` of the scenario at ``path`` (module docstring), as
    :func:`railcert.harness.scan.scan_case_delivered` gives it in one pass, in ``n_slices`` tasks on ``executor``.

    Parameters
    ----------
    path : path of the scenario file
    case_id : str
        A case id, a unique prefix of one, or ``"first"`` (:func:`railcert.harness.expand.find_case`).
    n_slices : int
        Slices of the scan interval (a LiDAR's firing sequences or mirror steps, a depth camera's ``n_frames``).
    time_s, n_frames, failures : as :func:`~railcert.harness.scan.scan_case_delivered`
    engine_name : str, optional
        The ray engine (None: the default, resolved here, once, for every worker).
    executor, workers, address : as ``railcert run``'s ``--executor``, ``--workers``, ``--address``
        ``workers`` None: the executor's own (the process pool: this machine's cores; Ray: the cluster's CPUs).
    timeout_s : float, optional
        Each slice's limit (None: none).
    max_cases, scenario_root, max_texture_mpixel : as :func:`railcert.harness.scenario.load_scenario`
    prepared : (ScenarioSpec, Case, World), optional
        The scenario loaded from ``path`` with these options, the case ``case_id`` selects and its world, where
        the caller has them already (the driver's checks read them; each worker loads and builds its own).

    Returns
    -------
    DeliveredScan
        The merged frame (byte for byte the single pass's) and the failure note of the frame.

    Raises
    ------
    RailcertError
        Bad input (the scenario, the case, the sensor, the slice count, failures on a sliced frame, the
        executor's settings), refused before any slice runs; a railcert error a slice raised.
    SliceError
        A slice lost, timed out or crashed.
    """
    path = str(path)
    loader = (max_cases, None if scenario_root is None else str(scenario_root), max_texture_mpixel)
    if prepared is None:
        spec = load_scenario(path, max_cases=max_cases, scenario_root=scenario_root,
                             max_texture_mpixel=max_texture_mpixel)
        case = find_case(expand(spec), case_id)
        prepared = spec, case, build_case_world(spec, case)
    _, case, world = prepared
    names = [sensor.name for sensor in world.spec.sensors]
    if sensor_name not in names:
        raise ScanError(f"sensor_name={sensor_name!r}: no such sensor in {path}{suggest(sensor_name, names)} "
                        f"Sensors: {', '.join(names) or 'none'}")
    check_sliced_scan(world, sensor_name, n_slices, time_s=time_s, n_frames=n_frames, failures=failures)
    engine_name = engine_name or default_engine_name()
    # Dr.Jit threads per slice: this machine's cores over the slices that run at once, as a campaign's cases
    threads = cores_per_worker(max(1, min(workers or os.cpu_count() or 1, n_slices)))
    tasks = [Task(f"slice {k + 1}/{n_slices}",
                  (path, loader, case.case_id, sensor_name, engine_name, float(time_s), n_frames, failures, k,
                   n_slices), timeout_s, case_resources(engine_name, threads))
             for k in range(n_slices)]
    parts: dict[str, DeliveredScan] = {}
    with open_executor(executor, scan_slice, workers=workers, initializer=init_worker, initargs=(threads,),
                       on_retry=None, address=address) as pool:
        for outcome in pool.map(tasks):
            if outcome.status != "done":
                raise _slice_failed(outcome, case.case_id, sensor_name)
            parts[outcome.key] = outcome.value
    return delivered_slices(parts[task.key] for task in tasks)


def _slice_failed(outcome: Any, case_id: str, sensor_name: str) -> RailcertError:
    """What a slice's outcome other than ``"done"`` raises (the pool is closed on the way out, cancelling the rest)."""
    where = f"{outcome.key} of sensor {sensor_name!r} (case {case_id})"
    if outcome.status == "raised" and isinstance(outcome.error, RailcertError):
        return outcome.error  # what the single pass would have raised
    if outcome.status == "raised":
        return SliceError(f"{where}: raised in its worker:\n{(outcome.traceback or repr(outcome.error)).rstrip()}")
    if outcome.status == "timeout":
        return SliceError(f"{where}: timed out after {outcome.timeout_s:g} s (timeout_s={outcome.timeout_s:g}); its "
                          "worker was killed; give a larger timeout, or more slices")
    return SliceError(f"{where}: its worker died ({outcome.lost_because()}) {outcome.attempts} times, the last in a "
                      "fresh worker; nothing is written")
