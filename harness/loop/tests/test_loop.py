"""The closed loop: a person 200 m ahead at 40 km/h, stop or collision, against hand calculations.

Scenario (chosen so that both outcomes are clear):

* the train runs at 40 km/h (v = 11.111 m/s) on level track, front at s = 0 m;
  a person stands in the clearance at s = 200 m;
* the sensor (10 Hz, frames at 0.05 + 0.1 n s) sees the person only within
  80 m (e.g. behind a curve); first frame: d(t) = 200 - v t <= 80 m for
  t >= 10.8 s, so t_f = 10.85 s, d = 79.444 m;
* emergency brake a = 1.2 m/s^2, t_a = 0.5 s, t_ae = 2 s; the policy brakes when
  the person is closer than EN 14531-1's stopping distance (t_r = 0.01 s, one
  step) plus 15 m: 11.111 (0.01 + 1.5) + 11.111^2 / 2.4 + 15 = 83.218 m;
* the model's exact stopping distance from the brake command (no running
  resistance): v t_a + (v t_ae - a t_ae^2/6) + (v - a t_ae/2)^2 / (2a)
  = 5.556 + 21.422 + 40.929 = 67.907 m.

Latency 0.1 s: the detection arrives at 10.95 s, the person is
200 - 11.111 * 10.95 = 78.333 m ahead (< 83.218: brake now); the train stops
78.333 - 67.907 = 10.426 m before the person, at 10.95 + 0.5 + 2 + 9.911/1.2
= 21.709 s (end of the 10 ms step: 21.71 s), 10.86 s after the first frame.

Latency 2 s: the detection arrives at 12.85 s, 57.222 m ahead; after the delay
(5.556 m) and the build-up (21.422 m, speed 9.911 m/s) 30.244 m remain:
v^2 = 9.911^2 - 2 * 1.2 * 30.244, impact at 5.064 m/s = 18.23 km/h.
"""

from __future__ import annotations

import math
import time
import zipfile
from dataclasses import replace

import numpy as np
import pytest

from railcert.detectors.clearance import brake_model
from railcert.harness.loop.reference_train import closed_form_stopping_distance_m
from railcert.harness.loop.master import build_loop, run_loop
from railcert.harness.loop.policy import (Decision, PolicyContext, RangeDetection, load_policy, policy_names,
                                 register_policy)
from railcert.harness.loop.errors import LoopError, PolicyError

from railcert.harness.loop.tests.conftest import BRAKE

V = 40 / 3.6
PERSON_S = 200.0
A, T_A, T_AE = BRAKE["deceleration_mps2"], BRAKE["delay_s"], BRAKE["build_up_s"]
MARGIN = 15.0


def sees_within(range_m):
    def sense(time_s, state):
        d = PERSON_S - state.position_m
        return [RangeDetection(d, in_clearance=True, label="person")] if 0.0 <= d <= range_m else []
    return sense


def context():
    return PolicyContext(brake=brake_model(**BRAKE), cruise_speed_mps=V, margin_m=MARGIN, reaction_time_s=0.01)


def run_case(train, limits, *, latency_s, sense=None, obstacle_s_m=PERSON_S, duration_s=40.0, **kwargs):
    setup_kwargs = {k: kwargs.pop(k) for k in ("use_reference_dynamics", "fmu_path", "fmu_variables",
                                               "fmu_start_values") if k in kwargs}
    with build_loop(train, limits, initial_speed_mps=V, **setup_kwargs) as loop:
        return run_loop(train_fmu=loop.train_fmu, control_module=loop.control_module, autonomy=loop.autonomy,
                        policy=load_policy("reference", context()), sense=sense or sees_within(80.0),
                        duration_s=duration_s, detector_latency_s=latency_s, obstacle_s_m=obstacle_s_m,
                        sensor_rate_hz=10.0, sensor_phase_s=0.05, **kwargs)


@pytest.fixture
def level_train(train):
    """The test train without running resistance (the hand calculation's assumption)."""
    return replace(train, davis_a_n=0.0, davis_b_n_per_mps=0.0, davis_c_n_per_mps2=0.0)


def test_hand_calculation_itself():
    stop = closed_form_stopping_distance_m(V, deceleration_mps2=A, delay_s=T_A, build_up_s=T_AE)
    assert stop == pytest.approx(67.907, abs=1e-3)
    assert PERSON_S - V * 10.95 == pytest.approx(78.333, abs=1e-3)
    threshold = V * (0.01 + T_A + T_AE / 2) + V ** 2 / (2 * A) + MARGIN
    assert threshold == pytest.approx(83.218, abs=1e-3)


