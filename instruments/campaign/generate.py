"""Cases of a campaign: drawn from the spec, one ordinary scenario TOML each.

Case ``i`` draws everything from its own generator, ``numpy.random.default_rng(
SeedSequence(spec.seed, spawn_key=(i,)))`` (the i-th child of the master seed), in a fixed
order, so a case does not depend on ``n_cases``: the same spec gives the same files, and
``--cases N`` runs the first N of them. The first K cases (K the number of classes with a
weight > 0) cover every such class, by construction: their classes are planned together from
their draws (:func:`class_plan`); every later case depends on its own generator alone. Each
case is written to ``OUT/cases/<name>.toml``; ``duallane run OUT/cases/<name>.toml --full``
reruns it alone.
Beside the scenario, :class:`Case` keeps what the scorer needs: the fault class and each
injected fault's size in multiples of tau_min*sigma_a.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bus.corrected import P_STD_PA, T_STD_K
from bus.signals import HEALTH_PARAMS
from instruments.campaign.actuator import actuator_fault
from instruments.campaign.spec import SIZED, CampaignSpec, FaultClass
from plant.engine import Ambient, EngineModel, EngineParams, Health
from supervisor.config import DEFAULT_THRESHOLDS_PATH, Thresholds, load_thresholds, toml_value


@dataclass(frozen=True, slots=True)
class Case:
    """One generated case: its scenario table and what the scorer needs beside it."""

    index: int
    name: str
    fault_class: str
    table: dict[str, Any]  # the scenario, as written to the TOML file
    faults: list[dict[str, Any]] = field(default_factory=list)  # sensor faults + size_tau
    meta: dict[str, Any] = field(default_factory=dict)

    def toml(self) -> str:
        return to_toml(self.table)

    def info(self) -> dict[str, Any]:
        """What travels with the case to the scorer (JSON-ready)."""
        return {"index": self.index, "name": self.name, "fault_class": self.fault_class,
                "faults": self.faults, **self.meta}


def thresholds_of(spec: CampaignSpec) -> Thresholds:
    """The thresholds the cases' supervisor uses (its ``[supervisor] thresholds`` or default)."""
    return load_thresholds(spec.supervisor.get("thresholds", DEFAULT_THRESHOLDS_PATH))


def iso_full_load() -> dict[str, float]:
    """Each signal's trimmed value at rated power, ISO ambient, new engine (signal units)."""
    params = EngineParams()
    op = EngineModel(params).trim(params.rated_power_w, Ambient(), Health())
    out = {s: float(v) for s, v in op.outputs.items()}
    out["wf"] = float(op.wf_kgps)
    return out


def generate(spec: CampaignSpec, n: int | None = None) -> list[Case]:
    """The first ``n`` cases of the spec (default ``spec.n_cases``)."""
    th = thresholds_of(spec)
    full = iso_full_load()
    n = spec.n_cases if n is None else n
    plan = class_plan(spec, th, full)
    return [make_case(spec, i, th, full, plan.get(i)) for i in range(n)]


def class_plan(spec: CampaignSpec, th: Thresholds, full: dict[str, float]) -> dict[int, str]:
    """The cases among the first K whose drawn class is replaced, so that the first K cover
    all K classes with a weight > 0.

    Each case first draws its class by weight, as any case does. Among cases 0..K-1, a case
    whose class an earlier one already drew is a repeat; the classes none of them drew go to
    the repeats, in an order shuffled by the master seed. A spec whose first K draws cover
    every class keeps them all, cases from K on are never touched, and the plan depends on
    the spec alone (not on ``n_cases`` or ``--cases``), so a large campaign is statistically
    the same and any run of at least K cases contains every class it names.
    """
    named = [c.name for c in spec.classes if c.weight > 0.0]
    k = len(named)
    drawn = [make_case(spec, i, th, full).fault_class for i in range(k)]
    repeats = [i for i in range(k) if drawn[i] in drawn[:i]]
    missing = [c for c in named if c not in drawn]
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(_PLAN_KEY,)))
    rng.shuffle(missing)
    return dict(zip(repeats, missing, strict=False))


_PLAN_KEY = 2**32
"""The spawn key of the class plan's generator: above any case index, so it is its own."""


def write_cases(cases: list[Case], out: Path) -> list[Path]:
    """Write ``OUT/cases/<name>.toml`` for every case; returns the paths."""
    d = out / "cases"
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for c in cases:
        p = d / f"{c.name}.toml"
        p.write_text(c.toml())
        paths.append(p)
    return paths


