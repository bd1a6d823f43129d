"""Closed-loop evaluation of the lanes against an engine model, without the bus or the CLI.

The engine is passed in (``lanes`` does not import ``plant``): anything with the
``plant.engine.EngineModel`` methods ``trim(load_w, ambient, health)`` and
``step(x, wf_kgps, load_w, ambient, health, dt_s) -> (x, out)``, and so is the plant's fuel
valve. The loop is the rig's frame graph over both lanes and a deliberately small plant: the
engine behind that valve, first-order sensor lags (DESIGN.md defaults) and an identical
reading on both channels unless ``channel_offsets`` says otherwise.

Example (the numbers in docs/control.md)::

    from plant.actuator import ActuatorConfig, FuelValve
    from plant.engine import Ambient, EngineModel, EngineParams, Health
    from lanes import LaneConfig
    from lanes.evaluation import load_step_response
    cfg = LaneConfig()
    valve = FuelValve.build(ActuatorConfig(), cfg.wf_full_load_kgps, 1 / cfg.frame_rate_hz)
    r = load_step_response(EngineModel(EngineParams()), Ambient(), Health(), 1.0, 0.1,
                           valve=valve)
    print(r.summary())
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Protocol

import msgspec
from msgspec import Struct

from bus.corrected import T_STD_K
from bus.graph import NodeBinding, Scheduler, rig_graph
from bus.keys import Keys
from bus.messages import Actuator, Assignment, SensorFrame
from bus.signals import LANES, SIGNALS
from lanes.config import LaneConfig
from lanes.lane import Lane, LaneInputs
from lanes.law import decel_floor
from lanes.schedule import Table

SENSOR_LAG_S: dict[str, float] = {"ngg": 0.02, "npt": 0.02, "p3": 0.04, "t3": 0.7,
                                  "texh": 0.7, "wf": 0.04}
"""First-order sensor lags [s] (DESIGN.md defaults: speed 0.02, pressure 0.04, TC 0.7)."""


class Valve(Protocol):
    """The plant's fuel valve (``plant.actuator.FuelValve``: built for the frame period)."""

    def step(self, wf_kgps: float, demand_kgps: float) -> float: ...


@dataclass(frozen=True, slots=True, kw_only=True)
class Switch:
    """At time ``t_s`` the assignment changes: ``active_lane`` and/or ``mode``."""

    t_s: float
    active_lane: str | None = None
    mode: str | None = None


@dataclass(slots=True)
class Trace:
    """Per-frame record of a closed-loop run (true engine values, not sensor readings)."""

    t_s: list[float] = field(default_factory=list)
    load_w: list[float] = field(default_factory=list)
    npt_rpm: list[float] = field(default_factory=list)
    ngg_rpm: list[float] = field(default_factory=list)
    p3_pa: list[float] = field(default_factory=list)
    texh_k: list[float] = field(default_factory=list)
    wf_applied: list[float] = field(default_factory=list)
    wf_demand: list[float] = field(default_factory=list)  # demand the valve was given
    wf_cmd: dict[str, list[float]] = field(default_factory=lambda: {n: [] for n in LANES})
    limiter: list[str] = field(default_factory=list)  # limiter of the applied command
    active: list[str] = field(default_factory=list)
    flameout: list[bool] = field(default_factory=list)
    decel_floor: list[float] = field(default_factory=list)  # decel schedule at true Ngc, P3
    far: list[float] = field(default_factory=list)  # true fuel-air ratio (if the model says)
    transfer_frames: dict[str, int] = field(default_factory=dict)  # per lane, see Lane


class _LoopOutputs(Struct):
    sensors: tuple[SensorFrame, SensorFrame]
    actuator: Actuator
    out: dict[str, Any]  # the engine's true outputs (the trace's; not published)


