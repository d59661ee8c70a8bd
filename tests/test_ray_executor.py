"""``--executor ray`` on a real local Ray cluster: the process pool's results, resume, crash isolation, timeouts.

The module fixture starts a Ray head on a free port with two CPUs and no
dashboard (``ray start --head``, its session files under a short /tmp folder:
AF_UNIX socket paths are limited to 107 bytes) and stops it at the end.  The
campaign is two 0.3 s cases (one train speed each); the misbehaving detectors
come from a toy distribution (a ``.dist-info`` with ``railcert.detectors``
entry points) on ``sys.path`` and ``PYTHONPATH`` (which the Ray executor
passes to its workers), so driver, process-pool workers and Ray workers load
them as a user's package.
"""

import importlib.util
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from railcert.harness.campaign import CRASH_INFRASTRUCTURE, read_case_record, run_campaign
from railcert.harness.testing import RIG, write_scenario

# no skip without Ray: .ci/setup installs it (the extra ray), so a missing Ray is a broken setup, reported
assert importlib.util.find_spec("ray") is not None, "--executor ray needs Ray: pip install -c constraints.txt '.[ray]'"

SCENARIO = textwrap.dedent(f"""
    railcert: 1
    campaign: ray_pair
    description: A 1.7 m person on the centreline 60 m ahead, approached at 5 and 6 m/s.
    extends: {RIG}
    requirements:
      REQ-OD-001: A person inside the clearance is detected before the braking point plus 5 m.
    parameters: {{speed_kmh: 18}}
    vary:
      speed_kmh: [18, 21.6]
    seed: 7
    world:
      train: {{speed_kmh: "${{speed_kmh}}"}}
      sensors:
        roof_lidar: {{sector_deg: [-30, 30]}}
      duration_s: 0.3
      objects:
        - {{name: person, kind: person, height_m: 1.7, posture: standing, facing_deg: 180,
           at: {{s_m: 60, lateral_m: 0.0}}}}
    expect:
      - {{requirement: REQ-OD-001, rule: detected_before_braking_point, margin_m: 5}}
""")

PLUGIN = textwrap.dedent('''
    """A detector that ends its process on the case whose train runs at 5 m/s and hangs on the 6 m/s one."""
    import math
    import os
    import time


    def misbehave(inp):
        if math.isclose(inp.speed_mps, 5.0, abs_tol=1e-6):
            os._exit(7)
        time.sleep(3600)
''')


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def cluster():
    """``host:port`` of a local Ray head with two CPUs, stopped (``ray stop``) after the module."""
    ray_cli = str(Path(sys.executable).with_name("ray"))
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's AF_UNIX sockets live under it
    port = _free_port()
    env = {**os.environ, "RAY_TMPDIR": temp}
    subprocess.run([ray_cli, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                    "--num-cpus", "2", "--include-dashboard=false", "--disable-usage-stats", "--temp-dir", temp],
                   check=True, capture_output=True, env=env, timeout=180)
    try:
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([ray_cli, "stop"], capture_output=True, env=env, timeout=180)
        shutil.rmtree(temp, ignore_errors=True)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ray")
    return write_scenario(folder / "ray_pair.yaml", SCENARIO)


@pytest.fixture(scope="module")
def plugins(tmp_path_factory):
    """The toy distribution ``rc_ray_detectors`` on ``sys.path`` for this module."""
    folder = tmp_path_factory.mktemp("site")
    (folder / "rc_ray_detectors.py").write_text(PLUGIN)
    info = folder / "rc_ray_detectors-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: rc-ray-detectors\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[railcert.detectors]\nray-misbehave = rc_ray_detectors:misbehave\n")
    (info / "RECORD").write_text("")
    # the driver looks the detector up on sys.path; Ray workers get the driver's PYTHONPATH
    before = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(folder), *([before] if before else [])])
    sys.path.insert(0, str(folder))
    yield folder
    sys.path.remove(str(folder))
    if before is None:
        del os.environ["PYTHONPATH"]
    else:
        os.environ["PYTHONPATH"] = before


def _run(scenario, out, **options):
    summary = run_campaign(str(scenario), out_dir=out, engine="open3d", progress=None, write_report=False,
                           **options)
    return summary, pq.read_table(out / "results.parquet").to_pylist()


def test_ray_gives_the_process_pools_results_bit_for_bit_and_resumes(cluster, scenario, tmp_path):
    process, process_rows = _run(scenario, tmp_path / "process", workers=2)
    on_ray, ray_rows = _run(scenario, tmp_path / "ray", executor="ray", address=cluster)
    assert on_ray.total == process.total == 2 and on_ray.ran == 2
    assert ray_rows == process_rows
    assert on_ray.exit_code == process.exit_code and on_ray.verdict == process.verdict
    # 6 m/s is too fast to detect the person before the braking point: a failing case, with its artefact
    assert (on_ray.passed, on_ray.failed) == (process.passed, process.failed) == (1, 1)
    artefacts = sorted(path.relative_to(tmp_path / "ray").as_posix()
                       for path in (tmp_path / "ray" / "artefacts").rglob("*") if path.is_file())
    assert artefacts
    for name in ["cases.parquet", "results.parquet", *artefacts]:  # timings, JUnit and manifest hold times
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "process" / name).read_bytes(), name
    for row in ray_rows:
        ray_record, process_record = (read_case_record(tmp_path / run / "cases" / f"{row['case_id']}.json")
                                      for run in ("ray", "process"))
        del ray_record["timings"], process_record["timings"]
        assert ray_record == process_record
    again, again_rows = _run(scenario, tmp_path / "ray", executor="ray", address=cluster)
    assert again.ran == 0 and again.resumed == 2 and again_rows == ray_rows


def test_a_case_that_kills_its_worker_twice_and_one_that_hangs_are_crashed_the_run_goes_on(cluster, scenario,
                                                                                          plugins, tmp_path):
    summary, rows = _run(scenario, tmp_path / "run", executor="ray", address=cluster, detector="ray-misbehave",
                         case_timeout_s=60.0)
    assert summary.exit_code == 3 and summary.crashed == 2 and summary.total == 2
    by_speed = {row["speed_kmh"]: row for row in rows}
    died = by_speed[18.0]["error"]
    assert "the worker process running it died (WorkerCrashedError: " in died and "2 times" in died
    assert "timed out after 60 s (case_timeout_s=60)" in by_speed[21.6]["error"]
    for row in rows:
        record = read_case_record(tmp_path / "run" / "cases" / f"{row['case_id']}.json")
        assert record["crash"] == CRASH_INFRASTRUCTURE


@pytest.mark.parametrize("form", ["{}", "ray://{}"])
def test_an_unreachable_address_is_one_line_exit_2_before_any_case_runs(scenario, tmp_path, form):
    address = form.format(f"127.0.0.1:{_free_port()}")  # nothing listens there
    out = tmp_path / "unreachable"
    result = subprocess.run([str(Path(sys.executable).with_name("railcert")), "run", str(scenario), "--out", str(out),
                             "--engine", "open3d", "--executor", "ray", "--address", address],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if "address=" in line]
    assert len(lines) == 1 and f"address={address!r}: nothing answers at 127.0.0.1:" in lines[0], result.stderr
    assert not (out / "records").exists() and not (out / "results.parquet").exists()