def _u(rng: np.random.Generator, r: tuple[float, ...]) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def _sig(x: float) -> float:
    """Six significant digits: the files stay readable and the written value is the truth."""
    return float(f"{x:.6g}")


def make_case(spec: CampaignSpec, i: int, th: Thresholds, full: dict[str, float],
              fault_class: str | None = None) -> Case:
    """Case ``i``: ambient, health, load profile, fault class and faults, scenario seed.

    ``fault_class`` replaces the class drawn by weight (the draw is still made, so the
    ambient, health and load of the case stay those of its generator).
    """
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(i,)))
    name = f"{spec.name}_{i:05d}"
    amb = spec.ambient
    ambient: dict[str, Any] = {"t0_k": round(_u(rng, amb.t0_k), 2),
                               "p0_pa": round(_u(rng, amb.p0_kpa) * 1e3, 0)}
    if rng.random() < amb.change_prob:
        t0 = min(340.0, max(220.0, ambient["t0_k"] + _u(rng, amb.change_t0_k)))
        p0 = min(110e3, max(40e3, ambient["p0_pa"] + _u(rng, amb.change_p0_kpa) * 1e3))
        ambient["changes"] = [{"t_s": round(_u(rng, (0.0, spec.duration_s)), 2),
                               "t0_k": round(t0, 2), "p0_pa": round(p0, 0),
                               "ramp_s": round(_u(rng, amb.change_ramp_s), 2)}]
    health = {p: round(1.0 - _u(rng, spec.deterioration[p]) / 100.0, 5)
              for p in HEALTH_PARAMS if p in spec.deterioration}
    top = spec.load.max_frac
    if spec.load.capability_cap:
        days = [(ambient["t0_k"], ambient["p0_pa"]), *((c["t0_k"], c["p0_pa"])
                                                       for c in ambient.get("changes", []))]
        top = max(spec.load.min_frac, min([top, *(capability(t, p, health) for t, p in days)]))
    load = _load_profile(spec, rng, top)

    weights = spec.weights()
    fc = spec.classes[int(rng.choice(len(weights), p=weights))]
    if fault_class is not None:
        fc = next(c for c in spec.classes if c.name == fault_class)
    t_f = round(_u(rng, spec.timing.start_s), 2)
    sensor: list[dict[str, Any]] = []
    component: list[dict[str, Any]] = []
    infos: list[dict[str, Any]] = []
    delay = round(_u(rng, spec.timing.second_delay_s), 2)

    def add(kind: str, signal: str, channel: int, start: float) -> None:
        f, info = _sensor_fault(spec, fc, kind, signal, channel, start, rng, th, full)
        sensor.append(f)
        infos.append(info)

    signals = list(fc.signals)
    if fc.name == "fault_free":
        pass
    elif fc.name in ("bias", "drift", "stuck", "scale", "noise", "out_of_range"):
        add(fc.name, signals[int(rng.integers(len(signals)))], int(rng.integers(1, 3)), t_f)
        if fc.name == "stuck":
            _load_move(spec, fc, load, t_f, rng, top)
    elif fc.name == "two_signals":
        a, b = rng.choice(len(signals), size=2, replace=False)
        add(_kind(fc, rng), signals[int(a)], int(rng.integers(1, 3)), t_f)
        add(_kind(fc, rng), signals[int(b)], int(rng.integers(1, 3)), round(t_f + delay, 2))
    elif fc.name == "common_mode":
        f, info = _sensor_fault(spec, fc, _kind(fc, rng), signals[int(rng.integers(len(signals)))],
                                1, t_f, rng, th, full)
        for ch in (1, 2):
            sensor.append({**f, "channel": ch})
            infos.append({**info, "channel": ch})
    elif fc.name == "second_channel":
        s, ch = signals[int(rng.integers(len(signals)))], int(rng.integers(1, 3))
        add(_kind(fc, rng), s, ch, t_f)
        add(_kind(fc, rng), s, 3 - ch, round(t_f + delay, 2))
    actuator: list[dict[str, Any]] = []
    act_truth: dict[str, Any] = {}
    if fc.name == "actuator":
        af, act_truth = actuator_fault(fc, t_f, rng)
        actuator.append(af)
        if af["kind"] in ("stuck", "sluggish"):
            _load_move(spec, fc, load, t_f, rng, top)
    comp_truth: dict[str, Any] = {}
    if fc.name in ("component", "component_sensor"):
        faults_c, comp_truth = _component_faults(fc, t_f, rng)
        component += faults_c
        if fc.name == "component_sensor":
            add(_kind(fc, rng), signals[int(rng.integers(len(signals)))],
                int(rng.integers(1, 3)), round(t_f + delay, 2))

    table: dict[str, Any] = {
        "name": name,
        "description": f"campaign {spec.name} case {i}: {fc.name}",
        "duration_s": spec.duration_s,
        "frame_rate_hz": spec.frame_rate_hz,
        "seed": int(rng.integers(0, 2**31 - 1)),
        "ambient": ambient,
    }
    if health:
        table["health"] = health
    table["load"] = load
    if sensor:
        table["sensor_faults"] = sensor
    if component:
        table["component_faults"] = component
    if actuator:
        table["actuator_faults"] = actuator
    if spec.supervisor:
        table["supervisor"] = dict(spec.supervisor)
    # Each sensor's tau_min*sigma_a, for the scorer's size bands.
    tau_sigma = {s: t.tau_min * t.sigma_a for s, t in th.signals.items()}
    meta = {"tau_sigma": tau_sigma, "tau_ratio": {s: t.tau_max / t.tau_min
                                                   for s, t in th.signals.items()},
            "drift_ramp_s": spec.timing.drift_ramp_s,
            "band_edges_tau": list(spec.timing.band_edges_tau),
            "band_edges_sigma": list(spec.timing.band_edges_sigma), "wf_full_kgps": full["wf"]}
    if component:
        meta["t_component_fault"] = t_f
        meta["component"] = comp_truth
    if actuator:
        meta["actuator"] = act_truth
    return Case(index=i, name=name, fault_class=fc.name, table=table, faults=infos, meta=meta)


