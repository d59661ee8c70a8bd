"""One scan interval in time slices run as tasks on an executor (issue 15, thesis §6.5.2): ``railcert scan
--slices N`` and :func:`railcert.harness.scan_slices.scan_in_slices` give the single pass byte for byte; bad
input is refused before any slice runs.  (On a Ray cluster: ``tests/test_ray_executor.py``.)"""

import pytest

from railcert import expand, load_scenario
from railcert.harness.cli import main
from railcert.harness.errors import RailcertError
from railcert.harness.executor import Outcome
from railcert.harness.executors import ExecutorError
from railcert.harness.outcomes import EXIT_CRASHED
from railcert.harness.scan import ScanError, build_case_world, scan_case_delivered
from railcert.harness.scan_slices import SliceError, _slice_failed, scan_in_slices
from railcert.harness.testing import RIG, write_scenario

SCENARIO = f"""
railcert: 1
campaign: slices-on-executors
extends: {RIG}
world:
  sensors:
    tof: {{model: tof-sr4000, mount: {{x_m: 1.0, z_m: 1.2, pitch_deg: 10}}, rate_hz: 30}}
  failures: [{{sensor: tof, mode: dead, start_s: 5.0}}]
  objects:
    - {{name: person, kind: person, height_m: 1.7, at: {{s_m: 20, lateral_m: 0.0}}}}
    - {{name: walker, kind: person, height_m: 1.7, at: {{s_m: 14, lateral_m: 2.0}}, motion: {{lateral_mps: -1.0}}}}
"""


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    path = tmp_path_factory.mktemp("slices") / "s.yaml"
    write_scenario(path, SCENARIO)
    spec = load_scenario(path)
    case = expand(spec)[0]
    return path, spec, case, build_case_world(spec, case)


def test_a_lidar_rotation_in_slices_on_the_process_pool_is_the_single_pass(scenario):
    path, spec, case, world = scenario
    single = scan_case_delivered(spec, case, "roof_lidar", time_s=0.25, world=world)
    sliced = scan_in_slices(path, "first", "roof_lidar", 5, time_s=0.25, workers=2)
    assert sliced.frame.points.tobytes() == single.frame.points.tobytes() and len(single.frame.points) > 1000
    assert sliced.frame.block_index.tobytes() == single.frame.block_index.tobytes()
    assert (sliced.frame.n_rays, sliced.frame.n_no_hit, sliced.frame.sequence_range) == (
        single.frame.n_rays, single.frame.n_no_hit, single.frame.sequence_range)
    assert sliced.frame.header.pose_world.tobytes() == single.frame.header.pose_world.tobytes()
    assert sliced.note() == single.note() and sliced.metadata() == single.metadata()


def test_railcert_scan_slices_writes_the_single_pass_file_and_a_depth_sequence_too(scenario, tmp_path, capsys):
    path = scenario[0]
    one, split = tmp_path / "one.parquet", tmp_path / "split.parquet"
    assert main(["scan", str(path), "--case", "first", "--sensor", "roof_lidar", "--out", str(one)]) == 0
    assert main(["scan", str(path), "--case", "first", "--sensor", "roof_lidar", "--slices", "3", "--workers", "2",
                 "--out", str(split)]) == 0
    assert split.read_bytes() == one.read_bytes()
    assert ", in 3 slices on the process executor)" in capsys.readouterr().out
    # a depth camera's sequence of four frames in two slices: the same images, frame by frame
    for name, extra in (("seq", []), ("seq_split", ["--slices", "2", "--workers", "2"])):
        assert main(["scan", str(path), "--case", "first", "--sensor", "tof", "--frames", "4", *extra,
                     "--out", str(tmp_path / f"{name}.npz")]) == 0
    for k in range(4):
        assert (tmp_path / f"seq_split_f{k:04d}.npz").read_bytes() == (tmp_path / f"seq_f{k:04d}.npz").read_bytes()


