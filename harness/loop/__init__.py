"""The closed loop: detector -> decision -> CANopen -> train control module -> train-dynamics FMU.

* :mod:`.canbus` -- python-can bus configuration (virtual, udp_multicast, socketcan), the loop's
  frame log and deterministic settling;
* :mod:`.control_module` -- the train control module, a ``canopen.LocalNode`` (``control_module.eds``);
* :mod:`.autonomy` -- the autonomy's ``canopen.RemoteNode`` view of it, NMT start-up, heartbeat;
* :mod:`.dynamics` -- the FMU (fmpy), its parameters, model-description checks, the Python oracle;
* :mod:`.fmu_build` -- builds the C source FMU in ``fmu/`` with ``python -m fmpy compile`` into the user's
  cache, and its identity for a run manifest;
* :mod:`.policy` -- decision policies (registry; the reference policy);
* :mod:`.master` -- the fixed-step co-simulation master and its results.
"""

from .autonomy import Autonomy, ReportedState, StartUpReport
from .canbus import BusConfig, CanFrame, CanStatistics, LoopBus
from .control_module import AppliedCommand, ControlLimits, ControlModule, Rejection
from .dynamics import TrainParameters, TrainState
from .errors import CanConfigError, FmuBuildError, FmuError, LoopError, PolicyError
from .fmu_build import build_fmu, fmu_identity
from .fmu_train import FmuTrain, validate_model_description
from .master import LoopResult, LoopSeries, LoopSetup, build_loop, run_loop
from .policy import (Decision, DetectionEvent, PolicyContext, PolicyInput, RangeDetection, ReferencePolicy,
                     load_policy, policy_names, register_policy)
from .reference_train import ReferenceTrain, closed_form_stopping_distance_m, reference_dynamics

__all__ = [
    "Autonomy", "ReportedState", "StartUpReport", "BusConfig", "CanFrame", "CanStatistics", "LoopBus",
    "AppliedCommand", "ControlLimits", "ControlModule", "Rejection", "FmuTrain", "ReferenceTrain",
    "TrainParameters", "TrainState", "closed_form_stopping_distance_m", "reference_dynamics",
    "validate_model_description", "CanConfigError", "FmuBuildError", "FmuError", "LoopError", "PolicyError",
    "build_fmu", "fmu_identity", "LoopResult", "LoopSeries", "LoopSetup", "build_loop", "run_loop", "Decision",
    "DetectionEvent",
    "PolicyContext", "PolicyInput", "RangeDetection", "ReferencePolicy", "load_policy", "policy_names",
    "register_policy",
]