class _LoopPlant:
    """The loop's plant: the engine behind the plant's valve and first-order sensor lags; it
    applies the previous frame's command of the assignment's active lane."""

    def __init__(self, model: Any, ambient: Any, health: Any, load_w: Callable[[float], float],
                 op: Any, valve: Valve, dt_s: float, offsets: Mapping[str, float]) -> None:
        self.model, self.ambient, self.health, self.load_w = model, ambient, health, load_w
        self.valve, self.dt, self.offs = valve, dt_s, dict(offsets)
        self.x, self.out, self.wf, self.k = op.x, dict(op.outputs), float(op.wf_kgps), -1
        self.meas = {s: float(self.out[s]) for s in SIGNALS}
        self.lag = {n: (1.0 - math.exp(-dt_s / lag)) for n, lag in SENSOR_LAG_S.items()}
        self.amb = {"t0": float(ambient.t0_k), "p0": float(ambient.p0_pa)}

    def step(self, i: SimpleNamespace) -> _LoopOutputs:
        self.k += 1
        k, t = self.k, self.k * self.dt
        act = Actuator(k=0, t=0.0, src="plant", wf_demand=self.wf, wf_applied=self.wf, lane="",
                       epoch=0, source="hold")
        if k > 0:
            lane = i.assignment.active_lane
            demand = i.commands[lane].wf_demand
            self.wf = self.valve.step(self.wf, demand)
            self.x, self.out = self.model.step(self.x, self.wf, self.load_w(t), self.ambient,
                                               self.health, self.dt)
            for s in SIGNALS:
                self.meas[s] += self.lag[s] * (float(self.out[s]) - self.meas[s])
            act = Actuator(k=k, t=t, src="plant", wf_demand=demand, wf_applied=self.wf,
                           lane=lane, epoch=i.assignment.epoch, source="assigned")
        ch1 = dict(self.meas, **self.amb, pe=float(self.out.get("pe", 0.0)))
        ch2 = {s: v * (1.0 + self.offs.get(s, 0.0)) for s, v in ch1.items()}
        return _LoopOutputs((SensorFrame(k=k, t=t, src="plant", channel=1, values=ch1),
                             SensorFrame(k=k, t=t, src="plant", channel=2, values=ch2)),
                            act, self.out)


class _Switches:
    """The supervisor's stand-in: the scheduled switches take effect from the decision of
    the frame they fall in. Its assignments are the rig's (``src="rig"``), so the lanes'
    supervisor watch (``bus.supervision``) does not take them for a supervisor that stopped
    publishing."""

    def __init__(self, switches: Sequence[Switch], first: Assignment, dt_s: float) -> None:
        self.pending = sorted(switches, key=lambda s: s.t_s)
        self.assignment, self.dt, self.k = first, dt_s, -1

    def step(self, i: SimpleNamespace) -> SimpleNamespace:
        self.k += 1
        k, t, a, changed = self.k, self.k * self.dt, self.assignment, False
        while self.pending and self.pending[0].t_s <= t + 1e-9:
            sw = self.pending.pop(0)
            a = msgspec.structs.replace(a, k=k, t=t, epoch=a.epoch + 1,
                                        active_lane=sw.active_lane or a.active_lane,
                                        mode=sw.mode or a.mode)
            changed = True
        self.assignment = a
        return SimpleNamespace(assignment=a if changed else None, diagnosis=None, events=())