def test_person_200_m_ahead_stops_with_the_hand_calculated_margin(level_train, limits):
    result = run_case(level_train, limits, latency_s=0.1)
    stop = closed_form_stopping_distance_m(V, deceleration_mps2=A, delay_s=T_A, build_up_s=T_AE)
    expected_margin = (PERSON_S - V * 10.95) - stop  # 10.426 m
    assert result.outcome == "stopped" and result.stopped
    assert result.stop_margin_m == pytest.approx(expected_margin, abs=1e-6)
    assert result.impact_speed_kmh is None
    assert result.first_detection_s == pytest.approx(10.85)
    assert result.standstill_time_s == pytest.approx(21.71)
    assert result.detection_to_standstill_s == pytest.approx(10.86)
    assert result.emergency_brakes == 1 and result.unnecessary_stops == 0
    stops = [d for d in result.decisions if d.decision.emergency_brake]
    assert stops[0].time_s == pytest.approx(10.95)
    # the command went over CANopen: RPDO1 of the module carries the emergency-brake request at 10.95 s
    rpdo = [f for f in result.can_frames if f.cob_id == 0x210 and f.data[3] == 1]
    assert rpdo[0].time_s == pytest.approx(10.95) and rpdo[0].sender == "autonomy"
    assert result.can.abort_codes == {} and result.rejections == ()
    # the series: brake_command 1 from 10.95 s, the FMU's brake level follows after t_a
    s = result.series
    k = int(round(10.95 / 0.01))
    assert s.brake_command[k - 1] == 0.0 and s.brake_command[k] == 1.0 and s.emergency[k]
    assert s.brake_level[int(round(11.45 / 0.01))] == pytest.approx(0.0, abs=1e-12)
    assert s.brake_level[int(round(13.45 / 0.01))] == pytest.approx(1.0)
    assert np.all(np.diff(s.position_m) >= 0)


def test_same_case_with_2_s_latency_collides_at_the_hand_calculated_speed(level_train, limits):
    result = run_case(level_train, limits, latency_s=2.0)
    remaining = PERSON_S - V * 12.85 - V * T_A - (V * T_AE - A * T_AE ** 2 / 6)  # 30.244 m
    v_impact = math.sqrt((V - A * T_AE / 2) ** 2 - 2 * A * remaining)
    assert v_impact * 3.6 == pytest.approx(18.23, abs=0.01)
    assert result.outcome == "collision" and not result.stopped
    assert result.stop_margin_m is None
    assert result.impact_speed_kmh == pytest.approx(v_impact * 3.6, abs=1e-6)
    assert result.emergency_brakes == 1
    assert [d.time_s for d in result.decisions if d.decision.emergency_brake][0] == pytest.approx(12.85)


def test_running_resistance_only_helps(train, limits):
    """With the regional DMU's Davis resistance the train stops a little earlier and hits a little slower."""
    stopped = run_case(train, limits, latency_s=0.1)
    assert 10.426 < stopped.stop_margin_m < 10.426 + 2.0
    hit = run_case(train, limits, latency_s=2.0)
    assert hit.outcome == "collision" and 16.0 < hit.impact_speed_kmh < 18.23


def test_fmu_and_reference_dynamics_give_the_same_verdict(level_train, limits):
    fmu = run_case(level_train, limits, latency_s=0.1)
    ref = run_case(level_train, limits, latency_s=0.1, use_reference_dynamics=True)
    assert ref.stop_margin_m == pytest.approx(fmu.stop_margin_m, abs=1e-9)
    np.testing.assert_allclose(ref.series.position_m, fmu.series.position_m, rtol=0, atol=1e-9)


def test_the_loop_is_deterministic(train, limits):
    first = run_case(train, limits, latency_s=0.1)
    second = run_case(train, limits, latency_s=0.1)
    for name, column in first.series.as_dict().items():
        np.testing.assert_array_equal(column, second.series.as_dict()[name], err_msg=name)
    assert [(f.time_s, f.cob_id, f.data, f.sender) for f in first.can_frames] == \
        [(f.time_s, f.cob_id, f.data, f.sender) for f in second.can_frames]
    assert first.can.frames_by_cob_id == second.can.frames_by_cob_id


def test_a_false_alarm_is_an_unnecessary_stop(train, limits):
    def phantom(time_s, state):
        return [RangeDetection(60.0)] if abs(time_s - 2.05) < 1e-9 else []

    result = run_case(train, limits, latency_s=0.1, sense=phantom, obstacle_s_m=None)
    assert result.outcome == "stopped" and result.stop_margin_m is None
    assert result.emergency_brakes == 1 and result.unnecessary_stops == 1
    assert result.decisions[1].false_alarm


