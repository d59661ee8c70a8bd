"""A small process pool that survives its workers: one task per worker at a time, liveness watched, timeouts.

``concurrent.futures.ProcessPoolExecutor`` marks every pending task broken
when one worker dies, and has no timeout.  Here each worker runs one task at
a time, so a dead worker names exactly one task; the driver waits on the
workers' result pipes and process sentinels together
(:func:`multiprocessing.connection.wait`), so it sees a death or an overrun
the moment it happens, and it replaces the worker:

* a task whose worker died is run once more in a *fresh* worker (one that has
  run nothing yet: a native crash that a previous task's state provoked does
  not repeat); dying again, it is reported ``"lost"``;
* a task past its ``timeout_s`` has its worker killed and is reported
  ``"timeout"``;
* an exception the task function raises is reported ``"raised"`` with the
  worker's traceback; a returned value ``"done"``.

Workers are spawned (Dr.Jit and Embree threads do not survive ``fork``),
ignore SIGINT (Ctrl-C is the driver's: a ``KeyboardInterrupt`` inside a worker
is then always the task's own), and exit when the driver process dies.

This is the built-in executor ``process`` of :data:`railcert.harness.executors.EXECUTORS`; :class:`Task`,
:class:`Resources` and :class:`Outcome` are the terms every executor speaks (docs/ARCHITECTURE.md, "Recipe:
add an executor").
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Any, Callable, Iterable, Iterator

from railcert.harness.errors import RailcertError
from railcert.harness.registry import DeferredFunction

__all__ = ["Task", "Resources", "Outcome", "Executor", "WorkerStartError", "ExecutorSettingError", "describe_exit",
           "call_contained", "cores_per_worker"]

#: Workers that die before they are ready, in a row, before the pool gives up (a broken initializer).
MAX_START_FAILURES = 3
#: How long a worker asked to stop may take before it is killed.
_STOP_GRACE_S = 5.0


class WorkerStartError(RailcertError):
    """Worker processes die before they can run anything (their initializer or the interpreter fails)."""


class ExecutorSettingError(RailcertError):
    """An executor setting that this executor cannot honour (``--address`` for the process pool)."""


@dataclass(frozen=True)
class Resources:
    """What one task needs, for executors that schedule tasks onto machines (Ray); the process pool's workers
    are its own and it ignores them.

    ``cpus``: cores the task uses (its Dr.Jit threads); ``memory_bytes``: its peak resident memory, None: no
    hint; ``gpus``: GPUs it uses (1 where the engine runs on a GPU).
    """

    cpus: int = 1
    memory_bytes: int | None = None
    gpus: float = 0.0


@dataclass(frozen=True)
class Task:
    """One call of the pool's function: ``key`` names it in the outcome; ``timeout_s`` None: no limit."""

    key: str
    args: tuple
    timeout_s: float | None = None
    resources: Resources = Resources()


@dataclass(frozen=True)
class Outcome:
    """What became of a task.

    ``status``: ``"done"`` (``value`` holds the result), ``"raised"`` (``error``
    and ``traceback`` from the worker), ``"lost"`` (the worker died on every
    attempt; ``exitcode`` of the last, ``reason`` what the executor knows
    beyond an exit code), ``"timeout"`` (killed after ``timeout_s``).
    ``attempts``: how many workers ran it.
    """

    key: str
    status: str
    value: Any = None
    error: BaseException | None = None
    traceback: str | None = None
    exitcode: int | None = None
    attempts: int = 1
    timeout_s: float | None = None
    reason: str | None = None

    def lost_because(self) -> str:
        """Why the worker of a ``"lost"`` task died, in words: ``reason``, else :func:`describe_exit`."""
        return self.reason or describe_exit(self.exitcode)


def describe_exit(exitcode: int | None) -> str:
    """``exit code 3`` or ``killed by signal SIGKILL`` (a negative ``Process.exitcode``)."""
    if exitcode is None:
        return "still running"
    if exitcode < 0:
        try:
            return f"killed by signal {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit code {exitcode}"


# --- the worker side ------------------------------------------------------------

def _exit_with_parent() -> None:
    """End this worker when the driver dies (else a killed run leaves workers simulating for nobody)."""
    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch():
        wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="railcert-parent-watch", daemon=True).start()


def _picklable(exc: BaseException) -> BaseException | None:
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:
        return None
    return exc


def call_contained(fn: Callable[..., Any], args: tuple) -> tuple[str, Any, str | None]:
    """``fn(*args)`` in a worker, as ``("done", value, None)`` or ``("raised", exception, traceback)``.

    Everything the call raises, ``SystemExit`` included, is its outcome, not the worker's end; an exception
    that does not pickle travels as None beside its traceback.
    """
    try:
        return "done", fn(*args), None
    except BaseException as exc:  # everything the task raises, SystemExit included, is the task's outcome
        return "raised", _picklable(exc), traceback.format_exc()