@pytest.mark.parametrize("options, message", [
    (["--slices", "0"], "--slices=0: must be at least 1"),
    (["--slice", "1/2", "--slices", "2"], "--slice=1/2 with --slices=2: --slice scans one slice here, --slices all "
                                          "of them on an executor; give one of the two"),
    (["--workers", "2"], "--workers=2: only with --slices N (the scan's slices run as tasks there); add --slices N, "
                         "or drop it"),
    (["--slices", "2", "--workers", "0"], "--workers=0: must be at least 1"),
    (["--slices", "2", "--executor", "process", "--address", "auto"], "address='auto': the process pool runs on "
                                                                      "this machine"),
])
def test_bad_slice_options_are_refused_before_any_work(scenario, tmp_path, capsys, options, message):
    out = tmp_path / "x.parquet"
    code = main(["scan", str(scenario[0]), "--case", "first", "--sensor", "roof_lidar", *options, "--out", str(out)])
    assert code == 2 and message in capsys.readouterr().err and not out.exists()


def test_what_a_slice_would_refuse_is_refused_before_any_slice_runs(scenario):
    path = scenario[0]
    with pytest.raises(ScanError, match=r"n_slices=0: must be an int >= 1"):
        scan_in_slices(path, "first", "roof_lidar", 0)
    with pytest.raises(ScanError, match=r"sensor_name='roof_lidr': no such sensor in .*; did you mean 'roof_lidar'\?"):
        scan_in_slices(path, "first", "roof_lidr", 2)
    with pytest.raises(ScanError, match=r"n_frames=2: must be an int >= 1 for a depth camera and 1 for a LiDAR "
                                        r"\(sensor 'roof_lidar' is a velodyne-hdl64e-s2\)"):
        scan_in_slices(path, "first", "roof_lidar", 2, n_frames=2)
    with pytest.raises(RailcertError) as too_many:  # the sensor's own slice_bounds message
        scan_in_slices(path, "first", "roof_lidar", 100_000)
    assert str(too_many.value) == "n_slices must be an int in [1, 694] (the firing sequences), got 100000"
    # the tof is dead from 5 s: a sliced frame then is scanned clean only
    with pytest.raises(ScanError, match=r"sensor 'tof': failures \(tof dead from 5 s\) act on whole frames; .* "
                                        r"\(failures=False, railcert scan --no-failures\)"):
        scan_in_slices(path, "first", "tof", 2, time_s=5.0, n_frames=2)
    with pytest.raises(ExecutorError, match="executor='proces'"):
        scan_in_slices(path, "first", "roof_lidar", 2, executor="proces")


def test_a_slice_that_does_not_finish_is_a_slice_error_naming_it():
    lost = _slice_failed(Outcome("slice 2/4", "lost", exitcode=-9, attempts=2), "1054e3f8e1e5", "roof_lidar")
    assert isinstance(lost, SliceError) and lost.exit_code == EXIT_CRASHED
    assert str(lost) == ("slice 2/4 of sensor 'roof_lidar' (case 1054e3f8e1e5): its worker died (killed by signal "
                         "SIGKILL) 2 times, the last in a fresh worker; nothing is written")
    late = _slice_failed(Outcome("slice 1/4", "timeout", timeout_s=30.0), "1054e3f8e1e5", "roof_lidar")
    assert str(late) == ("slice 1/4 of sensor 'roof_lidar' (case 1054e3f8e1e5): timed out after 30 s "
                         "(timeout_s=30); its worker was killed; give a larger timeout, or more slices")
    crashed = _slice_failed(Outcome("slice 3/4", "raised", error=ZeroDivisionError("x"), traceback="Traceback ...\n"),
                            "1054e3f8e1e5", "roof_lidar")
    assert str(crashed) == "slice 3/4 of sensor 'roof_lidar' (case 1054e3f8e1e5): raised in its worker:\nTraceback ..."
    own = ScanError("the sensor's own error")
    assert _slice_failed(Outcome("slice 4/4", "raised", error=own), "c", "s") is own  # as the single pass raises it
