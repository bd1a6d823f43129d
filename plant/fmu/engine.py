"""The FMU as the plant's engine: :class:`FmuPlant`, an FMU checked against its map
(:func:`plant.fmu.checked.open_fmu_plant` makes it), and :class:`FmuEngine`, the engine core
over an instance of it (run with fmpy): one ``fmi2DoStep`` of the frame period per frame, and
the release of the extracted FMU and its library while Python still runs."""

from __future__ import annotations

import contextlib
import ctypes
import shutil
import time
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.errors import UserError
from plant.engine import Ambient, EngineParams, Health, OperatingPoint
from plant.engine.model import TrimError
from plant.fmu.map import Conversion

INSTALL_HINT = "the FMU plant needs fmpy: pip install 'duallane[fmi]'"


def _fmpy() -> Any:
    try:
        import fmpy
    except ModuleNotFoundError:
        raise UserError(INSTALL_HINT) from None
    return fmpy


@dataclass(frozen=True, slots=True)
class FmuPlant:
    """An FMU checked against its map (:func:`open_fmu_plant`): what a plant node needs to
    build its :class:`FmuEngine`. Picklable paths and plain data only."""

    fmu_path: str
    map_path: str
    guid: str
    model_identifier: str
    rated_power_w: float
    wf_full_load_kgps: float
    inputs: tuple[Conversion, ...]
    outputs: tuple[Conversion, ...]
    health: tuple[Conversion, ...]

    @property
    def health_params(self) -> frozenset[str]:
        return frozenset(c.quantity for c in self.health)

    def engine_params(self) -> EngineParams:
        """The rating the plant's fuel and load fractions refer to."""
        return EngineParams(rated_power_w=self.rated_power_w,
                            wf_full_load_kgps=self.wf_full_load_kgps)

    def engine(self) -> FmuEngine:
        return FmuEngine(self)

    def check_scenario(self, scenario: Any) -> None:
        """Refuse (ConfigError) a scenario whose health or component faults act on a health
        multiplier the map gives the FMU no variable for."""
        from plant.node import check_health_params

        check_health_params(scenario, self.health_params)


FMI2_FATAL = 4  # fmi2Fatal: no FMI call of the instance is allowed after it (FMI 2.0, 2.1.3)


def _reset_pythonfmu(library: str) -> None:
    """Drop the interpreter handle a pythonfmu FMU's library keeps in a static, if it is one.

    pythonfmu 0.7's library keeps ``std::shared_ptr<PyState> pyState`` and resets it in an
    ``__attribute__((destructor))`` (``finalizePythonInterpreter``). Its C++ objects make the
    library unique-symbol, hence never unloaded by ``dlclose``, so both run in ``exit()``: the
    static's destructor first (it frees the state), then the ``.fini`` destructor, which
    releases the freed block again -- an atomic decrement inside a freed heap chunk, which
    glibc later reports as ``corrupted double-linked list`` once enough library copies (one
    per extracted FMU) are loaded. Resetting it here, before exit, leaves both empty."""
    from fmpy import freeLibrary

    try:
        lib = ctypes.CDLL(library)  # the copy already loaded (same path): no new load
    except OSError:
        return
    try:
        reset = getattr(lib, "finalizePythonInterpreter", None)  # pythonfmu's FMUs only
        if reset is not None:
            reset.argtypes, reset.restype = [], None
            reset()
    finally:
        freeLibrary(lib._handle)


class _Unpacked:
    """An extracted FMU, the instance living in it (at most one) and its release."""

    def __init__(self, folder: str, library: str) -> None:
        self.dir = folder
        self.library = str(Path(folder) / library)
        self.slave: Any = None
        self.loaded = False  # its library has been loaded (instantiated at least once)
        self.fatal = False  # the instance returned fmi2Fatal

    def free_instance(self) -> None:
        slave, self.slave = self.slave, None
        if slave is None:
            return
        if self.fatal:
            # No call after fmi2Fatal; pythonfmu has already dropped the instance's Python
            # objects then, and its fmi2FreeInstance would drop them a second time.
            self.fatal = False
            return
        try:
            slave.terminate()
        finally:
            slave.freeInstance()

    def release(self) -> None:
        """Instance freed, library state reset, folder removed: while Python still runs, so
        nothing is left for the library's exit-time destructors (see _reset_pythonfmu)."""
        try:
            with contextlib.suppress(Exception):  # an FMU refusing terminate must not stop exit
                self.free_instance()
            if self.loaded:
                _reset_pythonfmu(self.library)
        finally:
            shutil.rmtree(self.dir, ignore_errors=True)


