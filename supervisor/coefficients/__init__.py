"""Steady-state model-coefficient diagnostics (seed 2): probing, RLS, E, τ, projections, δ.

Public API:

- :class:`~supervisor.coefficients.model.Structure`, :class:`PolynomialModel`,
  :func:`fit_least_squares` (eq. 2).
- :func:`~supervisor.coefficients.probing.probe` with :class:`ProbingConfig` (§2.1.1).
- :class:`~supervisor.coefficients.rls.RecursiveLeastSquares`, :class:`SteadyPointAdapter`
  (§2.3.3).
- :func:`~supervisor.coefficients.diagnosis.error_vector`, :func:`threshold_from_calibrations`,
  :func:`structure_directions`, :func:`projections`, :func:`isolate`, :func:`fault_size`
  (eqs. 7–15).
- :func:`~supervisor.coefficients.monitor.calibrate` and :class:`CoefficientMonitor`: the
  online object the supervisor calls (result dict for ``Diagnosis.extra["coefficients"]``).
- :class:`~supervisor.coefficients.components.Sensitivities`, :func:`component_call`: the
  cross-model call (component deterioration, sensor bias, both).
"""

from supervisor.coefficients.components import CallConfig, Sensitivities, component_call
from supervisor.coefficients.diagnosis import (
    BIAS,
    Assessment,
    assess,
    error_vector,
    fault_size,
    isolate,
    projections,
    structure_directions,
    threshold_from_calibrations,
)
from supervisor.coefficients.model import PolynomialModel, Structure, fit_least_squares
from supervisor.coefficients.monitor import (
    Calibration,
    CoefficientMonitor,
    MonitorConfig,
    calibrate,
    calibration_from_dict,
    load_calibrations,
    save_calibrations,
)
from supervisor.coefficients.probing import ProbingConfig, ProbingResult, probe
from supervisor.coefficients.rls import (
    AdapterConfig,
    RecursiveLeastSquares,
    SteadyDetector,
    SteadyPointAdapter,
)

__all__ = [
    "BIAS",
    "AdapterConfig",
    "Assessment",
    "Calibration",
    "CallConfig",
    "CoefficientMonitor",
    "MonitorConfig",
    "PolynomialModel",
    "ProbingConfig",
    "ProbingResult",
    "RecursiveLeastSquares",
    "Sensitivities",
    "SteadyDetector",
    "SteadyPointAdapter",
    "Structure",
    "assess",
    "calibrate",
    "calibration_from_dict",
    "component_call",
    "error_vector",
    "fault_size",
    "fit_least_squares",
    "isolate",
    "load_calibrations",
    "probe",
    "projections",
    "save_calibrations",
    "structure_directions",
    "threshold_from_calibrations",
]