def closed_loop(
    model: Any,
    ambient: Any,
    health: Any,
    load_frac: Callable[[float], float],
    duration_s: float,
    *,
    valve: Valve,
    config: LaneConfig | None = None,
    load0_frac: float | None = None,
    mode: str = "normal",
    switches: Sequence[Switch] = (),
    channel_offsets: Mapping[str, float] | None = None,
    rated_power_w: float | None = None,
) -> Trace:
    """Run lanes A and B on ``model`` for ``duration_s`` with load ``load_frac(t)`` [pu]: the
    rig's frame graph (:func:`bus.graph.rig_graph`) over the loop's plant, both lanes and
    the scheduled ``switches`` standing in for the supervisor.

    The engine is trimmed at ``load0_frac`` (default ``load_frac(0)``); ``valve`` is the
    plant's fuel valve for the frame period. ``channel_offsets`` adds a fraction to every
    channel-2 reading (e.g. ``{"p3": 0.002}``) so the two lanes do not see identical values.
    """
    cfg = config if config is not None else LaneConfig()
    params = getattr(model, "params", None)
    rated = rated_power_w if rated_power_w is not None else float(params.rated_power_w)
    dt = 1.0 / cfg.frame_rate_hz
    floor = decel_floor(cfg, mode)
    l0 = load_frac(0.0) if load0_frac is None else load0_frac
    op = model.trim(l0 * rated, ambient, health)
    plant = _LoopPlant(model, ambient, health, lambda t: load_frac(t) * rated, op, valve, dt,
                       channel_offsets or {})
    first = Assignment(k=0, t=0.0, src="rig", epoch=0, active_lane=cfg.default_active,
                       mode=mode, sources={}, kappa={}, channels={})
    switcher = _Switches(switches, first, dt)
    lanes = {n: Lane(n, cfg) for n in LANES}
    nodes = {"plant": NodeBinding(plant, SimpleNamespace),
             **{f"lane_{n}": NodeBinding(lane, LaneInputs) for n, lane in lanes.items()},
             "supervisor": NodeBinding(switcher, SimpleNamespace)}
    keys = Keys()
    scheduler = Scheduler(rig_graph(keys), nodes, lambda key, msg: None,
                          {keys.assignment: first})
    tr = Trace()
    for k in range(round(duration_s * cfg.frame_rate_hz) + 1):
        t = k * dt
        outs = scheduler.step()
        out, act, active = plant.out, outs["plant"].actuator, switcher.assignment.active_lane
        cmds = {n: outs[f"lane_{n}"].command for n in LANES}
        tr.t_s.append(t)
        tr.load_w.append(load_frac(t) * rated)
        tr.npt_rpm.append(float(out["npt"]))
        tr.ngg_rpm.append(float(out["ngg"]))
        tr.p3_pa.append(float(out["p3"]))
        tr.texh_k.append(float(out["texh"]))
        tr.wf_applied.append(act.wf_applied)
        tr.wf_demand.append(act.wf_demand)
        for n in LANES:
            tr.wf_cmd[n].append(cmds[n].wf_demand)
        tr.limiter.append(cmds[active].limiter)
        tr.active.append(active)
        tr.flameout.append(bool(out.get("flameout", False)))
        tr.decel_floor.append(floor(float(out["ngg"]), float(out["p3"]), float(ambient.t0_k)))
        tr.far.append(float(out.get("far", math.nan)))
    tr.transfer_frames = {n: lane.transfer_frames for n, lane in lanes.items()}
    return tr


@dataclass(frozen=True, slots=True)
class StepResponse:
    """Figures of merit of one block load step, from the true engine values."""

    load_from: float
    load_to: float
    mode: str
    npt_peak_frac: float  # max Npt / rated after the step
    npt_dip_frac: float  # min Npt / rated after the step
    recovery_s: float  # step to the last time |Npt/rated - 1| > tolerance (inf if never back)
    tolerance: float
    flameout: bool
    min_decel_margin_frac: float  # min (wf_applied - decel floor) / wf_full after the step
    min_far_over_lbo: float  # min true fuel-air ratio / blow-out ratio after the step
    limiters: dict[str, float]  # limiter -> seconds in charge after the step
    trace: Trace

    def summary(self) -> str:
        lim = ", ".join(f"{k} {v:.2f} s" for k, v in sorted(self.limiters.items()))
        return (f"{self.mode}: load {self.load_from:.0%} -> {self.load_to:.0%}: "
                f"Npt peak {100 * self.npt_peak_frac:.2f} %, dip {100 * self.npt_dip_frac:.2f} "
                f"%, back within {100 * self.tolerance:.0f} % after {self.recovery_s:.2f} s, "
                f"flame-out {'YES' if self.flameout else 'no'}, "
                f"min margin over decel {100 * self.min_decel_margin_frac:.2f} % Wf_full, "
                f"min FAR/FAR_lbo {self.min_far_over_lbo:.3f}; "
                f"in charge: {lim}")


