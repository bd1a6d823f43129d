"""Component faults told from sensor faults: a bounded health fit of the fast residuals.

A change of the engine's health (a compressor fouled or hit by a foreign object, a turbine
eroded) moves several signals at once, both channels agreeing, in the pattern the engine
model predicts for that change; a sensor fault common to both channels moves one signal.
When several signals leave the model with both channels agreeing, :class:`ComponentTest`
holds the common-mode declarations for a short window and tests the departure against the
engine's own explanation: a bounded least-squares fit of the filtered analytical residuals
(both channels' mean) on the sensitivity of the measured signals to the health parameters
at the current operating point (docs/diagnosis.md "Component faults"):

    r = J dh + e,    J_ij = d y_i / d h_j / sigma_a,i   (fixed fuel flow and load)

with dh bounded to plausible changes (losses only; the compressor-turbine flow capacity may
also rise, erosion) and at most two parameters at once: every single parameter and every
pair is fitted, and the sparsest explanation within the noise wins (the misfit plus a
penalty of 2 per parameter). Five measurements (ngg, npt, p3, t3, texh; wf is the input)
cannot separate six parameters; one or two can be fitted, and the fit is accepted only when
at least two signals have departed and the fitted change predicts a departure of two
signals or more: a single signal's jump is what a sensor does.

A step the tuner took up before the residuals departed (in its acquisition) is fitted the
same way from the tuned health's move held against its trend, mapped back to the residuals
through J (:meth:`ComponentTest.absorbed`); a loss the tuner follows over tens of seconds
is called from the tuned health's drift (:meth:`ComponentTest.drift`), fitted on npt too
(over steady seconds it is at its quasi-steady value, and it alone sees the power-turbine
efficiency).

Modules: :mod:`.fit` (J and the bounded fit), :mod:`.departure` (the test of a departure,
:class:`ComponentTest`), :mod:`.tuner` (the step and drift calls from the tuned health).

J is the quasi-steady sensitivity of :func:`virtual_sensor.rtm.sensitivity` (the tuner's H,
seed 1 eq. 19), computed once per test by trimming the engine model at the measured ambient
and load under the virtual sensor's tuned health (8 trims, about 3 ms, only when a test
starts). The fit is the closed form of the bounded least-squares problem for one or two
unknowns (the optimum is inside the box or on one of its edges), the same answer as
``scipy.optimize.lsq_linear`` (tested), in microseconds.
"""

from supervisor.component.departure import ABRUPT_FRAMES, ABRUPT_SHARE, ComponentTest
from supervisor.component.fit import (
    BOUND_MARGIN,
    BOUNDS,
    CHI2_999,
    FIT_SIGNALS,
    MODULE_OF,
    PAIR_MIN,
    HealthFit,
    Jacobian,
    bounded_lsq,
    fit_health,
    module_of,
)
from supervisor.component.tuner import STEP_LOAD_EXTRA_S, STEP_SAMPLE_S, TunerWatch

__all__ = [
    "ABRUPT_FRAMES",
    "ABRUPT_SHARE",
    "BOUNDS",
    "BOUND_MARGIN",
    "CHI2_999",
    "FIT_SIGNALS",
    "MODULE_OF",
    "PAIR_MIN",
    "STEP_LOAD_EXTRA_S",
    "STEP_SAMPLE_S",
    "ComponentTest",
    "HealthFit",
    "Jacobian",
    "TunerWatch",
    "bounded_lsq",
    "fit_health",
    "module_of",
]
