"""Acceptance campaigns on the in-process rig: fork a running rig, inject, judge.

:func:`fork` deep-copies a rig including the node objects its slots close over (a plain
``copy.deepcopy`` shares closures), so one base run can be continued many times from the
same instant, each with its own fault.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bus.config import read_toml
from bus.messages import Actuator, Event, FaultRequest, Truth
from bus.signals import SIGNALS
from deploy.rig.inprocess import Rig, build_rig
from plant.scenario import Scenario, resolve_scenario_path, scenario_from_table

MANOEUVRE = {"initial_frac": 1.0, "changes": [{"t_s": 11.0, "frac": 0.1},
                                              {"t_s": 19.0, "frac": 1.0}]}
"""Seed 1's block load rejection and acceptance, compressed so that runs stay short; it
starts once the tuner has settled (the thresholds' ``settle_s``)."""


@dataclass
class Tape:
    """The sink: what the judges need from the stream."""

    events: list[Event] = field(default_factory=list)
    actuator: list[Actuator] = field(default_factory=list)
    truth: list[Truth] = field(default_factory=list)
    assignment: list[Any] = field(default_factory=list)

    def __call__(self, key: str, msg: Any) -> None:
        if isinstance(msg, Event):
            self.events.append(msg)
        elif isinstance(msg, Actuator):
            self.actuator.append(msg)
        elif isinstance(msg, Truth):
            self.truth.append(msg)
        elif key.endswith("supervisor/assignment"):
            self.assignment.append(msg)

    def clear(self) -> None:
        for f in dataclasses.fields(self):
            getattr(self, f.name).clear()

    def kinds(self, kind: str, src: str = "supervisor") -> list[Event]:
        return [e for e in self.events if e.kind == kind and e.src == src]


def scenario(seed: int, duration_s: float, health: dict[str, float] | None = None,
             load: dict[str, Any] | None = None, base: str = "no_fault") -> Scenario:
    table = dict(read_toml(resolve_scenario_path(base)))
    table.pop("sensor_faults", None)
    table.update(name=f"campaign_{seed}", seed=seed, duration_s=duration_s,
                 load=load or MANOEUVRE)
    if health:
        table["health"] = health
    return scenario_from_table(table, "campaign")


def make_rig(sc: Scenario) -> tuple[Rig, Tape]:
    tape = Tape()
    return build_rig(sc, with_virtual=True, with_supervisor=True, sink=tape), tape


def fork(rig: Rig) -> tuple[Rig, Tape]:
    """An independent copy of ``rig`` (node state, RNGs) with an empty tape."""
    new = copy.deepcopy(rig)
    tape = new.sink
    assert isinstance(tape, Tape)
    tape.clear()
    return new, tape


def inject(rig: Rig, fault: dict[str, Any]) -> None:
    k = rig.k
    rig.inject(FaultRequest(k=k, t=k / rig.scenario.frame_rate_hz, src="campaign",
                            fault=fault))


@dataclass(frozen=True)
class HardCase:
    signal: str
    channel: int
    pct: float  # signed bias, % of full-load value
    fork_t: float


def hard_case_result(base: Rig, case: HardCase, frames: int, ref: Tape | None) -> dict[str, Any]:
    """Inject one hard bias into a fork of ``base`` and judge the response."""
    rig, tape = fork(base)
    active = base.assignment.active_lane if base.assignment else "A"
    inject(rig, {"signal": case.signal, "kind": "bias", "channel": str(case.channel),
                 "value_pct": case.pct})
    for _ in range(frames):
        rig.step()
    onset = next(e.k for e in tape.events if e.kind == "fault_injected")
    iso = tape.kinds("fault_isolated")
    isolated = [(e.detail["signal"], e.detail["channel"], e.detail["state"]) for e in iso]
    out: dict[str, Any] = {"case": dataclasses.asdict(case), "onset": onset,
                           "isolated": isolated,
                           "right": isolated == [(case.signal, case.channel, "hard")],
                           "active": active}
    own = {"A": 1, "B": 2}[active]
    if case.channel == own:
        other = "B" if active == "A" else "A"
        switch = next((a for a in tape.actuator if a.lane == other), None)
        out["switch_k"] = None if switch is None else switch.k
        if switch is not None:
            wf = {a.k: a.wf_demand for a in tape.actuator}
            k = switch.k
            out["switch_s"] = (k - onset) / rig.scenario.frame_rate_hz
            out["fuel_step"] = abs(wf[k] - wf[k - 1]) if k - 1 in wf else None
            # The new lane's first command against the last command computed before the
            # fault (the actuator at the onset frame applies the command of frame onset-1):
            # whatever the faulty lane did in between is undone, not added to.
            out["fuel_vs_prefault"] = abs(wf[k] - wf[onset]) if onset in wf else None
            # ... and against the same fork without the fault at the same frame: the fuel
            # step the fault and the switch caused, the manoeuvre's own motion taken out.
            if ref is not None:
                wf_ref = {a.k: a.wf_demand for a in ref.actuator}
                out["fuel_vs_ref"] = abs(wf[k] - wf_ref[k]) if k in wf_ref else None
                # The fault-free fork's own frame-to-frame step there: the manoeuvre's motion
                # (a fast rejection or acceleration moves the fuel by more than 0.5 %/frame).
                out["fuel_step_ref"] = (abs(wf_ref[k] - wf_ref[k - 1])
                                        if k in wf_ref and k - 1 in wf_ref else None)
    npt = np.array([t.values["npt"] for t in tape.truth])
    out["npt_min"], out["npt_max"] = float(npt.min()), float(npt.max())
    if ref is not None:
        npt_ref = np.array([t.values["npt"] for t in ref.truth])
        n = min(len(npt), len(npt_ref))
        out["npt_dev"] = float(np.max(np.abs(npt[:n] - npt_ref[:n])))
    return out


def hard_campaign(seed: int, n_forks: int, cases_per_fork: int, frames: int = 60,
                  duration_s: float = 25.0) -> dict[str, Any]:
    """One base manoeuvre; forks at random instants (half of them inside transients)."""
    rng = np.random.default_rng(seed)
    sc = scenario(seed, duration_s)
    base, _ = make_rig(sc)
    rate = sc.frame_rate_hz
    changes = [c["t_s"] for c in MANOEUVRE["changes"]]
    times = sorted(
        [float(rng.uniform(10.5, duration_s - 1.0)) for _ in range(n_forks - n_forks // 2)]
        + [float(rng.choice(changes) + rng.uniform(0.0, 2.0)) for _ in range(n_forks // 2)])
    results = []
    full_load = dict(base.plant.full_load)
    for t_fork in times:
        while base.k < round(t_fork * rate):
            base.step()
        ref_rig, ref = fork(base)
        for _ in range(frames):
            ref_rig.step()
        for _ in range(cases_per_fork):
            case = HardCase(signal=str(rng.choice(SIGNALS)), channel=int(rng.integers(1, 3)),
                            pct=float(rng.uniform(5.0, 15.0) * rng.choice([-1.0, 1.0])),
                            fork_t=base.k / rate)
            results.append(hard_case_result(base, case, frames, ref))
    return {"seed": seed, "results": results, "full_load": full_load}


def fuel_step_summary(results: list[dict[str, Any]], wf_full_kgps: float,
                      limit_frac: float = 0.005) -> dict[str, Any]:
    """The fuel step at the switches of a hard campaign, both ways it is measured.

    ``raw``: the frame-to-frame change of the applied demand at the frame the plant first
    applies the new lane's command; ``excess``: that change beyond the fault-free fork's own
    change at the same frame (the manoeuvre's motion); ``vs_ref``: the distance of the new
    lane's first command to the fault-free fork's applied demand. Fractions of full-load fuel.
    """
    sw = [r for r in results if r.get("fuel_step") is not None]
    raw = [r["fuel_step"] / wf_full_kgps for r in sw]
    own = [(r.get("fuel_step_ref") or 0.0) / wf_full_kgps for r in sw]
    excess = [max(0.0, x - o) for x, o in zip(raw, own, strict=True)]
    vs_ref = [r["fuel_vs_ref"] / wf_full_kgps for r in sw if r.get("fuel_vs_ref") is not None]
    return {"switches": len(sw),
            "raw_max": max(raw, default=0.0), "raw_over": sum(x > limit_frac for x in raw),
            "raw_over_own_motion": sum(x > limit_frac and o > limit_frac
                                       for x, o in zip(raw, own, strict=True)),
            "excess_max": max(excess, default=0.0),
            "vs_ref_max": max(vs_ref, default=0.0),
            "npt_dev_max_rpm": max((r["npt_dev"] for r in sw if "npt_dev" in r), default=0.0)}


def no_fault_run(seed: int, duration_s: float = 23.0) -> dict[str, Any]:
    """A fault-free manoeuvre on an engine deteriorated by a seed-dependent amount."""
    rng = np.random.default_rng(10_000 + seed)
    d = float(rng.uniform(0.0, 0.015))
    health = {"comp_eff": 1 - d, "comp_flow": 1 - 0.8 * d, "ct_eff": 1 - 0.6 * d,
              "ct_flow": 1 + 0.5 * d, "comb_eff": 1.0, "pt_eff": 1 - d}
    sc = scenario(seed, duration_s, health=health)
    rig, tape = make_rig(sc)
    rig.run()
    return {"seed": seed, "deterioration": d,
            "isolated": [(e.k, e.detail) for e in tape.kinds("fault_isolated")],
            "switched": [(e.k, e.detail) for e in tape.kinds("lane_switched")],
            "lane_faults": [(e.k, e.detail) for e in tape.kinds("lane_fault")],
            "confirmed": [(e.k, e.detail) for e in tape.kinds("fault_confirmed")],
            "modes": sorted({a.mode for a in tape.assignment})}


def run_file_scenario(name: str, duration_s: float | None = None) -> Tape:
    table = dict(read_toml(resolve_scenario_path(name)))
    sc = scenario_from_table(table, name)
    if duration_s is not None:
        sc = sc.with_duration(duration_s)
    rig, tape = make_rig(sc)
    rig.run()
    return tape
