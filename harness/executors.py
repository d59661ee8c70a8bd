"""Where the cases of a campaign run: one registry of executors, and the one interface they keep.

An executor runs tasks (:class:`railcert.harness.executor.Task`: a key, the
arguments of one call of the campaign's case function, a timeout and the
resources it needs) and yields one :class:`~railcert.harness.executor.Outcome`
per task as each finishes.  The campaign (:mod:`railcert.harness.campaign`)
is its only caller: it writes what the outcomes carry into the run
directory, so the run directory is written by the driver alone, whatever the
executor.

An executor is built by a factory registered in :data:`EXECUTORS` (entry-point
group ``railcert.executors``; the built-ins ``process`` and ``ray`` are
declared in railcert's ``pyproject.toml``)::

    factory(fn, *, workers, initializer, initargs, on_retry, address) -> CaseExecutor

``fn`` and ``initializer`` are module-level functions (they pickle);
``initializer(*initargs)`` runs once in every worker before its first task
(it pins the portable target: railcert.harness.determinism); ``on_retry(key,
exitcode)`` is called when a task whose worker died runs again (``exitcode``
None where the executor does not know it); ``workers`` None: the executor's
own capacity; ``address`` None: the executor's default place to run (an
executor without such a notion refuses any other value).  The contract of
the outcomes: ``"done"`` with ``fn``'s value, ``"raised"`` with the exception
and traceback of ``fn`` (or of the harness around it), ``"lost"`` after the
worker died on every attempt (one retry at least), ``"timeout"`` once a task
ran past its ``timeout_s`` (its worker stopped).  See docs/ARCHITECTURE.md,
"Recipe: add an executor".
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Iterator, Protocol

from railcert.harness.defaults import DEFAULT_EXECUTOR  # defined once, for the parsers; public here
from railcert.harness.errors import RailcertError
from railcert.harness.executor import Outcome, Task
from railcert.harness.registry import Registry, RegistryError

__all__ = ["CaseExecutor", "EXECUTORS", "DEFAULT_EXECUTOR", "ExecutorError", "open_executor"]


class ExecutorError(RegistryError):
    """An unknown executor name, or an executor entry point that does not load."""


class CaseExecutor(Protocol):
    """What an executor's factory returns: a context manager whose ``map`` yields outcomes as tasks finish."""

    def map(self, tasks: Iterable[Task]) -> Iterator[Outcome]:
        """Run ``tasks``; one outcome per task, in the order they finish."""

    def close(self) -> None:
        """Stop the workers (a running task is abandoned)."""

    def __enter__(self) -> CaseExecutor:
        """The executor itself."""

    def __exit__(self, *exc: object) -> None:
        """:meth:`close`."""


#: Executor factories by name (``railcert run --executor NAME``).
EXECUTORS: Registry[Callable[..., CaseExecutor]] = Registry("executor", "railcert.executors", error=ExecutorError)


def open_executor(name: str, fn: Callable[..., Any], *, workers: int | None, initializer: Callable[..., Any] | None,
                  initargs: tuple, on_retry: Callable[[str, int | None], None] | None,
                  address: str | None) -> CaseExecutor:
    """Build the executor registered as ``name`` around ``fn`` (see the module's contract).

    Raises
    ------
    ExecutorError
        ``name`` is not registered (the message suggests the nearest) or its entry point fails to load.
    RailcertError
        The executor refuses a setting (``address`` where it has none, a cluster it cannot reach).
    """
    factory = EXECUTORS.get(name)
    executor = factory(fn, workers=workers, initializer=initializer, initargs=tuple(initargs), on_retry=on_retry,
                       address=address)
    if not callable(getattr(executor, "map", None)):
        raise RailcertError(f"executor={name!r}: its factory {factory!r} returned {executor!r}, which has no map(); "
                            "an executor factory returns an object with map(tasks), close(), __enter__ and __exit__ "
                            "(railcert.harness.executors.CaseExecutor)")
    return executor
