"""``--executor ray`` on a real local Ray cluster: the process pool's results, resume, crash isolation, timeouts.

The module fixture starts a Ray head on a free port with two CPUs and no
dashboard (``ray start --head``, its session files under a short /tmp folder:
AF_UNIX socket paths are limited to 107 bytes) and stops it at the end.  The
identity campaign is twelve 0.3 s cases (six train speeds, two lateral
offsets), the fault campaign two (one train speed each); the misbehaving detectors
come from a toy distribution (a ``.dist-info`` with ``railcert.detectors``
entry points) on ``sys.path`` and ``PYTHONPATH`` (which the Ray executor
passes to its workers), so driver, process-pool workers and Ray workers load
them as a user's package.
"""

import importlib.util
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from railcert.harness import ray_executor
from railcert.harness.caserun import init_worker as _init_worker
from railcert.harness.campaign import CRASH_INFRASTRUCTURE, read_case_record, run_campaign
from railcert.harness.cli import main
from railcert.harness.executor import ExecutorSettingError
from railcert.harness.ray_executor import check_fits, check_same_identity, worker_identity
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

#: The issue's twelve cases for the process-pool identity: six speeds, the person on the centreline and 1 m off it.
SCENARIO_12 = SCENARIO.replace("campaign: ray_pair", "campaign: ray_twelve").replace(
    "on the centreline 60 m ahead, approached at 5 and 6 m/s", "60 m ahead, approached at 5 to 10 m/s").replace(
    "vary:\n  speed_kmh: [18, 21.6]",
    "vary:\n  speed_kmh: [18, 21.6, 25.2, 28.8, 32.4, 36]\n  lateral_m: [0.0, 1.0]").replace(
    "parameters: {speed_kmh: 18}", "parameters: {speed_kmh: 18, lateral_m: 0.0}").replace(
    "at: {s_m: 60, lateral_m: 0.0}", 'at: {s_m: 60, lateral_m: "${lateral_m}"}')
assert SCENARIO_12.count("lateral_m") == 4 and "5 to 10 m/s" in SCENARIO_12, SCENARIO_12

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


#: The running head's session folder (``ray start --temp-dir``), for :func:`_head_log_tails`.
_HEAD: dict = {}


@pytest.fixture(scope="module")
def cluster():
    """``host:port`` of a local Ray head with two CPUs, stopped (``ray stop``) after the module."""
    ray_cli = str(Path(sys.executable).with_name("ray"))
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's AF_UNIX sockets live under it
    _HEAD["temp"] = temp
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
def scenario_12(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ray12")
    return write_scenario(folder / "ray_twelve.yaml", SCENARIO_12)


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


def _railcert(*argv, env=None):
    return subprocess.run([str(Path(sys.executable).with_name("railcert")), *argv], capture_output=True, text=True,
                          timeout=180, env=env)


def test_address_auto_without_a_running_cluster_is_one_line_exit_2(scenario, tmp_path):
    # first in the module: the cluster fixture has not started yet; Ray's "auto" also joins any running GCS
    from ray._private.services import find_gcs_addresses  # optional: only this test looks for running clusters

    if find_gcs_addresses():
        pytest.skip("a Ray cluster runs on this machine: address='auto' would join it")
    env = {name: value for name, value in os.environ.items() if name != "RAY_ADDRESS"}
    env["RAY_TMPDIR"] = str(tmp_path / "no-ray")  # no ray_current_cluster file there
    out = tmp_path / "auto"
    result = _railcert("run", str(scenario), "--out", str(out), "--engine", "open3d", "--executor", "ray",
                       "--address", "auto", env=env)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if "address=" in line]
    assert lines == ["address='auto': no running Ray cluster found (RAY_ADDRESS is not set, and no "
                     "`ray start` cluster runs on this machine); start one with `ray start --head`, give its head "
                     "as --address HOST:PORT or ray://HOST:PORT, or leave --address out for a Ray instance of the "
                     "run's own"], result.stderr
    assert not (out / "records").exists() and not (out / "results.parquet").exists()


