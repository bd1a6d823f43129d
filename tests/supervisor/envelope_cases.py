"""Random cases across the operating envelope for diagnosis tests (a test helper).

Each case is a plain scenario table (ambient t0/p0, a deteriorated engine, a load schedule
with steps and ramps, sensor faults), run in process with the virtual sensor and the
supervisor, then scored: false alarms, isolations right or wrong, silent confirmations.

Kinds of case (:func:`make_case`):

- ``fault_free``: :func:`envelope_case`: t0 240-320 K, p0 85-105 kPa, load 10-100 % with
  steps and ramps (at most what the engine can carry there,
  :func:`instruments.campaign.generate.capability`), each tracked health parameter 0-4 % worse
  than new (combustion efficiency 0-1 %, as in the campaign specs and the calibration);
- ``soft``: the same plus a bias of 1.3-2.5 x tau_min * sigma_a on one channel of texh, ngg
  or t3;
- ``sequence``: a texh bias on channel 1, then one on channel 2 a few seconds later;
- ``hot_day``: fault-free, t0 about 313 K, p0 about 91 kPa, 2.5 % deteriorated, a load step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bus.messages import Event
from deploy.rig.inprocess import run_scenario
from instruments.campaign.generate import capability
from plant.scenario import Scenario, scenario_from_table
from supervisor.config import Thresholds, load_thresholds

SETTLE_S = 12.0
"""Load moves and faults start after this: the virtual estimate is ready and settled."""

SOFT_SIGNALS = ("texh", "ngg", "t3")

DETERIORATION_SIGN = {"comp_eff": -1.0, "comp_flow": -1.0, "ct_eff": -1.0, "ct_flow": 1.0,
                      "comb_eff": -1.0, "pt_eff": -1.0}
"""Direction in which each health parameter deteriorates (an eroded turbine passes more)."""


@dataclass(frozen=True)
class Envelope:
    """Where the cases are drawn from: ambient ``t0_k`` [K] and ``p0_pa`` [Pa], load
    ``load_frac`` (fractions of rated power, capped by ``capability``), ``deterioration``
    (largest loss per tracked health parameter, fraction; combustion efficiency at most
    ``comb_eff_loss``, as in the campaign specs); load moves start at ``start_s``
    and come every 5-10 s, steps of at most ``step_frac``, ramps of 2-8 s."""

    t0_k: tuple[float, float] = (240.0, 320.0)
    p0_pa: tuple[float, float] = (85_000.0, 105_000.0)
    load_frac: tuple[float, float] = (0.1, 1.0)
    deterioration: float = 0.04
    comb_eff_loss: float = 0.01
    step_frac: float = 0.3
    start_s: float = 12.0


def envelope_load(rng: np.random.Generator, env: Envelope, duration_s: float, top: float,
                  moves: int = 3) -> dict[str, Any]:
    """A load schedule of ``env``: a random level, then steps and ramps up to ``top``."""
    lo = env.load_frac[0]
    top = max(lo + 0.05, min(env.load_frac[1], top))
    frac = initial = float(rng.uniform(lo, top))
    changes = []
    t = env.start_s + float(rng.uniform(0.0, 2.0))
    for _ in range(moves):
        if t > duration_s - 4.0:
            break
        frac = float(rng.uniform(max(lo, frac - env.step_frac), min(top, frac + env.step_frac)))
        ch: dict[str, Any] = {"t_s": round(t, 2), "frac": round(frac, 3)}
        if rng.random() < 0.5:
            ch["ramp_s"] = round(float(rng.uniform(2.0, 8.0)), 2)
        changes.append(ch)
        t += float(rng.uniform(5.0, 10.0)) + ch.get("ramp_s", 0.0)
    return {"initial_frac": round(initial, 3), "changes": changes}


def envelope_case(rng: np.random.Generator, env: Envelope, duration_s: float) -> dict[str, Any]:
    """The ambient, health and load tables of one random fault-free case of ``env``."""
    t0 = float(rng.uniform(*env.t0_k))
    p0 = float(rng.uniform(*env.p0_pa))
    health = {p: round(1.0 + s * float(rng.uniform(
        0.0, env.comb_eff_loss if p == "comb_eff" else env.deterioration)), 4)
        for p, s in DETERIORATION_SIGN.items()}
    return {"ambient": {"t0_k": t0, "p0_pa": p0}, "health": health,
            "load": envelope_load(rng, env, duration_s, capability(t0, p0, health))}
KINDS = ("fault_free", "soft", "sequence", "hot_day")


@dataclass(frozen=True)
class Case:
    name: str
    kind: str
    table: dict[str, Any]
    faults: tuple[dict[str, Any], ...] = ()  # what was injected (signal, channel, start_s)
    meta: dict[str, Any] = field(default_factory=dict)

    def scenario(self) -> Scenario:
        return scenario_from_table(self.table, self.name)


def _table(name: str, seed: int, duration_s: float, t0: float, p0: float,
           health: dict[str, float], load: dict[str, Any],
           faults: list[dict[str, Any]]) -> dict[str, Any]:
    return {"name": name, "description": "envelope case", "duration_s": duration_s,
            "frame_rate_hz": 100.0, "seed": seed,
            "ambient": {"t0_k": t0, "p0_pa": p0}, "health": health, "load": load,
            "sensor_faults": faults}


def soft_bias(th: Thresholds, signal: str, factor: float) -> float:
    """A bias of ``factor`` x tau_min * sigma_a of ``signal``, in its unit."""
    s = th.signals[signal]
    return factor * s.tau_min * s.sigma_a


def make_case(kind: str, seed: int, th: Thresholds | None = None,
              duration_s: float = 30.0) -> Case:
    """One random case of ``kind`` (see the module docstring); same seed, same case."""
    th = th or load_thresholds()
    rng = np.random.default_rng([13, seed, KINDS.index(kind) if kind in KINDS else 99])
    name = f"envelope_{kind}_{seed}"
    if kind == "hot_day":
        t0, p0 = float(rng.uniform(308.0, 318.0)), float(rng.uniform(90_000.0, 92_000.0))
        health = {p: round(1.0 + 0.025 * s, 4) for p, s in DETERIORATION_SIGN.items()}
        top = capability(t0, p0, health)
        low = float(rng.uniform(0.2, top - 0.2))
        load = {"initial_frac": round(low, 3),
                "changes": [{"t_s": SETTLE_S + 3.0, "frac": round(min(top, low + 0.3), 3)}]}
        return Case(name, kind, _table(name, seed, duration_s, t0, p0, health, load, []))
    drawn = envelope_case(rng, Envelope(start_s=SETTLE_S), duration_s)
    t0, p0 = drawn["ambient"]["t0_k"], drawn["ambient"]["p0_pa"]
    health, load = drawn["health"], drawn["load"]
    faults: list[dict[str, Any]] = []
    meta: dict[str, Any] = {}
    if kind == "soft":
        signal = str(rng.choice(SOFT_SIGNALS))
        factor = float(rng.uniform(1.3, 2.5))
        value = soft_bias(th, signal, factor) * float(rng.choice([-1.0, 1.0]))
        faults.append({"signal": signal, "channel": int(rng.integers(1, 3)), "kind": "bias",
                       "start_s": round(SETTLE_S + float(rng.uniform(2.0, 8.0)), 2),
                       "value": value})
        meta["factor"] = factor
    elif kind == "sequence":
        start = SETTLE_S + float(rng.uniform(2.0, 5.0))
        for ch, t in ((1, start), (2, start + float(rng.uniform(3.0, 8.0)))):
            pct = float(rng.uniform(1.0, 5.0)) * float(rng.choice([-1.0, 1.0]))
            faults.append({"signal": "texh", "channel": ch, "kind": "bias",
                           "start_s": round(t, 2), "value_pct": pct})
    elif kind != "fault_free":
        raise ValueError(f"unknown case kind {kind!r}")
    meta.update(t0_k=t0, p0_pa=p0)
    return Case(name, kind, _table(name, seed, duration_s, t0, p0, health, load, faults),
                tuple(faults), meta)


@dataclass
class _Sink:
    events: list[Event] = field(default_factory=list)
    modes: set[str] = field(default_factory=set)
    last_diag: Any = None

    def __call__(self, key: str, msg: Any) -> None:
        if isinstance(msg, Event):
            self.events.append(msg)
        elif key.endswith("supervisor/assignment"):
            self.modes.add(msg.mode)
        elif key.endswith("supervisor/diagnosis"):
            self.last_diag = msg


def run_case(case: Case) -> dict[str, Any]:
    """Run ``case`` in process (virtual sensor and supervisor on) and score it."""
    sink = _Sink()
    run_scenario(case.scenario(), sink, with_virtual=True, with_supervisor=True)
    sup = [e for e in sink.events if e.src == "supervisor"]
    iso = [(e.k, e.detail["signal"], e.detail["channel"], e.detail["state"],
            e.detail["reason"]) for e in sup if e.kind == "fault_isolated"]
    out: dict[str, Any] = {
        "name": case.name, "kind": case.kind, "meta": case.meta,
        "isolated": iso,
        "confirmed": [(e.k, e.detail["signal"], e.detail["by"]) for e in sup
                      if e.kind == "fault_confirmed"],
        "unresolved": [(e.k, e.detail["signal"]) for e in sup
                       if e.kind == "crosscheck_unresolved"],
        "common_mode": [i for i in iso if i[4] == "common_mode"],
        "switched": [e.k for e in sup if e.kind == "lane_switched"],
        "coefficient_calls": [e.detail["call"] for e in sup if e.kind == "coefficient_call"],
        "envelope_events": [e.detail for e in sup if e.kind == "outside_envelope"],
        "modes": sorted(sink.modes),
    }
    out.update(score(case, out))
    return out


def score(case: Case, res: dict[str, Any]) -> dict[str, Any]:
    """False alarms, right and wrong isolations, silent confirmations of one run."""
    rate = float(case.table["frame_rate_hz"])
    faulty = {(f["signal"], f["channel"]) for f in case.faults}
    wrong = [i for i in res["isolated"] if (i[1], i[2]) not in faulty]
    right = {}
    for f in case.faults:
        onset = round(f["start_s"] * rate)
        hit = [i for i in res["isolated"] if (i[1], i[2]) == (f["signal"], f["channel"])
               and i[0] >= onset]
        right[f"{f['signal']}/{f['channel']}"] = (hit[0][0] - onset) / rate if hit else None
    said = {s for _, s, *_ in res["isolated"]} | {s for _, s in res["unresolved"]}
    silent = [c for c in res["confirmed"] if c[1] not in said]
    return {"false_alarm": bool(wrong) and not faulty, "wrong": wrong,
            "latency_s": right, "silent": silent}


def campaign(counts: dict[str, int], base_seed: int = 0, workers: int = 2,
             duration_s: float = 30.0) -> list[dict[str, Any]]:
    """``counts[kind]`` cases of each kind, run on ``workers`` processes."""
    from concurrent.futures import ProcessPoolExecutor

    th = load_thresholds()
    cases = [make_case(kind, base_seed + i, th, duration_s)
             for kind, n in counts.items() for i in range(n)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(run_case, cases))


def tally(results: list[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """Counts per kind: runs, false alarms, common-mode declarations, wrong isolations,
    faults isolated within 3 s, silent confirmations, coefficient sensor_bias/both calls."""
    out: dict[str, dict[str, int]] = {}
    for r in results:
        t = out.setdefault(r["kind"], dict.fromkeys(
            ("runs", "false_alarm", "common_mode", "wrong", "faults", "isolated_3s",
             "isolated", "silent", "coef_bias", "coef_both", "outside_events"), 0))
        t["runs"] += 1
        t["false_alarm"] += r["false_alarm"]
        t["common_mode"] += bool(r["common_mode"])
        t["wrong"] += bool(r["wrong"])
        t["silent"] += bool(r["silent"])
        for lat in r["latency_s"].values():
            t["faults"] += 1
            t["isolated"] += lat is not None
            t["isolated_3s"] += lat is not None and lat <= 3.0
        calls = r["coefficient_calls"]
        t["coef_bias"] += any(c.startswith("sensor_bias") for c in calls)
        t["coef_both"] += "both" in calls
        t["outside_events"] += bool(r["envelope_events"])
    return out
