"""railcert.harness.executor on its own: a dead worker names one task, overruns are killed, the driver rules.

The task functions live in a module written to ``tmp_path`` and put on
``sys.path`` (spawned workers start with the driver's ``sys.path``).
"""

import signal
import subprocess
import sys
import textwrap
import time

import pytest

from railcert.harness.executor import Executor, Task, WorkerStartError, describe_exit

TASKS = textwrap.dedent('''
    import os
    import time


    def work(kind, log):
        """"ok": return this worker's pid; "die": end the process; "hang": never return; "exit": raise SystemExit."""
        with open(log, "a") as handle:
            handle.write(f"{kind} {os.getpid()}\\n")
        if kind == "die":
            os._exit(5)
        if kind == "hang":
            time.sleep(3600)
        if kind == "exit":
            raise SystemExit(3)
        return os.getpid()


    def broken_start():
        raise RuntimeError("initializer fails on purpose")


    def stuck_start():
        time.sleep(3600)


    def ready_marker(log):
        with open(log, "a") as handle:
            handle.write(f"ready {os.getpid()}\\n")
''')

DRIVER = textwrap.dedent('''
    import sys
    sys.path.insert(0, sys.argv[1])
    from railcert.harness.executor import Executor, Task
    import rc_executor_tasks
    with Executor(rc_executor_tasks.work, workers=1) as pool:
        for outcome in pool.map([Task("hang", ("hang", sys.argv[2]))]):
            pass
''')


@pytest.fixture
def tasks(tmp_path, monkeypatch):
    (tmp_path / "rc_executor_tasks.py").write_text(TASKS)
    monkeypatch.syspath_prepend(str(tmp_path))
    import rc_executor_tasks

    yield rc_executor_tasks
    sys.modules.pop("rc_executor_tasks", None)