NODES = [{"NodeID": "a", "Alive": True, "NodeManagerAddress": "10.0.0.1",
          "Resources": {"CPU": 4.0, "memory": 2 * 1024 ** 3}},
         {"NodeID": "b", "Alive": True, "NodeManagerAddress": "10.0.0.2",
          "Resources": {"CPU": 1.0, "memory": 8 * 1024 ** 3}},
         {"NodeID": "c", "Alive": False, "NodeManagerAddress": "10.0.0.3",
          "Resources": {"CPU": 64.0, "memory": 64 * 1024 ** 3, "GPU": 8.0}}]


def test_check_fits_names_the_resource_the_request_and_the_largest_alive_node():
    check_fits({"CPU": 4, "memory": 2 * 1024 ** 3, "GPU": 0}, NODES)  # node a holds it all
    with pytest.raises(ExecutorSettingError) as cpu:
        check_fits({"CPU": 8, "memory": 1024 ** 3}, NODES)  # the dead node with 64 CPUs does not count
    assert str(cpu.value) == ("CPU=8: a case asks for 8 CPU and the largest node of the Ray cluster (10.0.0.1) has "
                              "4, so no case could ever start; ask for at most 4 (--ray-cpus-per-case), or add a "
                              "node with at least 8 CPU")
    with pytest.raises(ExecutorSettingError) as memory:
        check_fits({"CPU": 1, "memory": 16 * 1024 ** 3}, NODES)
    assert str(memory.value).startswith("memory=16: a case asks for 16 GiB of memory and the largest node of the "
                                        "Ray cluster (10.0.0.2) has 8, so no case could ever start; ask for at most "
                                        "8 (--ray-memory-gb-per-case)")
    with pytest.raises(ExecutorSettingError) as gpu:
        check_fits({"CPU": 1, "GPU": 1.0}, NODES)
    assert "GPU=1: a case asks for 1 GPU and the largest node of the Ray cluster" in str(gpu.value)
    assert "use --engine open3d" in str(gpu.value)
    with pytest.raises(ExecutorSettingError) as together:
        check_fits({"CPU": 2, "memory": 4 * 1024 ** 3}, NODES)  # CPUs on a, memory on b, never both
    assert str(together.value).startswith("CPU=2, memory=4: no node of the Ray cluster has all a case asks for")
    with pytest.raises(ExecutorSettingError, match="no alive node"):
        check_fits({"CPU": 1}, NODES[2:])


def test_check_same_identity_names_both_values_of_each_field_that_differs():
    driver = {"railcert": "0.4.0", "commit": "abc", "diff_sha256": "d1", "python": "3.13.0",
              "determinism_key": "k"}
    check_same_identity(driver, dict(driver), node="10.0.0.1")
    with pytest.raises(ExecutorSettingError) as raised:
        check_same_identity(driver, {**driver, "railcert": "0.3.9", "python": "3.12.1"}, node="10.0.0.1")
    assert str(raised.value).startswith("the Ray workers on node 10.0.0.1 do not run the driver's railcert: "
                                        "python='3.12.1' there, '3.13.0' on the driver; railcert='0.3.9' "
                                        "there, '0.4.0' on the driver; their results would not be this machine's, "
                                        "so no case was sent; install the same railcert")
    assert "\n" not in str(raised.value)


def test_a_scan_in_slices_on_the_cluster_is_the_single_pass(cluster, scenario, tmp_path):
    # issue 15: a single huge frame split by time slices across Ray tasks (thesis §6.5.2), merged byte for byte
    one, split = tmp_path / "one.parquet", tmp_path / "split.parquet"
    assert main(["scan", str(scenario), "--case", "first", "--sensor", "roof_lidar", "--out", str(one)]) == 0
    assert main(["scan", str(scenario), "--case", "first", "--sensor", "roof_lidar", "--slices", "4", "--executor",
                 "ray", "--address", cluster, "--out", str(split)]) == 0
    assert split.read_bytes() == one.read_bytes() and len(one.read_bytes()) > 10_000


