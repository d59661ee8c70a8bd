"""The train as an FMU: the built-in one (``harness/loop/fmu/``) or a user's, driven with fmpy.

The model and its parameters: :mod:`railcert.harness.loop.dynamics`.
"""

from __future__ import annotations

import math
import shutil
import threading
from ctypes import byref
from pathlib import Path
from typing import Any, Callable, Mapping

from .dynamics import FMU_ROLES, REQUIRED_ROLES, TrainState, check_commands
from .errors import FmuError
from .fmu_build import build_fmu

__all__ = ["builtin_fmu", "validate_model_description", "FmuTrain"]


# --- the FMU ------------------------------------------------------------------------------------

def builtin_fmu(*, cache_dir: Path | str | None = None, build_dir: Path | str | None = None) -> Path:
    """Path of the compiled built-in FMU (built from ``harness/loop/fmu/`` on first use into the user's cache).

    ``cache_dir`` and ``build_dir``: as for :func:`railcert.harness.loop.fmu_build.build_fmu`.
    """
    return build_fmu(cache_dir=cache_dir, build_dir=build_dir)


def validate_model_description(fmu_path: Path | str, variables: Mapping[str, str] | None = None) -> Any:
    """Check that an FMU can be the train of the loop.

    Parameters
    ----------
    fmu_path : path
        The ``.fmu`` file.
    variables : mapping of str to str or None
        Role (:data:`FMU_ROLES`) to variable name; a role not mentioned maps
        to the variable of the same name.

    Returns
    -------
    (fmpy.model_description.ModelDescription, dict)
        The description and the resolved mapping role -> ScalarVariable (the
        optional ``acceleration`` only when the FMU has it).

    Raises
    ------
    FmuError
        Not FMI 2.0, no co-simulation interface, an unknown role, a mapped
        variable the FMU lacks (the message names the FMU file, the role and
        the variables the FMU has), or a variable of the wrong type or
        causality.
    """
    from fmpy import read_model_description  # heavy optional dependency of the closed loop only

    path = Path(fmu_path)
    if not path.is_file():
        raise FmuError(f"FMU {path}: no such file")
    try:
        description = read_model_description(str(path), validate=True)
    except Exception as exc:  # fmpy raises its own ValidationError, zip errors, XML errors
        raise FmuError(f"FMU {path}: cannot read modelDescription.xml: {exc}") from exc
    if description.fmiVersion != "2.0":
        raise FmuError(f"FMU {path}: fmiVersion {description.fmiVersion!r}; the loop needs an FMI 2.0 "
                       f"co-simulation FMU")
    if description.coSimulation is None:
        raise FmuError(f"FMU {path}: has no CoSimulation interface; the loop needs an FMI 2.0 co-simulation FMU")
    mapping = dict(variables or {})
    unknown = sorted(set(mapping) - set(FMU_ROLES))
    if unknown:
        raise FmuError(f"FMU {path}: unknown variable role(s) {', '.join(map(repr, unknown))}; allowed: "
                       f"{', '.join(FMU_ROLES)}")
    by_name = {v.name: v for v in description.modelVariables}
    have = ", ".join(sorted(by_name))
    resolved = {}
    for role, causality in FMU_ROLES.items():
        name = mapping.get(role, role)
        variable = by_name.get(name)
        if variable is None:
            if role not in REQUIRED_ROLES and role not in mapping:
                continue
            raise FmuError(f"FMU {path}: role {role!r} is mapped to variable {name!r}, which the FMU does not "
                           f"have; its variables are: {have}")
        if variable.type != "Real":
            raise FmuError(f"FMU {path}: role {role!r} is mapped to variable {name!r} of type {variable.type}; "
                           f"the role needs a Real")
        allowed = ("input",) if causality == "input" else ("output", "local")
        if variable.causality not in allowed:
            raise FmuError(f"FMU {path}: role {role!r} is mapped to variable {name!r} with causality "
                           f"{variable.causality!r}; the role needs causality {' or '.join(map(repr, allowed))}")
        resolved[role] = variable
    return description, resolved