class FmuEngine:
    """:class:`plant.engine.EngineCore` over an FMU instance (fmpy).

    Stateful, unlike :class:`plant.engine.EngineModel`: the FMU holds the engine's state, so
    ``x`` is only the FMU's time. :meth:`trim` (re)initialises a fresh instance at a load,
    ambient and health; :meth:`step` is one ``fmi2DoStep`` of ``dt_s``. ``step_ns`` counts
    the time spent in the FMU calls of the steps (set inputs, do step, get outputs). The
    instance and the extracted FMU are released when the engine goes, or at exit."""

    def __init__(self, spec: FmuPlant) -> None:
        fmpy = _fmpy()

        self.spec = spec
        self.health_params = spec.health_params
        library = (f"binaries/{fmpy.platform}/{spec.model_identifier}"
                   f"{fmpy.sharedLibraryExtension}")
        self._unpacked = _Unpacked(fmpy.extract(spec.fmu_path), library)
        self._dir = self._unpacked.dir
        # Freed when the engine goes, else at exit while Python still runs (before the folder
        # is removed): see _Unpacked.release.
        self._finalizer = weakref.finalize(self, self._unpacked.release)
        self._t = 0.0
        self._n = 0
        inputs = {c.quantity: c for c in spec.inputs}
        self._fuel, self._load = inputs["fuel_flow"], inputs["load"]
        self._t0, self._p0 = inputs["t0"], inputs["p0"]
        self._keys = tuple(c.quantity for c in spec.outputs)
        self._out_conv = tuple((c.scale, c.offset) for c in spec.outputs)
        vr_t = ctypes.c_uint * len(spec.outputs)
        self._out_vr = vr_t(*(c.value_reference for c in spec.outputs))
        self._out_val = (ctypes.c_double * len(spec.outputs))()
        self._in_vr = (ctypes.c_uint * 2)(self._fuel.value_reference, self._load.value_reference)
        self._in_val = (ctypes.c_double * 2)()
        self._ambient: Ambient | None = None
        self._health: Health | None = None
        self.step_ns = 0
        self.steps = 0

    # -------------------------------------------------------------------------- lifecycle
    @property
    def _slave(self) -> Any:
        return self._unpacked.slave

    def _instance(self) -> Any:
        from fmpy.fmi2 import FMU2Slave

        self.close()
        self._n += 1
        slave = FMU2Slave(guid=self.spec.guid, unzipDirectory=self._dir,
                          modelIdentifier=self.spec.model_identifier,
                          instanceName=f"plant{self._n}")
        self._unpacked.loaded = True
        slave.instantiate()
        self._unpacked.slave = slave
        return slave

    def close(self) -> None:
        """Terminate and free the FMU instance (a later :meth:`trim` makes a new one)."""
        self._unpacked.free_instance()

    def release(self) -> None:
        """Free the instance and remove the extracted FMU; the engine is unusable after.
        Runs by itself when the engine is garbage-collected, or at exit."""
        self._finalizer()

    def _set(self, conv: Conversion, value: float) -> None:
        self._slave.setReal([conv.value_reference], [conv.to_fmu(value)])

    def _set_conditions(self, ambient: Ambient, health: Health) -> None:
        """Ambient and health into the FMU, when they changed (the plant keeps both objects
        while they do not)."""
        if ambient is not self._ambient:
            self._set(self._t0, ambient.t0_k)
            self._set(self._p0, ambient.p0_pa)
            self._ambient = ambient
        if health is not self._health:
            values = health.as_dict()
            for conv in self.spec.health:
                self._set(conv, values[conv.quantity])
            self._health = health

    def _outputs(self) -> dict[str, float]:
        s = self._slave
        s.fmi2GetReal(s.component, self._out_vr, len(self._keys), self._out_val)
        return {k: v * sc + off for k, v, (sc, off) in
                zip(self._keys, self._out_val, self._out_conv, strict=True)}

    # ------------------------------------------------------------------------- EngineCore
    def trim(self, load_w: float, ambient: Ambient, health: Health) -> OperatingPoint:
        """A fresh instance initialised at ``load_w``, ``ambient`` and ``health``: the FMU's
        own steady state there, its fuel flow read from the ``wf`` output."""
        from fmpy.fmi1 import FMICallException

        try:
            s = self._instance()
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
            self._ambient = self._health = None
            self._set(self._load, load_w)
            self._set_conditions(ambient, health)
            s.exitInitializationMode()
        except FMICallException as exc:
            if getattr(exc, "status", None) == FMI2_FATAL:
                self._unpacked.fatal = True
            raise TrimError(f"{self.spec.fmu_path}: initialisation at load {load_w:g} W, "
                            f"{ambient}, {health} failed ({exc})") from None
        self._t = 0.0
        out = self._outputs()
        return OperatingPoint(x=(0.0,), wf_kgps=out["wf"], load_w=load_w, outputs=out)

    def step(self, x: tuple[float, ...], wf_kgps: float, load_w: float, ambient: Ambient,
             health: Health, dt_s: float) -> tuple[tuple[float, ...], dict[str, float]]:
        """One ``fmi2DoStep`` of ``dt_s`` with the inputs held; (FMU time, outputs)."""
        t0 = time.perf_counter_ns()
        s = self._slave
        self._set_conditions(ambient, health)
        self._in_val[0] = self._fuel.to_fmu(wf_kgps)
        self._in_val[1] = self._load.to_fmu(load_w)
        s.fmi2SetReal(s.component, self._in_vr, 2, self._in_val)
        s.fmi2DoStep(s.component, self._t, dt_s, 1)
        self._t += dt_s
        out = self._outputs()
        self.step_ns += time.perf_counter_ns() - t0
        self.steps += 1
        return (self._t,), out
