"""Executors on the one plug-in registry: the built-ins are entry points, and "Recipe: add an executor" works.

The recipe test installs a toy distribution (a real ``.dist-info`` with a
``railcert.executors`` entry point) on ``PYTHONPATH`` and runs a campaign
with ``railcert run --executor toy-inline`` in a subprocess, as a user's
package would be used; no edit of railcert.
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

from railcert.harness.executors import DEFAULT_EXECUTOR, EXECUTORS

#: Two 0.3 s cases (a person on the centreline, one beside the track) that both pass.
SCENARIO = Path(__file__).parent / "golden" / "scenarios" / "velodyne_person.yaml"

TOY_EXECUTOR = '''
    """An executor that runs every task in the driver process, one after the other (a toy: no isolation)."""
    from railcert.harness.executor import Outcome, call_contained


    class InlineExecutor:
        def __init__(self, fn, *, workers, initializer, initargs, on_retry, address):
            self.fn, self.initializer, self.initargs = fn, initializer, initargs

        def map(self, tasks):
            if self.initializer is not None:
                self.initializer(*self.initargs)
            for task in tasks:
                status, payload, text = call_contained(self.fn, task.args)
                if status == "done":
                    yield Outcome(task.key, "done", value=payload)
                else:
                    yield Outcome(task.key, "raised", error=payload, traceback=text)

        def close(self):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.close()
'''

def test_the_builtin_executors_are_entry_points_of_railcert_itself():
    assert DEFAULT_EXECUTOR == "process"
    assert EXECUTORS.origin("process") == "entry point railcert.harness.executor:Executor (railcert)"
    assert EXECUTORS.origin("ray") == "entry point railcert.harness.ray_executor:RayExecutor (railcert)"


def test_an_executor_from_a_separate_distribution_runs_a_campaign(tmp_path):
    """The "add an executor" recipe of docs/ARCHITECTURE.md."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "toy_executor.py").write_text(textwrap.dedent(TOY_EXECUTOR))
    info = site / "toy_executor-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy_executor\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[railcert.executors]\ntoy-inline = toy_executor:InlineExecutor\n")
    (info / "RECORD").write_text("")
    inherited = os.environ.get("PYTHONPATH")
    env = {"PYTHONPATH": os.pathsep.join([str(site), *([inherited] if inherited else [])]), "PATH": "/usr/bin:/bin",
           "HOME": str(tmp_path)}
    run = subprocess.run([sys.executable, "-m", "railcert", "run", str(SCENARIO), "--executor", "toy-inline",
                          "--engine", "open3d", "--out", str(tmp_path / "run")],
                         capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "2 cases: 2 passed, 0 failed, 0 not applicable, 0 crashed; verdict PASS" in run.stdout
    assert len(list((tmp_path / "run" / "cases").glob("*.json"))) == 2
    typo = subprocess.run([sys.executable, "-m", "railcert", "run", str(SCENARIO), "--executor", "toy-inlin",
                           "--engine", "open3d", "--out", str(tmp_path / "typo")],
                          capture_output=True, text=True, env=env, timeout=600)
    assert typo.returncode == 2, typo.stdout + typo.stderr
    assert "executor='toy-inlin' is not registered; did you mean 'toy-inline'?" in typo.stderr