def load_step_response(
    model: Any,
    ambient: Any,
    health: Any,
    load_from: float,
    load_to: float,
    *,
    valve: Valve,
    config: LaneConfig | None = None,
    mode: str = "normal",
    t_step_s: float = 1.0,
    duration_s: float = 25.0,
    tolerance: float = 0.01,
    npt_rated_rpm: float | None = None,
    rated_power_w: float | None = None,
) -> StepResponse:
    """Block load step ``load_from`` -> ``load_to`` [pu of rated] at ``t_step_s``."""
    cfg = config if config is not None else LaneConfig()
    params = getattr(model, "params", None)
    n_rated = npt_rated_rpm if npt_rated_rpm is not None else float(params.npt_rated_rpm)

    def load(t: float) -> float:
        return load_from if t < t_step_s else load_to

    tr = closed_loop(model, ambient, health, load, duration_s, valve=valve, config=cfg,
                     mode=mode, rated_power_w=rated_power_w)
    dt = 1.0 / cfg.frame_rate_hz
    i0 = next(i for i, t in enumerate(tr.t_s) if t >= t_step_s)
    npt = [v / n_rated for v in tr.npt_rpm[i0:]]
    last_out = max((i for i, v in enumerate(npt) if abs(v - 1.0) > tolerance), default=-1)
    recovery = math.inf if last_out == len(npt) - 1 else (last_out + 1) * dt
    limiters: dict[str, float] = {}
    for name in tr.limiter[i0:]:
        limiters[name] = limiters.get(name, 0.0) + dt
    margin = min((w - f) / cfg.wf_full_load_kgps
                 for w, f in zip(tr.wf_applied[i0:], tr.decel_floor[i0:], strict=True))
    far_lbo = float(getattr(params, "far_lbo", math.nan))
    far_ratio = min((f / far_lbo for f in tr.far[i0:] if f == f), default=math.nan)
    return StepResponse(load_from=load_from, load_to=load_to, mode=mode,
                        npt_peak_frac=max(npt), npt_dip_frac=min(npt), recovery_s=recovery,
                        tolerance=tolerance, flameout=any(tr.flameout[i0:]),
                        min_decel_margin_frac=margin, min_far_over_lbo=far_ratio,
                        limiters=limiters, trace=tr)


OP_LINE_LOADS: tuple[float, ...] = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8,
                                    0.9, 1.0, 1.1, 1.2)
"""Load fractions at which :func:`operating_line` trims the engine."""


@dataclass(frozen=True, slots=True)
class OperatingLine:
    """The engine's steady operating line at rated Npt, as the lane's schedules see it."""

    load_frac: tuple[float, ...]
    ngc_rpm: tuple[float, ...]  # corrected gas-generator speed
    wf_p3: tuple[float, ...]  # kg/s per MPa
    lbo_wf_p3: tuple[float, ...]  # Wf/P3 at the lean blow-out fuel-air ratio, kg/s per MPa
    wf_kgps: tuple[float, ...]
    ngg_rpm: tuple[float, ...]
    p3_pa: tuple[float, ...]
    texh_k: tuple[float, ...]


def operating_line(model: Any, ambient: Any, health: Any,
                   loads: Sequence[float] = OP_LINE_LOADS) -> OperatingLine:
    """Trim ``model`` at each load fraction; the source of the schedule defaults."""
    p = model.params
    cols: dict[str, list[float]] = {k: [] for k in OperatingLine.__slots__}
    for lf in loads:
        op = model.trim(lf * p.rated_power_w, ambient, health)
        o = op.outputs
        p3 = float(o["p3"])
        cols["load_frac"].append(float(lf))
        cols["ngc_rpm"].append(float(o["ngg"]) * math.sqrt(T_STD_K / float(ambient.t0_k)))
        cols["wf_p3"].append(float(op.wf_kgps) / p3 * 1e6)
        cols["lbo_wf_p3"].append(float(p.far_lbo) * float(o["w_air"]) / p3 * 1e6)
        cols["wf_kgps"].append(float(op.wf_kgps))
        cols["ngg_rpm"].append(float(o["ngg"]))
        cols["p3_pa"].append(p3)
        cols["texh_k"].append(float(o["texh"]))
    return OperatingLine(**{k: tuple(v) for k, v in cols.items()})