def test_a_driver_that_imported_numpy_before_railcert_is_refused_with_that_cause(monkeypatch):
    # numpy picks its kernels when imported; a script that imports it (or pyarrow, pandas) before railcert runs
    # AVX-512 kernels in the driver on an AVX-512 host, and no pin switches them off: the driver's key can never
    # be its workers', which is the driver's doing, not the nodes'
    monkeypatch.setattr(ray_executor, "numpy_dispatch", lambda: {"pinned": False})
    with pytest.raises(ExecutorSettingError) as raised:
        ray_executor._driver_identity(_init_worker, (1,))
    message = str(raised.value)
    assert message.startswith("numpy_pinned=False: this process imported numpy before railcert, so numpy runs its "
                              "AVX-512 kernels here and the driver's determinism key is not its workers' ")
    assert "import railcert before numpy (and pyarrow, pandas)" in message and "NPY_DISABLE_CPU_FEATURES='" in message
    monkeypatch.undo()
    assert ray_executor._driver_identity(_init_worker, (1,))["determinism_key"]  # pinned here: no refusal


def test_a_real_script_that_imports_numpy_first_is_refused_on_an_avx512_host():
    from railcert.harness.determinism import host_isa

    if not host_isa()["avx512f"]:
        pytest.skip("an AVX2 host: numpy runs its AVX2 kernels whatever the import order")
    script = ("import numpy\nfrom railcert.harness import ray_executor\nfrom railcert.harness.caserun import "
              "init_worker\ntry:\n    ray_executor._driver_identity(init_worker, (1,))\nexcept Exception as exc:\n"
              "    print(exc)\n")
    env = {key: value for key, value in os.environ.items() if key != "NPY_DISABLE_CPU_FEATURES"}
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300)
    assert run.stdout.startswith("numpy_pinned=False: this process imported numpy before railcert"), run.stderr


def _run(scenario, out, **options):
    summary = run_campaign(str(scenario), out_dir=out, engine="open3d", progress=None, write_report=False,
                           **options)
    return summary, pq.read_table(out / "results.parquet").to_pylist()


def test_ray_gives_the_process_pools_results_bit_for_bit_and_resumes(cluster, scenario_12, tmp_path):
    process, process_rows = _run(scenario_12, tmp_path / "process", workers=2)
    on_ray, ray_rows = _run(scenario_12, tmp_path / "ray", executor="ray", address=cluster)
    assert on_ray.total == process.total == 12 and on_ray.ran == 12
    assert ray_rows == process_rows
    assert on_ray.exit_code == process.exit_code and on_ray.verdict == process.verdict
    # the fast trains cannot detect the person before the braking point: failing cases, with their artefacts
    assert (on_ray.passed, on_ray.failed) == (process.passed, process.failed)
    assert on_ray.passed >= 1 and on_ray.failed >= 1 and on_ray.crashed == 0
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
    again, again_rows = _run(scenario_12, tmp_path / "ray", executor="ray", address=cluster)
    assert again.ran == 0 and again.resumed == 12 and again_rows == ray_rows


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


@pytest.mark.parametrize("option, line", [
    (["--ray-cpus-per-case", "3"], "CPU=3: a case asks for 3 CPU and the largest node of the Ray cluster "
                                   "(NODE) has 2, so no case could ever start; ask for at most 2 "
                                   "(--ray-cpus-per-case), or add a node with at least 3 CPU"),
    (["--ray-memory-gb-per-case", "100000"], "memory=100000: a case asks for 100000 GiB of memory and the "
                                             "largest node of the Ray cluster (NODE) has "),
])
def test_a_case_no_node_can_hold_is_one_line_exit_2_before_any_case_runs(cluster, scenario, tmp_path, option, line):
    out = tmp_path / "too-big"
    result = _railcert("run", str(scenario), "--out", str(out), "--engine", "open3d", "--executor", "ray",
                       "--address", cluster, *option)
    assert result.returncode == 2, result.stderr
    errors = [text for text in result.stderr.splitlines() if text.startswith(("CPU=", "memory="))]
    pattern = re.escape(line).replace("NODE", r"[0-9a-f.:]+")  # the head's node address, as Ray reports it
    assert len(errors) == 1 and re.match(pattern, errors[0]), result.stderr
    assert not (out / "records").exists() and not (out / "results.parquet").exists()