def _kind(fc: FaultClass, rng: np.random.Generator) -> str:
    return fc.kinds[int(rng.integers(len(fc.kinds)))]


def _sensor_fault(spec: CampaignSpec, fc: FaultClass, kind: str, signal: str, channel: int,
                  start: float, rng: np.random.Generator, th: Thresholds,
                  full: dict[str, float]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The scenario entry of one sensor fault and its truth record (size in tau units)."""
    f: dict[str, Any] = {"signal": signal, "channel": channel, "kind": kind, "start_s": start}
    sig = th.signals[signal]
    tau_sigma = sig.tau_min * sig.sigma_a
    info: dict[str, Any] = {"signal": signal, "channel": channel, "kind": kind,
                            "start_s": start, "size_tau": None, "size_sigma": None}
    if kind in SIZED:
        sign = 1.0 if rng.random() < 0.5 else -1.0
        ramp = spec.timing.drift_ramp_s if kind == "drift" else 1.0
        if fc.size_pct is not None:
            size = _u(rng, fc.size_pct)
            f["value_pct"] = _sig(sign * size / ramp)
            size_tau = size / 100.0 * full[signal] / tau_sigma
        elif fc.sizes_sigma is not None:
            pick = fc.sizes_sigma[int(rng.integers(len(fc.sizes_sigma)))]
            size_tau = pick * sig.sigma / tau_sigma
            units = sign * size_tau * tau_sigma
            f["value"] = _sig(units / full[signal] if kind == "scale" else units / ramp)
        else:
            size_tau = _u(rng, fc.size_tau)  # type: ignore[arg-type]
            units = sign * size_tau * tau_sigma
            f["value"] = _sig(units / full[signal] if kind == "scale" else units / ramp)
        info["size_tau"] = round(size_tau, 4)
        info["size_sigma"] = round(size_tau * tau_sigma / sig.sigma, 4)
    elif kind == "noise":
        f["value"] = round(_u(rng, fc.noise_factor), 3)
    return f, info


def _component_faults(fc: FaultClass, t_f: float, rng: np.random.Generator
                      ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The scenario entries of a component fault and its truth record: parameters, losses
    [%], kind, end of the change [s] and the module (``supervisor.component.module_of``).
    The draws for ``step`` and ``deterioration`` are those of the first version, so the
    specs written before ``pair`` and ``fod`` give the same cases."""
    from supervisor.component import module_of

    param = fc.params[int(rng.integers(len(fc.params)))]
    loss = _u(rng, fc.loss_pct) / 100.0
    kind = fc.component_kinds[int(rng.integers(len(fc.component_kinds)))]
    steps: list[tuple[str, float]] = []
    out: list[dict[str, Any]] = []
    t_end = t_f
    if kind == "step":
        steps = [(param, loss)]
    elif kind == "deterioration":
        span = max(_u(rng, fc.deterioration_s), 0.01)
        t_end = round(t_f + span, 2)
        out.append({"param": param, "kind": "deterioration", "start_s": t_f,
                    "end_s": t_end, "rate_per_s": _sig(-loss / round(span, 2))})
    elif kind == "pair":
        others = [p for p in fc.params if p != param] or [param]
        second = others[int(rng.integers(len(others)))]
        steps = [(param, loss), (second, _u(rng, fc.loss_pct) / 100.0)]
    else:  # fod: compressor flow capacity and efficiency fall together
        steps = [("comp_flow", loss), ("comp_eff", loss * _u(rng, (0.4, 1.0)))]
    for p, x in steps:
        out.append({"param": p, "kind": "step", "start_s": t_f, "factor": round(1.0 - x, 5)})
    losses = {f["param"]: round(100.0 * (1.0 - f["factor"]), 4) if "factor" in f
              else round(100.0 * loss, 4) for f in out}
    truth = {"kind": kind, "losses_pct": losses, "t_end": t_end,
             "module": module_of(list(losses))}
    return out, truth


def capability(t0_k: float, p0_pa: float, health: dict[str, float]) -> float:
    """A load fraction the engine can carry at this ambient and health (rough, safe side).

    Once the temperature limiters hold it, the power lapses about as delta / theta^2
    (theta = T0/288.15 K, delta = p0/101.325 kPa) and by about twice the mean deterioration.
    Above it the power turbine decays (there is no underspeed load shedding): a control
    limit, not a case for diagnosis.
    """
    theta, delta = t0_k / T_STD_K, p0_pa / P_STD_PA
    det = float(np.mean([abs(v - 1.0) for v in health.values()])) if health else 0.0
    return min(1.0, 0.85 * delta / theta ** 2 * (1.0 - 2.0 * det))


def _load_profile(spec: CampaignSpec, rng: np.random.Generator, top: float) -> dict[str, Any]:
    """Initial load and a number of steps and ramps at random times, within the bounds
    (levels at most ``top``)."""
    ld = spec.load
    frac = round(_u(rng, (min(ld.initial_frac[0], top), min(ld.initial_frac[1], top))), 3)
    n_steps = int(rng.integers(ld.steps[0], ld.steps[1] + 1))
    n_ramps = int(rng.integers(ld.ramps[0], ld.ramps[1] + 1))
    kinds = ["step"] * n_steps + ["ramp"] * n_ramps
    rng.shuffle(kinds)
    changes: list[dict[str, Any]] = []
    t = ld.start_s + _u(rng, (0.0, ld.spacing_s))
    level = frac
    for kind in kinds:
        if t >= spec.duration_s:
            break
        level = _next_level(level, _u(rng, ld.step_frac), ld.min_frac, top, rng)
        c: dict[str, Any] = {"t_s": round(t, 2), "frac": level}
        if kind == "ramp":
            c["ramp_s"] = round(_u(rng, ld.ramp_s), 2)
        changes.append(c)
        t += ld.spacing_s + _u(rng, (0.0, ld.spacing_s))
    return {"initial_frac": frac, "changes": changes}


def _next_level(level: float, size: float, lo: float, hi: float,
                rng: np.random.Generator) -> float:
    """``level`` moved by ``size`` up or down at random, the other way if that leaves [lo, hi]."""
    sign = 1.0 if rng.random() < 0.5 else -1.0
    target = level + sign * size
    if not lo <= target <= hi:
        target = level - sign * size
    return round(min(hi, max(lo, target)), 3)


def _load_move(spec: CampaignSpec, fc: FaultClass, load: dict[str, Any], t_f: float,
               rng: np.random.Generator, top: float) -> None:
    """A load move after a stuck fault (a stuck reading only shows when the engine moves)."""
    t = round(t_f + _u(rng, fc.load_delay_s), 2)
    changes = load["changes"]
    before = [c for c in changes if c["t_s"] <= t]
    level = before[-1]["frac"] if before else load["initial_frac"]
    move = {"t_s": t, "frac": _next_level(level, _u(rng, fc.load_move_frac),
                                          spec.load.min_frac, top, rng)}
    changes.append(move)
    changes.sort(key=lambda c: c["t_s"])


# ------------------------------------------------------------------------- TOML writing


def to_toml(table: dict[str, Any]) -> str:
    """A scenario table as TOML: scalars first, then tables, then arrays of tables."""
    lines: list[str] = []
    scalars = {k: v for k, v in table.items() if not isinstance(v, dict | list)
               or (isinstance(v, list) and not all(isinstance(x, dict) for x in v))}
    for k, v in scalars.items():
        lines.append(f"{k} = {toml_value(v)}")
    for k, v in table.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {toml_value(vv)}" for kk, vv in v.items()]
    for k, v in table.items():
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for item in v:
                lines += ["", f"[[{k}]]"] + [f"{kk} = {toml_value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"
