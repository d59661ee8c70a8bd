"""The train-dynamics FMU: build, model description checks, closed-form stopping distances, Python oracle."""

from __future__ import annotations

import math
import shutil
import zipfile
from dataclasses import replace

import numpy as np
import pytest

from railcert.detectors.clearance import brake_model, etcs_passenger_brake_model, stopping_distance_m
from railcert.harness.loop.dynamics import TrainParameters
from railcert.harness.loop.fmu_train import FmuTrain, validate_model_description
from railcert.harness.loop.reference_train import ReferenceTrain, closed_form_stopping_distance_m, reference_dynamics
from railcert.harness.loop.errors import FmuError
from railcert.harness.loop.fmu_build import FMU_SOURCE_DIR, build_fmu, source_hash
from railcert.harness.scenario.model import BrakeSpec
from railcert.harness.scenario.world_schema import FMU_VARIABLE_ROLES

KMH = 1 / 3.6


def no_resistance(p: TrainParameters) -> TrainParameters:
    return replace(p, davis_a_n=0.0, davis_b_n_per_mps=0.0, davis_c_n_per_mps2=0.0)


def run_fmu(fmu, p, *, v0, duration_s, step_s=0.01, **schedules):
    with FmuTrain(fmu, start_values=p.fmu_start_values(initial_velocity_mps=v0)) as train:
        return reference_dynamics(p, step_s=step_s, duration_s=duration_s, train=train, **schedules)


def test_fmu_is_built_from_source_and_cached(tmp_path):
    fmu = build_fmu(build_dir=tmp_path)
    with zipfile.ZipFile(fmu) as archive:
        names = archive.namelist()
    assert "modelDescription.xml" in names and "sources/train_model.c" in names
    assert any(n.startswith("binaries/") and n.endswith(".so") for n in names)
    assert fmu.name == f"TrainDynamics-{source_hash()}.fmu"
    mtime = fmu.stat().st_mtime_ns
    assert build_fmu(build_dir=tmp_path) == fmu and fmu.stat().st_mtime_ns == mtime  # cache hit
    # the hash follows the sources
    copy = tmp_path / "src"
    shutil.copytree(FMU_SOURCE_DIR, copy, ignore=shutil.ignore_patterns("build"))
    (copy / "sources" / "train_model.c").write_text((copy / "sources" / "train_model.c").read_text() + "\n/* x */\n")
    assert source_hash(copy) != source_hash()


def test_builtin_fmu_provides_every_role(built_fmu):
    description, resolved = validate_model_description(built_fmu)
    assert description.fmiVersion == "2.0" and description.coSimulation.modelIdentifier == "TrainDynamics"
    assert set(resolved) == set(FMU_VARIABLE_ROLES)
    assert resolved["brake_command"].causality == "input" and resolved["position"].causality == "output"


def _fmu_with_renamed_variable(source, target, old, new):
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(f'name="{old}"'.encode(), f'name="{new}"'.encode())
            dst.writestr(item, data)
    return target


def test_an_fmu_lacking_a_mapped_variable_is_refused_with_the_exact_message(built_fmu, tmp_path):
    broken = _fmu_with_renamed_variable(built_fmu, tmp_path / "NoVelocity.fmu", "velocity", "speed")
    have = ("acceleration, brake_command, brake_force, brake_level, brake_release_s, davis_a_n, davis_b_n_per_mps, "
            "davis_c_n_per_mps2, emergency_build_up_s, emergency_deceleration_mps2, emergency_delay_s, gradient, "
            "initial_position_m, initial_velocity_mps, internal_step_s, mass_kg, max_traction_force_n, "
            "max_traction_power_w, position, resistance_force, rotating_mass_factor, service_build_up_s, "
            "service_delay_s, speed, time, traction_command, traction_force")
    expected = (f"FMU {broken}: role 'velocity' is mapped to variable 'velocity', which the FMU does not have; "
                f"its variables are: {have}")
    with pytest.raises(FmuError) as info:
        validate_model_description(broken)
    assert str(info.value) == expected
    with pytest.raises(FmuError) as info:
        FmuTrain(broken)
    assert str(info.value) == expected
    # mapped explicitly: the message names the mapped variable; the mapping that fits is accepted
    with pytest.raises(FmuError, match=r"role 'velocity' is mapped to variable 'v_train', which the FMU does not "
                                       r"have; its variables are: acceleration, "):
        validate_model_description(broken, {"velocity": "v_train"})
    _, resolved = validate_model_description(broken, {"velocity": "speed"})
    assert resolved["velocity"].name == "speed"