def test_per_case_requests_are_refused_without_the_ray_executor(scenario, tmp_path):
    result = _railcert("run", str(scenario), "--out", str(tmp_path / "p"), "--engine", "open3d",
                       "--ray-cpus-per-case", "2")
    assert result.returncode == 2
    assert ("ray_cpus_per_case=2: only for --executor ray (executor='process' does not schedule cases by "
            "resources); drop the option, or add --executor ray") in result.stderr


def test_the_identity_probe_runs_on_the_cluster_and_a_differing_driver_is_refused(cluster, scenario, tmp_path,
                                                                                monkeypatch, capsys):
    import ray  # optional: the probe's result is read back through Ray itself

    executor = ray_executor.RayExecutor(worker_identity, address=cluster, initializer=_init_worker, initargs=(1,))
    try:
        connected = executor._connect()
        node, where = connected.nodes()[0]["NodeID"], connected.nodes()[0]["NodeManagerAddress"]
        strategy = ray.util.scheduling_strategies.NodeAffinitySchedulingStrategy(node, soft=False)
        status, there, _ = connected.get(executor._remote.options(num_cpus=0, scheduling_strategy=strategy)
                                         .remote(worker_identity, _init_worker, (1,), ()))
    finally:
        executor.close()
    here = ray_executor._driver_identity(_init_worker, (1,))
    assert status == "done" and there == here  # a real worker of the cluster runs the driver's railcert
    assert set(here) == {"railcert", "commit", "diff_sha256", "python", "determinism_key"}
    assert "jit=" in here["determinism_key"] and here["python"].count(".") == 2
    # the same probe through a run, against a driver whose identity differs in its version
    monkeypatch.setattr(ray_executor, "_driver_identity", lambda *_: {**here, "railcert": "0.0.0-driver"})
    out = tmp_path / "mismatch"
    code = main(["run", str(scenario), "--out", str(out), "--engine", "open3d", "--executor", "ray", "--address",
                 cluster])
    errors = [text for text in capsys.readouterr().err.splitlines() if text.startswith("the Ray workers")]
    assert code == 2
    assert errors == [f"the Ray workers on node {where} do not run the driver's railcert: "
                      f"railcert={here['railcert']!r} there, '0.0.0-driver' on the driver; their "
                      "results would not be this machine's, so no case was sent; install the same railcert, commit "
                      "and Python on every node (and nodes of the driver's CPU kind: railcert.harness.determinism), "
                      "or run with --executor process"]
    assert not (out / "records").exists() and not (out / "results.parquet").exists()


# Last in the module on purpose: the one test whose plug-in ends Ray worker processes.  Once (of many CI runs) the
# head's raylet died during it (LocalRayletDiedError, cause not found); placed last, such a death cannot take the
# later tests' cluster with it, and the failure message carries the head's own log tails to diagnose it.
def test_a_case_that_kills_its_worker_twice_and_one_that_hangs_are_crashed_the_run_goes_on(cluster, scenario,
                                                                                          plugins, tmp_path):
    summary, rows = _run(scenario, tmp_path / "run", executor="ray", address=cluster, detector="ray-misbehave",
                         case_timeout_s=60.0)
    logs = _head_log_tails()
    assert summary.exit_code == 3 and summary.crashed == 2 and summary.total == 2, logs
    by_speed = {row["speed_kmh"]: row for row in rows}
    died = by_speed[18.0]["error"]
    assert "the worker process running it died (WorkerCrashedError: " in died and "2 times" in died, logs
    assert "timed out after 60 s (case_timeout_s=60)" in by_speed[21.6]["error"], logs
    for row in rows:
        record = read_case_record(tmp_path / "run" / "cases" / f"{row['case_id']}.json")
        assert record["crash"] == CRASH_INFRASTRUCTURE


def _head_log_tails(lines: int = 30) -> str:
    """The last ``lines`` lines of the local head's raylet and GCS logs (for a failure message)."""
    logs = Path(_HEAD["temp"]) / "session_latest" / "logs"
    tails = []
    for name in ("raylet.out", "raylet.err", "gcs_server.out", "gcs_server.err"):
        path = logs / name
        if path.is_file():
            text = path.read_text(errors="replace").splitlines()[-lines:]
            tails.append(f"--- {path} (last {len(text)} lines)\n" + "\n".join(text))
    return "\n".join(tails) or f"no head logs under {logs}"
