"""The executor ``ray``: cases as Ray tasks on a cluster, with the process pool's retries, timeouts and outcomes.

``railcert run FILE --executor ray --address auto`` (a running cluster;
``ray://host:port`` through Ray Client; ``host:port`` of its head) or without
``--address`` (``ray.init()``'s choice: the cluster ``RAY_ADDRESS`` names, or
the one ``ray start`` last started on this machine, else an instance of its
own for the run, stopped at its end).  Ray is an optional, heavy
dependency: it is imported only here, when a run asks for it, so a local run
never needs it installed or started.

Each task runs :func:`railcert.harness.executor.call_contained` around the
campaign's case function in a Ray worker, after the campaign's initializer
(once per worker process: it pins the portable target, so results are
bit-identical to the process pool's).  The driver keeps at most ``workers``
tasks in flight (default: the cluster's CPUs over the CPUs a case asks for),
so a task starts when it is submitted and its ``timeout_s`` counts from then.

* A task whose worker dies (``WorkerCrashedError``, a node lost, Ray's
  out-of-memory killer) runs once more, in a fresh worker process (a
  runtime environment of its own) spread to another node where there is
  one; dying again, it is ``"lost"`` with Ray's reason.
* A task past its ``timeout_s`` is cancelled (``ray.cancel(force=True)``
  kills its worker) and reported ``"timeout"``.
* What the task function raises is ``"raised"``, as in the process pool.

Before the first case the driver refuses (:class:`ExecutorSettingError`, one
line, exit 2) a cluster no alive node of which can hold a case's resources
(:func:`check_fits`: Ray would keep its tasks pending for ever) and a node whose
workers, prepared by the initializer, report another :func:`worker_identity`
(railcert version, commit and diff, Python, determinism key) than the driver
prepared the same way (:func:`check_same_identity`; one probe task per node),
and a driver that imported numpy before railcert (a script importing numpy,
pyarrow or pandas first: numpy's AVX-512 kernels run in it on an AVX-512
host, so its key could never be the workers'; ``numpy_pinned=False``).

The workers get the driver's ``PYTHONPATH`` (plug-ins on it are found as in
the driver; Ray itself adds the driver's working directory),
``DRJIT_LIBLLVM_PATH`` and ``NPY_DISABLE_CPU_FEATURES`` (numpy reads it when
it is imported, before any initializer runs: railcert.harness.determinism).
railcert and the plug-ins a run names are installed on every node, as on
the driver.
"""

from __future__ import annotations

import os
import platform
import re
import socket
import time
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, Mapping

from railcert.harness.determinism import determinism_key, numpy_dispatch
from railcert.harness.history.reuse import source_state
from railcert.harness.executor import (MAX_START_FAILURES, ExecutorSettingError, Outcome, Task, WorkerStartError,
                                       call_contained)

__all__ = ["RayExecutor", "ray_task", "check_fits", "check_same_identity", "worker_identity"]

#: The environment variables a worker needs from the driver before its interpreter starts.
_FORWARDED_ENV = ("PYTHONPATH", "NPY_DISABLE_CPU_FEATURES", "DRJIT_LIBLLVM_PATH")
#: (initializer, initargs) already run in this worker process.
_INITIALIZED: set[tuple[Any, tuple]] = set()
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def ray_task(fn: Callable[..., Any], initializer: Callable[..., Any] | None, initargs: tuple,
             args: tuple) -> tuple[str, Any, str | None]:
    """The body of every Ray task: the initializer once per worker process, then ``fn(*args)`` contained.

    Returns ``("start-failed", None, traceback)`` when the initializer raises, else
    :func:`railcert.harness.executor.call_contained`'s ``(status, value or exception, traceback)``.
    """
    key = (initializer, tuple(initargs))
    if initializer is not None and key not in _INITIALIZED:
        status, _, text = call_contained(initializer, tuple(initargs))
        if status != "done":
            return "start-failed", None, text
        _INITIALIZED.add(key)
    return call_contained(fn, args)


@dataclass
class _Running:
    task: Task
    attempts: int
    deadline: float | None