def test_detections_outside_the_clearance_do_not_brake(train, limits):
    def beside(time_s, state):
        d = PERSON_S - state.position_m
        return [RangeDetection(d, in_clearance=False)] if 0 <= d <= 80 else []

    result = run_case(train, limits, latency_s=0.1, sense=beside, duration_s=25.0)
    assert result.outcome == "collision"  # the case's obstacle position is crossed: the verdict says so
    assert result.emergency_brakes == 0 and result.first_detection_s is None
    assert not result.series.horn.any()


def test_the_policy_sees_the_trains_speed_from_the_first_step(train, limits):
    """The first TPDO1 goes out at t0, before the module's first step: it reports the moving train, not 0 m/s."""
    seen = []

    def cruise(inp):
        seen.append(inp.speed_mps)
        return Decision(V, False, False, "cruise")

    with build_loop(train, limits, initial_speed_mps=V) as loop:
        run_loop(train_fmu=loop.train_fmu, control_module=loop.control_module, autonomy=loop.autonomy,
                 policy=cruise, sense=lambda time_s, state: [], duration_s=0.05, detector_latency_s=0.0)
        assert loop.autonomy.reported.tpdo1_time_s == pytest.approx(0.04)
    assert len(seen) == 5
    assert seen == pytest.approx([V] * 5, abs=0.5 / 360)  # TPDO1 carries 0.01 km/h steps
    with pytest.raises(LoopError, match=r"^velocity_mps=nan: must be finite and >= 0$"):
        loop.control_module.measure(velocity_mps=float("nan"))


def test_lost_heartbeat_in_the_loop_brakes_to_a_stop(train, limits):
    holder = {}

    def sense(time_s, state):
        if time_s >= 3.0 and "stopped" not in holder:
            holder["autonomy"].stop_heartbeat()
            holder["stopped"] = time_s
        return []

    with build_loop(train, limits, initial_speed_mps=V) as loop:
        holder["autonomy"] = loop.autonomy
        result = run_loop(train_fmu=loop.train_fmu, control_module=loop.control_module, autonomy=loop.autonomy,
                          policy=load_policy("reference", context()), sense=sense, duration_s=30.0,
                          detector_latency_s=0.0)
    assert result.watchdog_trips == 1 and result.emergency_brakes == 1 and result.unnecessary_stops == 0
    assert result.outcome == "stopped"
    first = np.argmax(result.series.emergency)
    assert result.series.time_s[first] == pytest.approx(3.16)  # last heartbeat 2.9 s + 0.25 s consumer time
    assert result.can.emcy_codes == {0x8130: 1}


def test_a_users_fmu_with_a_variable_mapping_runs_the_loop(built_fmu, level_train, limits, tmp_path):
    renamed = tmp_path / "UserTrain.fmu"
    with zipfile.ZipFile(built_fmu) as src, zipfile.ZipFile(renamed, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'name="velocity"', b'name="v_train"').replace(b'name="position"', b'name="s"')
            dst.writestr(item, data)
    result = run_case(level_train, limits, latency_s=0.1, fmu_path=renamed,
                      fmu_variables={"velocity": "v_train", "position": "s"},
                      fmu_start_values=level_train.fmu_start_values(initial_velocity_mps=V))
    assert result.stop_margin_m == pytest.approx(10.426, abs=1e-3)


def test_policy_registry():
    assert "reference" in policy_names()
    with pytest.raises(PolicyError, match=r"policy='nope' is not registered.* Available: .*reference"):
        load_policy("nope", context())

    @register_policy("test-always-stop")
    def always_stop(inp):
        return Decision(0.0, True, False, "test")

    assert load_policy("test-always-stop", context()) is always_stop
    with pytest.raises(PolicyError, match=r"policy='test-always-stop' is already registered"):
        register_policy("test-always-stop", lambda inp: None)


def test_step_time_of_a_30_s_loop(train, limits, capsys):
    """30 s of simulated time at 10 ms steps (3000 steps, FMU + CANopen on the virtual bus)."""
    with build_loop(train, limits, initial_speed_mps=V) as loop:
        start = time.perf_counter()
        result = run_loop(train_fmu=loop.train_fmu, control_module=loop.control_module, autonomy=loop.autonomy,
                          policy=load_policy("reference", context()), sense=lambda t, s: [], duration_s=30.0,
                          detector_latency_s=0.1, stop_at_standstill=False)
        wall = time.perf_counter() - start
    assert result.end_time_s == pytest.approx(30.0) and len(result.series.time_s) == 3001
    assert result.outcome == "running"
    with capsys.disabled():
        print(f"\n30 s loop at 10 ms: {wall:.2f} s wall, {wall / 3000 * 1e3:.3f} ms per step, "
              f"{result.can.frames} CAN frames, bus load {result.can.bus_load:.1%}")
    assert wall < 60.0