def _alive(pid: int) -> bool:
    """A process that exists and is not a zombie (an orphan's zombie lingers where PID 1 does not reap)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _events(log) -> list[tuple[str, int]]:
    return [(kind, int(pid)) for kind, pid in (line.split() for line in log.read_text().splitlines())]


def test_a_dying_worker_costs_only_its_task_after_one_retry_in_a_fresh_worker(tasks, tmp_path):
    log = tmp_path / "log"
    jobs = [Task(name, (kind, str(log))) for name, kind in [("a", "ok"), ("b", "die"), ("c", "ok"), ("d", "ok")]]
    retried = []
    with Executor(tasks.work, workers=2, on_retry=lambda key, code: retried.append((key, code))) as pool:
        outcomes = {outcome.key: outcome for outcome in pool.map(jobs)}
    assert sorted(outcomes) == ["a", "b", "c", "d"]
    assert outcomes["b"].status == "lost" and outcomes["b"].exitcode == 5 and outcomes["b"].attempts == 2
    assert all(outcomes[key].status == "done" for key in "acd")
    deaths = [pid for kind, pid in _events(log) if kind == "die"]
    assert len(deaths) == 2 and deaths[0] != deaths[1]
    # the retry ran in a worker that had run nothing before
    events = _events(log)
    assert deaths[1] not in [pid for _, pid in events[:events.index(("die", deaths[1]))]]
    assert retried == [("b", 5)]


def test_a_task_past_its_timeout_has_its_worker_killed_and_the_next_runs_in_a_new_one(tasks, tmp_path):
    log = tmp_path / "log"
    jobs = [Task("slow", ("hang", str(log)), timeout_s=3.0), Task("next", ("ok", str(log)), timeout_s=300.0)]
    with Executor(tasks.work, workers=1) as pool:
        outcomes = {outcome.key: outcome for outcome in pool.map(jobs)}
    assert outcomes["slow"].status == "timeout" and outcomes["slow"].timeout_s == 3.0
    assert outcomes["next"].status == "done"
    (_, hung), (_, fresh) = _events(log)
    assert outcomes["next"].value == fresh != hung
    assert not _alive(hung)


def test_system_exit_in_a_task_is_its_outcome_not_the_workers_end(tasks, tmp_path):
    log = tmp_path / "log"
    with Executor(tasks.work, workers=1) as pool:
        first, second = pool.map([Task("x", ("exit", str(log))), Task("y", ("ok", str(log)))])
    assert first.status == "raised" and isinstance(first.error, SystemExit) and first.error.code == 3
    assert first.traceback.rstrip().endswith("SystemExit: 3")
    assert second.status == "done" and second.value == _events(log)[0][1]  # the same worker ran on


def test_workers_that_cannot_start_stop_the_pool_with_a_clear_error(tasks, tmp_path):
    with Executor(tasks.work, workers=1, initializer=tasks.broken_start) as pool:
        with pytest.raises(WorkerStartError, match=r"worker processes exit before they are ready \(3 in a row, "
                                                   r"last: exit code 1\)"):
            list(pool.map([Task("a", ("ok", str(tmp_path / "log")))]))


def test_workers_that_never_get_ready_are_killed_and_stop_the_pool(tasks, tmp_path):
    with Executor(tasks.work, workers=1, initializer=tasks.stuck_start, start_timeout_s=2.0) as pool:
        with pytest.raises(WorkerStartError, match=r"\(3 in a row, last: one not ready after 2 s, killed\)"):
            list(pool.map([Task("a", ("ok", str(tmp_path / "log")))]))
    assert not (tmp_path / "log").exists()


def test_workers_end_when_their_driver_is_killed(tasks, tmp_path):
    log = tmp_path / "log"
    driver = subprocess.Popen([sys.executable, "-c", DRIVER, str(tmp_path), str(log)])
    try:
        deadline = time.monotonic() + 120
        while not (log.exists() and log.read_text().strip()) and time.monotonic() < deadline:
            time.sleep(0.05)
        ((_, worker),) = _events(log)
    finally:
        driver.send_signal(signal.SIGKILL)
        driver.wait()
    deadline = time.monotonic() + 60
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(worker)


def test_a_pool_started_ahead_by_reference_runs_the_tasks_in_the_workers_it_started(tasks, tmp_path):
    log = tmp_path / "log"
    pool = Executor("rc_executor_tasks:work", workers=2, initializer="rc_executor_tasks:ready_marker",
                    initargs=(str(log),)).start()
    with pool:
        started = sorted(worker.process.pid for worker in pool._pool)
        assert len(started) == 2  # spawned by start(), before any task
        outcomes = list(pool.map([Task(name, ("ok", str(log))) for name in "abcd"]))
    assert sorted(o.key for o in outcomes) == list("abcd") and all(o.status == "done" for o in outcomes)
    ready = {pid for kind, pid in _events(log) if kind == "ready"}
    # map() started no worker of its own; each task ran after its worker's initializer (one still starting
    # when the tasks were done was killed by close)
    assert {o.value for o in outcomes} <= ready <= set(started)


def test_closing_a_pool_whose_workers_are_still_starting_kills_them(tasks, tmp_path):
    pool = Executor("rc_executor_tasks:work", workers=2, initializer="rc_executor_tasks:stuck_start").start()
    processes = [worker.process for worker in pool._pool]
    pool.close()  # without the kill it would wait out the stop grace for each (they never read the stop)
    assert [process.exitcode for process in processes] == [-signal.SIGKILL] * 2
    pool.close()  # twice: nothing left to stop


def test_a_reference_that_does_not_import_is_a_worker_that_cannot_start(tasks, tmp_path):
    with Executor("rc_executor_tasks:no_such_function", workers=1) as pool:
        with pytest.raises(WorkerStartError, match=r"\(3 in a row, last: exit code 1\)"):
            list(pool.map([Task("a", ("ok", str(tmp_path / "log")))]))


def test_exit_descriptions():
    assert describe_exit(7) == "exit code 7"
    assert describe_exit(-9) == "killed by signal SIGKILL"