def lbo_line(model: Any, ambient: Any, health: Any, ngc_rpm: Sequence[float], *,
             load0_frac: float = 1.0, load_frac: float = 0.0, dt_s: float = 0.01,
             far_margin: float = 0.02, max_s: float = 60.0) -> tuple[float, ...]:
    """Lean blow-out line in Wf/P3 [kg/s per MPa] at the breakpoints ``ngc_rpm``.

    Blow-out is a fuel-air-ratio limit (``far >= far_lbo`` with the compressor flow). In
    Wf/P3 terms it depends on where the engine is on its compressor speed line: along a
    deceleration P3 falls faster than the flow, so W/P3, hence the blow-out Wf/P3, is higher
    than on the steady line. This follows the worst case: from ``load0_frac`` the fuel is cut
    to ``(1 + far_margin) * far_lbo`` times the compressor flow every step, with the load at
    ``load_frac``, and the spool runs down; the line is ``far_lbo * W/P3`` along that path
    (interpolated at each breakpoint; breakpoints above or below the path take its end value).
    """
    p = model.params
    far_lbo = float(p.far_lbo)
    op = model.trim(load0_frac * p.rated_power_w, ambient, health)
    x, out = op.x, dict(op.outputs)
    corr = math.sqrt(T_STD_K / float(ambient.t0_k))
    path: list[tuple[float, float]] = []
    t = 0.0
    while t < max_s:
        w = float(out["w_air"])
        ngc = float(out["ngg"]) * corr
        path.append((ngc, far_lbo * w / float(out["p3"]) * 1e6))
        if ngc <= min(ngc_rpm) or out.get("flameout", 0.0) > 0.5:
            break
        x, out = model.step(x, (1.0 + far_margin) * far_lbo * w, load_frac * p.rated_power_w,
                            ambient, health, dt_s)
        t += dt_s
    path.sort()
    xs = [a for a, _ in path]
    ys = [b for _, b in path]
    from bisect import bisect_left

    result = []
    for n in ngc_rpm:
        i = bisect_left(xs, n)
        if i <= 0:
            result.append(ys[0])
        elif i >= len(xs):
            result.append(ys[-1])
        else:
            f = (n - xs[i - 1]) / (xs[i] - xs[i - 1]) if xs[i] > xs[i - 1] else 0.0
            result.append(ys[i - 1] + f * (ys[i] - ys[i - 1]))
    return tuple(result)


SURGE_SWEEP_K = tuple(1.0 + 0.1 * i for i in range(3, 21))
"""Multiples of the steady line's Wf/P3 swept by :func:`surge_limit_line` (1.3 ... 3.0)."""


def surge_sweep(model: Any, ambient: Any, health: Any, wf_p3_ss: Table, k: float, *,
                ngc_max_rpm: float, dt_s: float = 0.01, max_s: float = 40.0
                ) -> list[tuple[float, float]]:
    """(corrected Ngg [rpm], surge margin [%]) along an acceleration from no load with the fuel
    held at ``k`` times the steady line's Wf/P3 (``wf_p3_ss`` in kg/s per Pa, corrected units),
    fuel applied without lag, the power turbine held at rated speed."""
    p = model.params
    corr = math.sqrt(T_STD_K / float(ambient.t0_k))
    root_theta = 1.0 / corr
    op = model.trim(0.0, ambient, health)
    x, out = op.x, op.outputs
    path: list[tuple[float, float]] = []
    t = 0.0
    while t < max_s:
        ngc = float(out["ngg"]) * corr
        path.append((ngc, float(out["surge_margin_pct"])))
        if ngc >= ngc_max_rpm or out["flameout"] > 0.5:
            break
        wf = k * wf_p3_ss.at(ngc) * root_theta * float(out["p3"])
        x, out = model.step(x, wf, 0.0, ambient, health, dt_s)
        x = (x[0], p.npt_rated_rpm, *x[2:])
        t += dt_s
    return path


def surge_limit_line(model: Any, ambient: Any, health: Any, ngc_rpm: Sequence[float],
                     wf_p3_ss: Sequence[float], sm_min_pct: float,
                     ks: Sequence[float] = SURGE_SWEEP_K) -> tuple[float, ...]:
    """Surge-margin ceiling of the acceleration schedule, Wf/P3 [kg/s per MPa, corrected
    units] at the breakpoints ``ngc_rpm``: the ratio unit at which an acceleration keeps the
    compressor's margin at ``sm_min_pct``.

    For each multiple k of the steady line ``wf_p3_ss`` (same breakpoints, kg/s per MPa) an
    acceleration from no load is run with Wf = k (Wf/P3)_ss P3 (:func:`surge_sweep`); the
    margin it gives at each breakpoint falls with k, and the ceiling there is the k where it
    crosses ``sm_min_pct`` (linear between the swept k), times the steady value. The spool's
    acceleration is part of it: P3 lags its quasi-steady value by about 3 % while the spool
    accelerates, which is worth 4-5 points of margin against a frozen-spool estimate. The
    breakpoint at or below the no-load speed (where the sweeps start) takes the next one's k.
    """
    ss = Table(ngc_rpm, [v * 1e-6 for v in wf_p3_ss])
    top = max(ngc_rpm)
    sweeps = [surge_sweep(model, ambient, health, ss, k, ngc_max_rpm=top + 50.0) for k in ks]
    k_at: list[float | None] = []
    for n in ngc_rpm:
        margins = []
        for path in sweeps:
            xs = [a for a, _ in path]
            if not xs or not (xs[0] < n <= xs[-1]):
                margins.append(None)
                continue
            i = next(j for j, a in enumerate(xs) if a >= n)
            f = (n - xs[i - 1]) / (xs[i] - xs[i - 1]) if xs[i] > xs[i - 1] else 0.0
            margins.append(path[i - 1][1] + f * (path[i][1] - path[i - 1][1]))
        found = None
        for j in range(len(ks) - 1):
            m0, m1 = margins[j], margins[j + 1]
            if m0 is not None and m1 is not None and m0 >= sm_min_pct > m1:
                found = ks[j] + (ks[j + 1] - ks[j]) * (m0 - sm_min_pct) / (m0 - m1)
                break
        k_at.append(found)
    known = [k for k in k_at if k is not None]
    if not known:
        raise ValueError(f"surge_limit_line: no swept k gives {sm_min_pct} % margin")
    out = []
    for i in range(len(ngc_rpm)):
        k = k_at[i]
        if k is None:  # below the sweeps' start, or above their reach: the nearest known k
            k = next((v for v in k_at[i:] if v is not None), known[-1])
        out.append(round(k * wf_p3_ss[i], 3))
    return tuple(out)