def _ray() -> Any:
    """Ray, imported on first use."""
    try:
        import ray  # heavy, optional: Ray (about 2 s to import) is needed only for --executor ray
    except ImportError as exc:
        raise ExecutorSettingError(f"executor='ray' needs Ray, which is not installed here ({exc}); install it with "
                               "`pip install 'railcert[ray]'` (or `pip install ray`), or run with --executor "
                               "process") from None
    return ray


#: How long the head's port may take to accept a TCP connection before the address counts as unreachable.
REACH_TIMEOUT_S = 5.0


def _check_reachable(address: str | None, *, timeout_s: float = REACH_TIMEOUT_S) -> None:
    """Refuse an explicit ``HOST:PORT`` / ``ray://HOST:PORT`` whose port does not answer, at once.

    Ray itself retries a dead address for minutes before it gives up; a TCP connect tells in seconds.
    ``auto`` and None are Ray's own lookup and are left to it.
    """
    if address is None or address == "auto":
        return
    match = re.fullmatch(r"(?:ray://)?\[?([^\]]+?)\]?:(\d+)", address)
    if match is None:
        raise ExecutorSettingError(f"address={address!r}: not an address; give HOST:PORT, ray://HOST:PORT or auto")
    host, port = match.group(1), int(match.group(2))
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ExecutorSettingError(
            f"address={address!r}: nothing answers at {host}:{port} within {timeout_s:g} s ({exc.strerror or exc}); "
            "start the cluster first (ray start --head --port PORT), or give its head as --address HOST:PORT, "
            "auto or ray://HOST:PORT") from None


def _auto_not_found(address: str | None, exc: ConnectionError) -> ExecutorSettingError | None:
    """The one line for ``auto`` when Ray's lookup finds no cluster (``RAY_ADDRESS``, the last ``ray start``
    here, a running GCS); None for any other failure."""
    if address != "auto" or "Could not find any running Ray instance" not in str(exc):
        return None
    return ExecutorSettingError("address='auto': no running Ray cluster found (RAY_ADDRESS is not set, and no "
                                "`ray start` cluster runs on this machine); start one with `ray start --head`, "
                                "give its head as --address HOST:PORT or ray://HOST:PORT, or leave --address out "
                                "for a Ray instance of the run's own")


_GIB = 1024 ** 3
#: How each Ray resource of a case is shown, and the option that sets it.
_RESOURCE_TERMS = {"CPU": ("CPU", "--ray-cpus-per-case"), "memory": ("GiB of memory", "--ray-memory-gb-per-case"),
                   "GPU": ("GPU", "--engine open3d (a GPU engine asks for one GPU per case)")}


def _amount(resource: str, value: float) -> str:
    return f"{round(value / _GIB, 2):g}" if resource == "memory" else f"{value:g}"


def check_fits(need: Mapping[str, float], nodes: Iterable[Mapping[str, Any]]) -> None:
    """Refuse a case request (Ray resource names: ``CPU``, ``memory`` in bytes, ``GPU``) that no alive node of
    ``nodes`` (``ray.nodes()``) can ever hold: Ray would keep such a task pending for ever.

    Raises
    ------
    ExecutorSettingError
        Naming the resource, the amount a case asks for, the largest node's amount and how to fix it.
    """
    need = {name: float(amount) for name, amount in need.items() if amount}
    alive = [(node.get("NodeManagerAddress", "?"), node.get("Resources", {})) for node in nodes if node.get("Alive")]
    if not alive:
        raise ExecutorSettingError("the Ray cluster has no alive node; start one (ray start --head) and run again")
    for name, amount in need.items():
        where, most = max(((where, float(res.get(name, 0.0))) for where, res in alive), key=lambda item: item[1])
        if most < amount:
            unit, option = _RESOURCE_TERMS.get(name, (name, "a smaller request"))
            fix = (f"ask for at most {_amount(name, most)} ({option})" if most > 0 else f"use {option}")
            raise ExecutorSettingError(
                f"{name}={_amount(name, amount)}: a case asks for {_amount(name, amount)} {unit} and the largest "
                f"node of the Ray cluster ({where}) has {_amount(name, most)}, so no case could ever start; {fix}, "
                f"or add a node with at least {_amount(name, amount)} {unit}")
    if not any(all(float(res.get(name, 0.0)) >= amount for name, amount in need.items()) for _, res in alive):
        asked = ", ".join(f"{name}={_amount(name, amount)}" for name, amount in need.items())
        raise ExecutorSettingError(f"{asked}: no node of the Ray cluster has all a case asks for at once (each "
                                   "alone fits on some node); ask for less (--ray-cpus-per-case, "
                                   "--ray-memory-gb-per-case), or add a node that has it all")


