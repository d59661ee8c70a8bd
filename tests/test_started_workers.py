"""``railcert run`` starts its process pool's workers before it imports the campaign (issue 15): their
interpreters and imports come up while the run is validated.  The cases run on them when their Dr.Jit thread
count fits the run, on a pool of the run's own otherwise, and the result bytes are the same either way."""

from __future__ import annotations

import os

from railcert.harness import campaign
from railcert.harness.cli import build_parser
from railcert.harness.cli.run import CASE_FUNCTION, CASE_WORKER_INIT, _start_case_workers
from railcert.harness.executor import Executor, cores_per_worker
from railcert.harness.testing import FOUR_CASES_SCENARIO, write_scenario


def _started(*options: str):
    return _start_case_workers(build_parser().parse_args(["run", "campaign.yaml", *options]))


def test_as_many_workers_start_as_cases_can_run_at_once():
    cores = os.cpu_count() or 1
    for options, workers in [((), cores), (("--workers", "3"), 3), (("--limit", "1"), 1),
                             (("--workers", "2", "--cases", "a", "b", "c"), 2), (("--limit", "1", "--all"), cores)]:
        pool = _started(*options)
        try:
            assert (pool.workers, pool.initargs, len(pool._pool)) == (workers, (cores_per_worker(workers),), workers)
            assert (pool.fn, pool.initializer) == (CASE_FUNCTION, CASE_WORKER_INIT)
        finally:
            pool.close()
    assert _started("--executor", "ray") is None  # a cluster's workers are the cluster's


def test_cases_run_on_the_started_workers_or_their_own_with_the_same_bytes(tmp_path):
    path = write_scenario(tmp_path / "four.yaml", FOUR_CASES_SCENARIO)

    def run(name: str, started):
        campaign.run_campaign(str(path), out_dir=tmp_path / name, workers=1, engine="open3d", progress=None,
                              write_report=False, started_pool=started)
        return (tmp_path / name / "results.parquet").read_bytes()

    own = run("own", None)
    fits = Executor(CASE_FUNCTION, workers=1, initializer=CASE_WORKER_INIT, initargs=(cores_per_worker(1),)).start()
    processes = [worker.process for worker in fits._pool]
    assert run("started", fits) == own
    # used: the run stopped them when its cases were done (a pool it had not used would still be running)
    assert fits._pool == [] and [process.exitcode for process in processes] == [0]
    other = Executor(CASE_FUNCTION, workers=1, initializer=CASE_WORKER_INIT,
                     initargs=(cores_per_worker(1) + 1,)).start()
    assert run("other-threads", other) == own
    assert other._pool == []  # stopped unused: the run started a pool of its own