def test_an_fmu_with_wrong_causality_or_role_is_refused(built_fmu):
    with pytest.raises(FmuError, match=r"role 'position' is mapped to variable 'mass_kg' with causality 'parameter'; "
                                       r"the role needs causality 'output' or 'local'"):
        validate_model_description(built_fmu, {"position": "mass_kg"})
    with pytest.raises(FmuError, match=r"role 'brake_command' is mapped to variable 'velocity' with causality "
                                       r"'output'; the role needs causality 'input'"):
        validate_model_description(built_fmu, {"brake_command": "velocity"})
    with pytest.raises(FmuError, match=r"unknown variable role\(s\) 'speed'; allowed: brake_command, "
                                       r"traction_command, position, velocity, acceleration"):
        validate_model_description(built_fmu, {"speed": "velocity"})


def test_the_fmu_checks_its_inputs_and_logs_why(built_fmu, train):
    with FmuTrain(built_fmu, start_values=train.fmu_start_values()) as fmu:
        with pytest.raises(FmuError, match=r"brake_command = 1\.5: allowed range \[0, 1\]"):
            fmu._call("setReal", lambda: fmu._fmu.setReal([2], [1.5]))
        with pytest.raises(FmuError, match=r"brake_command=1\.5: allowed range \[0, 1\]"):
            fmu.set_inputs(traction_command=0.0, brake_command=1.5)
    with pytest.raises(FmuError, match=r"invalid parameter: mass_kg must be finite and > 0"):
        FmuTrain(built_fmu, start_values={"mass_kg": -1.0})


@pytest.mark.parametrize("speed_kmh, a, t_a, t_ae, t_r", [
    (40.0, 1.2, 0.5, 2.0, 0.0),
    (40.0, 1.2, 0.5, 2.0, 0.3),
    (80.0, 0.9, 0.37, 1.3, 0.0),     # delay and build-up off the 10 ms grid
    (120.0, 1.201, 3.02, 4.0, 0.0),  # the regional DMU's default brake
    (3.0, 1.2, 0.5, 2.0, 0.0),       # stops during the build-up
])
def test_fmu_stopping_distance_matches_the_closed_form(built_fmu, train, speed_kmh, a, t_a, t_ae, t_r):
    p = no_resistance(replace(train, emergency_deceleration_mps2=a, emergency_delay_s=t_a,
                              emergency_build_up_s=t_ae, service_deceleration_mps2=min(0.5, a)))
    v0 = speed_kmh * KMH
    run = run_fmu(built_fmu, p, v0=v0, duration_s=t_r + t_a + t_ae + v0 / a + 2.0,
                  brake_command=lambda t: 1.0 if t >= t_r - 1e-9 else 0.0)
    assert run.velocity_mps[-1] == 0.0
    exact = closed_form_stopping_distance_m(v0, deceleration_mps2=a, delay_s=t_a, build_up_s=t_ae, reaction_time_s=t_r)
    assert run.position_m[-1] == pytest.approx(exact, abs=1e-6)
    if v0 > a * t_ae / 2:  # EN 14531-1 mean value form (stopping.py) = exact + a t_ae^2 / 24
        en14531 = float(stopping_distance_m(v0, brake_model(deceleration_mps2=a, delay_s=t_a, build_up_s=t_ae),
                                            reaction_time_s=t_r))
        assert run.position_m[-1] == pytest.approx(en14531 - a * t_ae ** 2 / 24, abs=1e-6)


def test_fmu_matches_reference_dynamics_on_a_mixed_drive(built_fmu, train):
    """Traction (power-limited), service braking with changing demand, gradient, emergency stop, restart."""
    p = train

    def traction(t):
        return 1.0 if t < 30 else (0.3 if 60 <= t < 70 else (0.8 if t >= 95 else 0.0))

    def brake(t):
        if 30 <= t < 45:
            return min(0.4, 0.02 * (t - 30))  # service brake ramping every step
        if 45 <= t < 60:
            return 0.1
        if 70 <= t < 85:
            return 1.0
        return 0.0

    def gradient(t):
        return 0.012 if t < 50 else -0.008

    kwargs = dict(v0=10.0, duration_s=110.0, traction_command=traction, brake_command=brake, gradient=gradient)
    fmu = run_fmu(built_fmu, p, **kwargs)
    ref = reference_dynamics(p, step_s=0.01, duration_s=110.0, traction_command=traction, brake_command=brake,
                             gradient=gradient, initial_velocity_mps=10.0)
    assert np.max(np.abs(fmu.position_m - ref.position_m)) < 1e-9
    assert np.max(np.abs(fmu.velocity_mps - ref.velocity_mps)) < 1e-9
    assert np.max(np.abs(fmu.acceleration_mps2 - ref.acceleration_mps2)) < 1e-9
    assert np.max(np.abs(fmu.brake_level - ref.brake_level)) < 1e-12
    assert ref.velocity_mps.max() > 15.0 and np.any(ref.velocity_mps[7000:9000] == 0.0)  # the drive did happen
    assert ref.velocity_mps[-1] > 0.0  # restarted after the emergency stop