#: How long a node's worker may take to start, run the initializer and answer the identity probe.
PROBE_TIMEOUT_S = 300.0

def worker_identity() -> dict[str, str | None]:
    """What decides the bytes a process here produces: railcert's version, the commit and uncommitted diff of
    its checkout (:func:`railcert.harness.history.reuse.source_state`), Python's version and the determinism key
    (:func:`railcert.harness.determinism.determinism_key`)."""
    return {**source_state(), "python": platform.python_version(), "determinism_key": determinism_key()}


def check_same_identity(driver: Mapping[str, Any], worker: Mapping[str, Any], *, node: str) -> None:
    """Refuse a worker whose :func:`worker_identity` differs from the driver's, naming both values.

    Raises
    ------
    ExecutorSettingError
        One line: each differing field with the worker's and the driver's value, and how to fix it.
    """
    differ = [f"{name}={worker.get(name)!r} there, {driver.get(name)!r} on the driver"
              for name in sorted(set(driver) | set(worker)) if worker.get(name) != driver.get(name)]
    if differ:
        raise ExecutorSettingError(
            f"the Ray workers on node {node} do not run the driver's railcert: {'; '.join(differ)}; their results "
            "would not be this machine's, so no case was sent; install the same railcert, commit and Python on "
            "every node (and nodes of the driver's CPU kind: railcert.harness.determinism), or run with "
            "--executor process")


def _driver_identity(initializer: Callable[..., Any] | None, initargs: tuple) -> dict[str, str | None]:
    """:func:`worker_identity` of the driver after the workers' initializer (it pins the portable target here
    as there; the driver runs no case).

    Raises
    ------
    ExecutorSettingError
        numpy was imported in the driver before railcert (a script that imports numpy, pyarrow or pandas
        first), so it runs its AVX-512 kernels here and no pin can switch them off any more: the driver's
        key could never be its workers', and the message says so instead of blaming the nodes.
    """
    status, identity, text = ray_task(worker_identity, initializer, initargs, ())
    if status != "done":
        raise WorkerStartError(f"the driver cannot prepare itself as a worker would:\n{text.rstrip()}")
    if initializer is not None and not numpy_dispatch()["pinned"]:
        raise ExecutorSettingError(
            "numpy_pinned=False: this process imported numpy before railcert, so numpy runs its AVX-512 kernels "
            "here and the driver's determinism key is not its workers' (railcert.harness.determinism); no case "
            "was sent; import railcert before numpy (and pyarrow, pandas) in the script that starts the run, or "
            f"set NPY_DISABLE_CPU_FEATURES='{os.environ.get('NPY_DISABLE_CPU_FEATURES', '')}' before Python "
            "starts, or run it with `railcert run`")
    return identity


def _reason(error: BaseException) -> str:
    """Ray's account of a lost worker on one line: its exception type, first sentence and exit detail."""
    text = _ANSI.sub("", str(error))
    first = text.strip().splitlines()[0] if text.strip() else ""
    detail = re.search(r"Worker exit type: \S+(?: Worker exit detail: [^.]*)?", text)
    return f"{type(error).__name__}: {first}" + (f" ({detail.group(0)})" if detail else "")