class FmuTrain:
    """A vehicle FMU stepped by the co-simulation master (fmpy, FMI 2.0 co-simulation).

    Parameters
    ----------
    fmu_path : path
        The ``.fmu`` (e.g. :func:`builtin_fmu`).
    variables : mapping of str to str or None, keyword-only
        Role -> variable name (:func:`validate_model_description`).
    start_values : mapping of str to float or None, keyword-only
        Parameter values by variable name, set in initialization mode (e.g.
        :meth:`TrainParameters.fmu_start_values`).
    start_time_s : float, keyword-only
    gradient_variable : str or None, keyword-only
        Name of a Real input that takes the track gradient; default
        ``"gradient"`` when the FMU has it, else the gradient is not fed.
    instance_name : str, keyword-only

    Notes
    -----
    Inputs are held constant over each step (zero-order hold); the master
    sets them before :meth:`step`.  A status worse than warning from the FMU
    raises :class:`FmuError` with the FMU's own log messages.
    """

    def __init__(self, fmu_path: Path | str, *, variables: Mapping[str, str] | None = None,
                 start_values: Mapping[str, float] | None = None, start_time_s: float = 0.0,
                 gradient_variable: str | None = None, instance_name: str = "train"):
        from fmpy import calloc, extract, free  # heavy optional dependency of the closed loop only
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,  # heavy: fmpy
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

        self.path = Path(fmu_path)
        self.description, self.variables = validate_model_description(self.path, variables)
        by_name = {v.name: v for v in self.description.modelVariables}
        name = gradient_variable if gradient_variable is not None else "gradient"
        grad = by_name.get(name)
        if gradient_variable is not None and (grad is None or grad.causality != "input" or grad.type != "Real"):
            raise FmuError(f"FMU {self.path}: gradient_variable {gradient_variable!r} is not a Real input; its "
                           f"variables are: {', '.join(sorted(by_name))}")
        self._gradient_vr = grad.valueReference if grad is not None and grad.causality == "input" else None
        self._brake_level_vr = by_name["brake_level"].valueReference if "brake_level" in by_name else None
        values = dict(start_values or {})
        for key in values:
            if key not in by_name:
                raise FmuError(f"FMU {self.path}: start value for {key!r}, which the FMU does not have; its "
                               f"variables are: {', '.join(sorted(by_name))}")
        self._messages: list[str] = []
        self._lock = threading.Lock()

        def logger(_env, _instance, status, category, message):
            text = message.decode("utf-8", "replace") if message else ""
            with self._lock:
                self._messages.append(f"[{['OK', 'WARNING', 'DISCARD', 'ERROR', 'FATAL', 'PENDING'][status]}] "
                                      f"{text}")

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy  # heavy optional dependency; absent in old fmpy releases
            addLoggerProxy(byref(callbacks))
        except Exception:  # without the proxy fmpy passes the unformatted message; still readable
            pass
        self._callbacks = callbacks  # keep the ctypes objects alive as long as the FMU
        self._logger = logger
        self._closed = True  # until the FMU is loaded: close() has nothing to free
        self._instantiated = False
        self._unzip_dir = extract(str(self.path))
        try:
            self._fmu = FMU2Slave(guid=self.description.guid, unzipDirectory=self._unzip_dir,
                                  modelIdentifier=self.description.coSimulation.modelIdentifier,
                                  instanceName=instance_name)
        except Exception as exc:
            shutil.rmtree(self._unzip_dir, ignore_errors=True)
            raise FmuError(f"FMU {self.path}: cannot load its binary for this platform: {exc}") from exc
        self._closed = False
        self._in_vrs = [self.variables["traction_command"].valueReference,
                        self.variables["brake_command"].valueReference]
        self._out_vrs = [self.variables["position"].valueReference, self.variables["velocity"].valueReference]
        if "acceleration" in self.variables:
            self._out_vrs.append(self.variables["acceleration"].valueReference)
        if self._brake_level_vr is not None:
            self._out_vrs.append(self._brake_level_vr)
        self.time_s = float(start_time_s)
        self._traction = 0.0
        self._brake = 0.0
        self._gradient = 0.0
        try:
            self._call("instantiate", lambda: self._fmu.instantiate(callbacks=self._callbacks))
            self._instantiated = True
            self._call("setupExperiment", lambda: self._fmu.setupExperiment(startTime=self.time_s))
            self._call("enterInitializationMode", self._fmu.enterInitializationMode)
            if values:
                self._call("setReal (start values)", lambda: self._fmu.setReal(
                    [by_name[k].valueReference for k in values], [float(v) for v in values.values()]))
            self._call("exitInitializationMode", self._fmu.exitInitializationMode)
            self._state = self._read_state(None)
        except Exception:
            self._free()
            raise

    def _call(self, what: str, function: Callable):
        try:
            return function()
        except Exception as exc:
            with self._lock:
                log = "; ".join(self._messages[-5:])
            raise FmuError(f"FMU {self.path}: {what} failed: {exc}" + (f" (FMU log: {log})" if log else "")) from exc

    def _read_state(self, previous: TrainState | None, dt: float | None = None) -> TrainState:
        values = self._call("getReal", lambda: self._fmu.getReal(self._out_vrs))
        position, velocity = float(values[0]), float(values[1])
        k = 2
        if "acceleration" in self.variables:
            acceleration = float(values[k])
            k += 1
        elif previous is not None and dt:
            acceleration = (velocity - previous.velocity_mps) / dt
        else:
            acceleration = 0.0
        level = float(values[k]) if self._brake_level_vr is not None else None
        return TrainState(self.time_s, position, velocity, acceleration, level)

    @property
    def state(self) -> TrainState:
        """The state at :attr:`time_s`."""
        return self._state

    def set_inputs(self, *, traction_command: float, brake_command: float, gradient: float = 0.0) -> None:
        """Inputs for the next step (each in [0, 1]; gradient rise over run)."""
        check_commands(traction_command=traction_command, brake_command=brake_command)
        self._traction, self._brake, self._gradient = float(traction_command), float(brake_command), float(gradient)

    def step(self, dt: float) -> TrainState:
        """Advance by ``dt`` seconds with the current inputs; returns the new state."""
        if self._closed:
            raise FmuError(f"FMU {self.path}: step after close()")
        if not (math.isfinite(dt) and dt > 0):
            raise FmuError(f"dt={dt!r}: must be a finite step > 0 in seconds")
        vrs, vals = list(self._in_vrs), [self._traction, self._brake]
        if self._gradient_vr is not None:
            vrs.append(self._gradient_vr)
            vals.append(self._gradient)
        self._call("setReal (inputs)", lambda: self._fmu.setReal(vrs, vals))
        t = self.time_s
        self._call(f"doStep(t={t!r}, dt={dt!r})",
                   lambda: self._fmu.doStep(currentCommunicationPoint=t, communicationStepSize=dt))
        self.time_s = t + dt
        self._state = self._read_state(self._state, dt)
        return self._state

    def close(self) -> None:
        """Terminate and free the FMU and delete its unpacked files (idempotent)."""
        if self._closed:
            return
        try:
            if self._instantiated:
                self._fmu.terminate()
        finally:
            self._free()

    def _free(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._instantiated:
                self._fmu.freeInstance()
            else:
                self._fmu.freeLibrary()
        except Exception:  # a failed instance may refuse to be freed; the files go anyway
            pass
        finally:
            shutil.rmtree(self._unzip_dir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):  # pragma: no cover - safety net
        try:
            self.close()
        except Exception:
            pass