def test_reference_converges_with_the_internal_step(train):
    """Heun's method: halving the internal step changes a 60 s drive by far less than a millimetre."""
    kwargs = dict(step_s=0.01, duration_s=60.0, traction_command=lambda t: 1.0 if t < 40 else 0.0,
                  brake_command=lambda t: 0.3 if t >= 40 else 0.0)
    coarse = reference_dynamics(train, **kwargs)
    fine = reference_dynamics(replace(train, internal_step_s=1e-4), **kwargs)
    assert abs(coarse.position_m[-1] - fine.position_m[-1]) < 1e-4


def test_reference_physics(train):
    # full traction: terminal speed where power / v = Davis resistance
    # (time constant about 210 s; coarse internal steps keep this quick)
    run = reference_dynamics(replace(train, internal_step_s=0.5), step_s=1.0, duration_s=4000.0, traction_command=1.0)
    v = run.velocity_mps[-1]
    assert train.max_traction_power_w / v == pytest.approx(train.resistance_n(v), rel=1e-6)
    assert 40 * KMH < v < train.max_traction_power_w / train.davis_a_n
    # uphill without brake or traction: the train stops and does not roll back
    run = reference_dynamics(train, step_s=0.01, duration_s=300.0, gradient=0.05, initial_velocity_mps=5.0)
    assert run.velocity_mps[-1] == 0.0 and np.all(np.diff(run.position_m) >= 0)
    # downhill with the service brake applied at standstill: stays
    held = ReferenceTrain(train, brake_command=0.4)
    run = reference_dynamics(train, step_s=0.01, duration_s=20.0, gradient=-0.02, brake_command=0.4, train=held)
    assert run.position_m[-1] == 0.0
    # downhill steeper than the brake holds (m g i > brake force + A): starts rolling forwards
    held = ReferenceTrain(train, brake_command=0.4)
    run = reference_dynamics(train, step_s=0.01, duration_s=20.0, gradient=-0.06, brake_command=0.4, train=held)
    assert run.velocity_mps[-1] > 0.0
    # releasing the brake on the -2 % slope: rolls once the releasing brake no longer holds
    held = ReferenceTrain(train, brake_command=0.4)
    run = reference_dynamics(train, step_s=0.01, duration_s=20.0, gradient=-0.02, brake_command=0.0, train=held)
    moving = run.time_s[np.argmax(run.velocity_mps > 0)]
    level = (train.mass_kg * 9.80665 * 0.02 - train.davis_a_n) / (train.emergency_deceleration_mps2
                                                                    * train.effective_mass_kg)
    expected = train.service_delay_s + train.brake_release_s * (0.4 - level) / 0.4
    assert moving == pytest.approx(expected, abs=0.011)


def test_parameters_from_a_scenario_brake(train):
    explicit = train.with_brake(BrakeSpec(deceleration_mps2=0.9, delay_s=0.4, build_up_s=1.5))
    assert (explicit.emergency_deceleration_mps2, explicit.emergency_delay_s, explicit.emergency_build_up_s) == (
        0.9, 0.4, 1.5)
    etcs = train.with_brake(BrakeSpec(brake_percentage=150.0))
    assert etcs.emergency_delay_s == 0.0 and etcs.emergency_build_up_s == pytest.approx(2 * 5.02)
    # conservative: the smallest deceleration of the bands below the train's 160 km/h (V_lim = 143.9 km/h)
    model = etcs_passenger_brake_model(brake_percentage=150.0, train_length_m=train.length_m)
    assert model.speed_limits_mps[0] * 3.6 == pytest.approx(143.9, abs=0.1)
    lower = (0.0,) + model.speed_limits_mps[:-1]
    expected = min(a for a, lo in zip(model.deceleration_mps2, lower) if lo < 160 * KMH)
    assert etcs.emergency_deceleration_mps2 == expected < 0.0075 * 150 + 0.076
    assert len([lo for lo in lower if lo < 160 * KMH]) == 3  # bands up to 143.9, 150 and 180 km/h
    with pytest.raises(FmuError, match=r"TrainParameters.mass_kg=0.0: must be > 0"):
        replace(train, mass_kg=0.0)
    with pytest.raises(FmuError, match=r"unknown field\(s\) \['mass'\]"):
        TrainParameters.regional_dmu(mass=1.0)


def test_closed_form_branches():
    v, a, t_ae = 1.0, 1.2, 2.0  # stops within the ramp: v = a tau^2 / (2 t_ae)
    tau = math.sqrt(2 * v * t_ae / a)
    assert closed_form_stopping_distance_m(v, deceleration_mps2=a, delay_s=0.0, build_up_s=t_ae) == pytest.approx(
        v * tau - a * tau ** 3 / (6 * t_ae))
    assert closed_form_stopping_distance_m(10.0, deceleration_mps2=1.0, delay_s=0.0, build_up_s=0.0) == 50.0