class RayExecutor:
    """``RayExecutor(fn, workers=N, initializer=f, initargs=(...), address="auto")``; ``map`` as the process
    pool's (:class:`railcert.harness.executor.Executor`).

    ``workers``: tasks in flight at most (None: the cluster's CPUs over a task's CPUs).  ``retries`` (default
    1): how many more times a task whose worker died runs, each in a fresh worker process.  ``address``:
    passed to ``ray.init`` (None: ``RAY_ADDRESS``, the cluster ``ray start`` last started here, else an
    instance of its own).
    """

    def __init__(self, fn: Callable[..., Any], *, workers: int | None = None,
                 initializer: Callable[..., Any] | None = None, initargs: tuple = (), retries: int = 1,
                 on_retry: Callable[[str, int | None], None] | None = None, address: str | None = None):
        if workers is not None and workers < 1:
            raise ValueError(f"workers={workers}: must be at least 1")
        self.fn, self.workers, self.initializer, self.initargs = fn, workers, initializer, tuple(initargs)
        self.retries, self.on_retry, self.address = retries, on_retry, address
        self._running: dict[Any, _Running] = {}
        self._connected_here = False
        self._remote: Any = None

    def _connect(self) -> Any:
        ray = _ray()
        if not ray.is_initialized():
            _check_reachable(self.address)
            env = {name: os.environ[name] for name in _FORWARDED_ENV if name in os.environ}
            with warnings.catch_warnings():  # Ray's notice about a future default of accelerator variables
                warnings.simplefilter("ignore", FutureWarning)
                try:
                    ray.init(address=self.address, include_dashboard=False, log_to_driver=False,
                             logging_level="warning", runtime_env={"env_vars": env})
                except (ConnectionError, ValueError, RuntimeError) as exc:  # no cluster there, a malformed address
                    if isinstance(exc, ConnectionError) and (error := _auto_not_found(self.address, exc)):
                        raise error from None
                    raise ExecutorSettingError(
                        f"address={self.address!r}: Ray cannot connect ({type(exc).__name__}: {exc}); start the "
                        "cluster first (ray start --head), or give its head as --address HOST:PORT, auto or "
                        "ray://HOST:PORT") from None
            self._connected_here = True
        self._remote = ray.remote(ray_task)
        return ray

    def _check_cluster(self, ray: Any, tasks: list[Task]) -> None:
        """Before any case: every task's resources fit one node, and every alive node's workers run the
        driver's railcert (:func:`worker_identity` after the initializer, there and here)."""
        nodes = ray.nodes()
        for resources in {task.resources for task in tasks}:
            need = {"CPU": resources.cpus, "GPU": resources.gpus, "memory": resources.memory_bytes or 0}
            check_fits(need, nodes)
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy  # optional: Ray, as above

        probes = {self._remote.options(num_cpus=0, max_retries=0, name="railcert:identity",
                                       scheduling_strategy=NodeAffinitySchedulingStrategy(node["NodeID"], soft=False))
                  .remote(worker_identity, self.initializer, self.initargs, ()): node.get("NodeManagerAddress", "?")
                  for node in nodes if node.get("Alive")}
        driver = _driver_identity(self.initializer, self.initargs)
        for ref, node in probes.items():
            try:
                status, worker, text = ray.get(ref, timeout=PROBE_TIMEOUT_S)
            except ray.exceptions.GetTimeoutError:
                raise ExecutorSettingError(f"node={node}: a Ray worker there did not answer railcert's identity "
                                           f"probe within {PROBE_TIMEOUT_S:g} s; check the node (ray status), or "
                                           "remove it from the cluster") from None
            except ray.exceptions.RayError as exc:  # its runtime environment or worker process fails to start
                raise WorkerStartError(f"node={node}: a Ray worker there cannot start ({_reason(exc)}); fix the "
                                       "node and run the same command again") from None
            if status != "done":
                raise WorkerStartError(f"a Ray worker on node {node} fails before it runs anything:\n"
                                       f"{text.rstrip()}\nfix it and run the same command again")
            if self.initializer is None:  # workers not prepared: their determinism state is Python's start-up one
                driver.pop("determinism_key", None)
                worker.pop("determinism_key", None)
            check_same_identity(driver, worker, node=node)

    def _slots(self, ray: Any, task: Task) -> int:
        if self.workers is not None:
            return self.workers
        capacity = ray.cluster_resources()
        slots = int(capacity.get("CPU", 1) // max(task.resources.cpus, 1))
        if task.resources.gpus:
            slots = min(slots, int(capacity.get("GPU", 0) // task.resources.gpus))
        if slots < 1:
            raise ExecutorSettingError(f"the Ray cluster has {capacity.get('CPU', 0):g} CPUs and "
                                   f"{capacity.get('GPU', 0):g} GPUs; a case needs {task.resources.cpus} CPUs and "
                                   f"{task.resources.gpus:g} GPUs; add nodes, or run with --executor process")
        return slots

    def _submit(self, task: Task, attempts: int) -> None:
        options: dict[str, Any] = {"num_cpus": task.resources.cpus, "num_gpus": task.resources.gpus,
                                   "max_retries": 0, "retry_exceptions": False, "name": f"railcert:{task.key}"}
        if task.resources.memory_bytes is not None:
            options["memory"] = task.resources.memory_bytes
        if attempts > 0:
            # a runtime environment of its own: Ray starts a fresh worker process for it (never one whose
            # earlier task may have provoked the crash), on another node where one has room
            env = {name: os.environ[name] for name in _FORWARDED_ENV if name in os.environ}
            options["runtime_env"] = {"env_vars": {**env, "RAILCERT_RETRY_OF": task.key}}
            options["scheduling_strategy"] = "SPREAD"
        ref = self._remote.options(**options).remote(self.fn, self.initializer, self.initargs, task.args)
        deadline = time.monotonic() + task.timeout_s if task.timeout_s is not None else None
        self._running[ref] = _Running(task, attempts + 1, deadline)

    def map(self, tasks: Iterable[Task]) -> Iterator[Outcome]:
        """Run ``tasks`` on the cluster; yields one :class:`~railcert.harness.executor.Outcome` per task, in the
        order they finish."""
        queue = list(tasks)
        queue.reverse()  # pop() from the end takes them in their given order
        if not queue:
            return
        ray = self._connect()
        self._check_cluster(ray, queue)
        slots = self._slots(ray, queue[-1])
        start_failures = 0
        try:
            while queue or self._running:
                while queue and len(self._running) < slots:
                    self._submit(queue.pop(), 0)
                for ref in self._ready(ray):
                    outcome, start_failures = self._finish(ray, ref, start_failures)
                    if outcome is not None:
                        yield outcome
                yield from self._cancel_overdue(ray)
        finally:
            self.close()

    def _ready(self, ray: Any) -> list:
        refs = list(self._running)
        deadlines = [r.deadline for r in self._running.values() if r.deadline is not None]
        wait_s = max(0.0, min(deadlines) - time.monotonic()) if deadlines else None
        ready, _ = ray.wait(refs, num_returns=1, timeout=wait_s)
        if ready:  # and every other one finished by now
            ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
        return ready

    def _finish(self, ray: Any, ref: Any, start_failures: int) -> tuple[Outcome | None, int]:
        running = self._running.pop(ref)
        key = running.task.key
        try:
            status, payload, text = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:  # the harness around the call raised (unpickling fn, args)
            return Outcome(key, "raised", error=exc.cause, traceback=str(exc), attempts=running.attempts), 0
        except ray.exceptions.TaskCancelledError:  # cancelled by close(): nothing to report
            return None, start_failures
        except ray.exceptions.RayError as exc:  # the worker or its node died, or Ray's memory monitor killed it
            if running.attempts <= self.retries:
                if self.on_retry is not None:
                    self.on_retry(key, None)
                self._submit(running.task, running.attempts)
                return None, start_failures
            return Outcome(key, "lost", attempts=running.attempts, reason=_reason(exc)), start_failures
        if status == "start-failed":
            start_failures += 1
            if start_failures >= MAX_START_FAILURES:
                raise WorkerStartError(
                    f"Ray workers fail in the initializer before they run anything ({start_failures} in a row); "
                    f"the last:\n{text.rstrip()}\nfix it and run the same command again")
            self._submit(running.task, running.attempts - 1)  # not an attempt: the case never ran
            return None, start_failures
        if status == "done":
            return Outcome(key, "done", value=payload, attempts=running.attempts), 0
        return Outcome(key, "raised", error=payload, traceback=text, attempts=running.attempts), 0

    def _cancel_overdue(self, ray: Any) -> Iterator[Outcome]:
        now = time.monotonic()
        for ref, running in list(self._running.items()):
            if running.deadline is not None and now >= running.deadline:
                del self._running[ref]
                ray.cancel(ref, force=True)  # kills the worker process: a hung plug-in cannot hold its core
                yield Outcome(running.task.key, "timeout", attempts=running.attempts,
                              timeout_s=running.task.timeout_s)

    def close(self) -> None:
        """Cancel every task still running (killing its worker) and leave a Ray instance this executor
        started or joined."""
        running, self._running = self._running, {}
        if running or self._connected_here:
            ray = _ray()
            for ref in running:
                ray.cancel(ref, force=True)
            if self._connected_here:
                ray.shutdown()
                self._connected_here = False

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