SURGE_HEALTH_LOSS = 0.02
"""Loss of one health parameter (fraction of new) at which :func:`surge_health_sensitivity`
differentiates the ceiling."""


def surge_health_sensitivity(model: Any, ambient: Any, health: Any, ngc_rpm: Sequence[float],
                             wf_p3_ss: Sequence[float], sm_min_pct: float, params: Sequence[str],
                             loss: float = SURGE_HEALTH_LOSS) -> dict[str, tuple[float, ...]]:
    """Per health parameter, how fast the surge-margin ceiling falls as it is lost:
    s = -d ln(ceiling) / d(loss) at each breakpoint (a finite difference at ``loss`` below
    ``health``, a dataclass of multipliers), so a worn engine's ceiling is
    ``ceiling_new * exp(-sum_i s_i (1 - h_i))``. A lost turbine flow capacity (ct_flow) or
    efficiency raises the pressure ratio at a flow and costs the most; a less efficient
    combustor needs more fuel for the same P3 and raises it (s < 0). The breakpoint below the
    sweeps' start takes the next one's value, as in :func:`surge_limit_line`."""
    base = surge_limit_line(model, ambient, health, ngc_rpm, wf_p3_ss, sm_min_pct)
    out: dict[str, tuple[float, ...]] = {}
    for name in params:
        worn = dataclasses.replace(health, **{name: getattr(health, name) - loss})
        line = surge_limit_line(model, ambient, worn, ngc_rpm, wf_p3_ss, sm_min_pct)
        s = [-math.log(w / b) / loss for w, b in zip(line, base, strict=True)]
        s[0] = s[1]
        out[name] = tuple(round(v, 2) + 0.0 for v in s)
    return out


def step_table(model: Any, ambient: Any, health: Any, valve: Valve,
               config: LaneConfig | None = None) -> str:
    """The load-step figures of docs/control.md as a markdown table (both setting sets)."""
    rows = ["| set | step | Npt peak [%] | Npt dip [%] | back within 1 % [s] | flame-out "
            "| min fuel over decel [% Wf_full] | min FAR / FAR_lbo | max Ngg [rpm] | max P3 [MPa] "
            "| max Texh [K] | in charge (s) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for mode in ("normal", "conservative"):
        for a, b in ((1.0, 0.1), (0.1, 1.0)):
            r = load_step_response(model, ambient, health, a, b, valve=valve, config=config,
                                   mode=mode)
            tr = r.trace
            lim = ", ".join(f"{k} {v:.1f}" for k, v in sorted(r.limiters.items()) if v >= 0.05)
            rows.append(
                f"| {mode} | {a:.0%} → {b:.0%} | {100 * r.npt_peak_frac:.1f} "
                f"| {100 * r.npt_dip_frac:.1f} | {r.recovery_s:.1f} "
                f"| {'yes' if r.flameout else 'no'} | {100 * r.min_decel_margin_frac:.2f} "
                f"| {r.min_far_over_lbo:.2f} "
                f"| {max(tr.ngg_rpm):.0f} | {max(tr.p3_pa) / 1e6:.3f} | {max(tr.texh_k):.0f} "
                f"| {lim} |")
    return "\n".join(rows)