def cores_per_worker(workers: int) -> int:
    """This machine's cores shared out among ``workers`` workers busy at once, at least one each."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def _resolve(target: Callable | str | None) -> Callable | None:
    """``target`` itself, or the function a ``"module:qualname"`` reference names (imported here)."""
    return DeferredFunction(target, where="executor task").resolve() if isinstance(target, str) else target


def _worker_main(conn, fn: Callable | str, initializer: Callable | str | None, initargs: tuple) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent()
    initializer, fn = _resolve(initializer), _resolve(fn)
    if initializer is not None:
        initializer(*initargs)
    conn.send(("ready", None, None, None))
    while True:
        try:
            message = conn.recv()
        except EOFError:  # the driver went away
            return
        if message is None:
            return
        number, args = message
        status, payload, text = call_contained(fn, args)
        reply = (status, number, payload, text)
        try:
            conn.send(reply)
        except Exception:  # the result itself cannot be pickled: say so instead of dying
            conn.send(("raised", number, None, traceback.format_exc()))


# --- the driver side ------------------------------------------------------------

class _Worker:
    def __init__(self, context, fn, initializer, initargs, serial: int, start_timeout_s: float):
        self.conn, child = context.Pipe(duplex=True)
        self.process = context.Process(target=_worker_main, args=(child, fn, initializer, initargs),
                                       name=f"railcert-worker-{serial}", daemon=True)
        self.process.start()
        child.close()
        self.ready = False
        self.ran = 0               #: tasks this worker has started (0: fresh)
        self.task: _Pending | None = None
        #: when it must be ready (starting) or done with its task (busy); None: no limit
        self.deadline: float | None = time.monotonic() + start_timeout_s

    def stop(self, *, kill: bool = False) -> None:
        if self.process.is_alive():
            if kill:
                self.process.kill()
            else:
                try:
                    self.conn.send(None)
                except OSError:
                    pass
                self.process.join(_STOP_GRACE_S)
                if self.process.is_alive():
                    self.process.kill()
        self.process.join()
        self.conn.close()


@dataclass
class _Pending:
    number: int
    task: Task
    attempts: int = 0


class Executor:
    """``Executor(fn, workers=N, initializer=f, initargs=(...))``; ``for outcome in pool.map(tasks): ...``.

    ``fn``, ``initializer`` and every argument must pickle (module-level
    functions); ``fn`` and ``initializer`` may also be ``"module:qualname"``
    references, imported by each worker, so that a pool can be started
    (:meth:`start`) before the caller has imported them itself.
    ``retries`` (default 1): how many more times a task whose
    worker died runs, each time in a fresh worker.  ``start_timeout_s``: a
    worker not ready (interpreter, imports, initializer) after this long is
    killed and counts as one that failed to start.  Leaving the ``map`` loop
    early (an exception, Ctrl-C) kills the workers.  ``workers`` None: one per
    core.  ``address`` is another executor's setting (a cluster to connect to):
    given here, it is refused.
    """

    def __init__(self, fn: Callable[..., Any], *, workers: int | None, initializer: Callable[..., Any] | None = None,
                 initargs: tuple = (), retries: int = 1, context: str = "spawn",
                 on_retry: Callable[[str, int | None], None] | None = None, start_timeout_s: float = 600.0,
                 address: str | None = None):
        if address is not None:
            raise ExecutorSettingError(f"address={address!r}: the process pool runs on this machine and connects "
                                       "to no cluster; leave --address out, or choose --executor ray")
        workers = (os.cpu_count() or 1) if workers is None else workers
        if workers < 1:
            raise ValueError(f"workers={workers}: must be at least 1")
        self.fn, self.workers, self.initializer, self.initargs = fn, workers, initializer, tuple(initargs)
        self.retries, self.on_retry, self.start_timeout_s = retries, on_retry, start_timeout_s
        self._context = multiprocessing.get_context(context)
        self._pool: list[_Worker] = []
        self._serial = 0

    def _start(self) -> None:
        self._serial += 1
        self._pool.append(_Worker(self._context, self.fn, self.initializer, self.initargs, self._serial,
                                  self.start_timeout_s))

    def start(self) -> "Executor":
        """Start every worker now, without waiting for them; :meth:`map` then only replaces those that die.

        For a caller with work of its own before the tasks (``railcert run`` validates, expands and prepares
        the run directory for a second or more): the workers' interpreters and imports proceed meanwhile.
        Call :meth:`close` on every path that does not reach :meth:`map`.
        """
        while len(self._pool) < self.workers:
            self._start()
        return self

    def map(self, tasks: Iterable[Task]) -> Iterator[Outcome]:
        """Run ``tasks``; yields one :class:`Outcome` per task, in the order they finish."""
        queue = deque(_Pending(number, task) for number, task in enumerate(tasks))
        retry: deque[_Pending] = deque()
        start_failures = 0
        try:
            for _ in range(min(self.workers, len(queue)) - len(self._pool)):
                self._start()
            while queue or retry or any(w.task is not None for w in self._pool):
                self._assign(queue, retry)
                ready = set(wait([w.conn for w in self._pool] + [w.process.sentinel for w in self._pool],
                                 self._wait_s()))
                for worker in list(self._pool):
                    if worker.conn in ready or (worker.process.sentinel in ready and worker.conn.poll()):
                        outcome = self._receive(worker)
                        if outcome is not None:
                            yield outcome
                        if worker.ready:
                            start_failures = 0
                    if worker.process.sentinel in ready and worker in self._pool:
                        outcome, start_failures = self._lost(worker, retry, start_failures, queue)
                        if outcome is not None:
                            yield outcome
                for worker in [w for w in self._pool if w.deadline is not None and time.monotonic() >= w.deadline]:
                    pending = worker.task
                    worker.stop(kill=True)
                    self._pool.remove(worker)
                    if pending is None:  # it never became ready
                        start_failures = self._start_failed(start_failures, f"one not ready after "
                                                                            f"{self.start_timeout_s:g} s, killed")
                    if queue or retry:
                        self._start()
                    if pending is not None:
                        yield Outcome(pending.task.key, "timeout", attempts=pending.attempts,
                                      timeout_s=pending.task.timeout_s)
        finally:
            self.close()

    def _assign(self, queue: deque, retry: deque) -> None:
        for worker in self._pool:
            if not worker.ready or worker.task is not None:
                continue
            if retry and worker.ran == 0:
                pending = retry.popleft()
            elif queue:
                pending = queue.popleft()
            else:
                continue
            pending.attempts += 1
            worker.task, worker.ran = pending, worker.ran + 1
            worker.deadline = (time.monotonic() + pending.task.timeout_s
                               if pending.task.timeout_s is not None else None)
            try:
                worker.conn.send((pending.number, pending.task.args))
            except OSError:  # it died a moment ago: its sentinel reports that, and the task counts as tried
                pass
        if retry and not any(w.ran == 0 for w in self._pool):  # a retry waits for a fresh worker: make one
            self._start()

    def _wait_s(self) -> float | None:
        deadlines = [w.deadline for w in self._pool if w.deadline is not None]
        return max(0.0, min(deadlines) - time.monotonic()) if deadlines else None

    def _receive(self, worker: _Worker) -> Outcome | None:
        try:
            status, number, payload, text = worker.conn.recv()
        except (EOFError, OSError):  # died mid-message: the sentinel says so
            return None
        if status == "ready":
            worker.ready, worker.deadline = True, None
            return None
        pending, worker.task, worker.deadline = worker.task, None, None
        if status == "done":
            return Outcome(pending.task.key, "done", value=payload, attempts=pending.attempts)
        return Outcome(pending.task.key, "raised", error=payload, traceback=text, attempts=pending.attempts)

    def _lost(self, worker: _Worker, retry: deque, start_failures: int, queue: deque):
        worker.process.join()
        exitcode = worker.process.exitcode
        pending = worker.task
        worker.conn.close()
        self._pool.remove(worker)
        outcome = None
        if not worker.ready:
            start_failures = self._start_failed(start_failures, describe_exit(exitcode))
        if pending is not None:
            if pending.attempts <= self.retries:
                retry.append(pending)
                if self.on_retry is not None:
                    self.on_retry(pending.task.key, exitcode)
            else:
                outcome = Outcome(pending.task.key, "lost", exitcode=exitcode, attempts=pending.attempts)
        if queue or retry:
            self._start()
        return outcome, start_failures

    @staticmethod
    def _start_failed(start_failures: int, last: str) -> int:
        start_failures += 1
        if start_failures >= MAX_START_FAILURES:
            raise WorkerStartError(
                f"worker processes exit before they are ready ({start_failures} in a row, last: {last}); the "
                "error is printed above (the worker initializer, or an import failing in a fresh interpreter); "
                "fix it and run the same command again")
        return start_failures

    def close(self) -> None:
        """Stop every worker (killing a busy one, whose task is abandoned, and one still starting)."""
        pool, self._pool = self._pool, []
        for worker in pool:
            worker.stop(kill=worker.task is not None or not worker.ready)

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

