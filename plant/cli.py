"""``duallane engine``: the engine model's design point and steady operating line."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence

from bus.config import load_dataclass, read_toml
from bus.errors import UserError
from plant.engine import Ambient, EngineModel, EngineParams, Health, OperatingPoint


def configure(parser: argparse.ArgumentParser) -> None:
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--design-point", action="store_true",
                      help="print the design point and the derived sizing")
    what.add_argument("--operating-line", action="store_true",
                      help="print the steady operating line from idle (0 %% load at rated "
                           "PT speed) to full load")
    what.add_argument("--timing", action="store_true",
                      help="time step/derivatives/outputs/trim with timeit (per call)")
    parser.add_argument("--markdown", action="store_true", help="print Markdown tables")
    parser.add_argument("--points", type=int, default=10,
                        help="number of loads on the operating line (default 10)")
    parser.add_argument("--params", metavar="TOML", default=None,
                        help="EngineParams from a TOML file (top level or an [engine] table)")
    parser.add_argument("--t0-k", type=float, default=Ambient().t0_k,
                        help="ambient temperature [K] (default ISO 288.15)")
    parser.add_argument("--p0-pa", type=float, default=Ambient().p0_pa,
                        help="ambient pressure [Pa] (default 101325)")
    parser.add_argument("--npt-rpm", type=float, default=None,
                        help="power-turbine speed [rpm] (default rated)")
    parser.add_argument("--health", metavar="NAME=VALUE,...", default="",
                        help="health multipliers, e.g. comp_eff=0.98,ct_flow=1.01")


def _params(path: str | None) -> EngineParams:
    if path is None:
        return EngineParams()
    table = read_toml(path)
    prefix = ""
    if isinstance(table.get("engine"), dict):
        table, prefix = table["engine"], "engine"
    return load_dataclass(EngineParams, table, path, prefix=prefix)


def _health(text: str) -> Health:
    values: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, sep, value = item.partition("=")
        if not sep:
            raise UserError(f"--health: expected NAME=VALUE, got {item!r}")
        try:
            values[name.strip()] = float(value)
        except ValueError:
            raise UserError(f"--health: {name.strip()}: expected a number, got {value!r}") \
                from None
    try:
        return Health.from_mapping(values)
    except ValueError as exc:
        raise UserError(f"--health: {exc}") from None


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], markdown: bool) -> str:
    if markdown:
        lines = ["| " + " | ".join(header) + " |",
                 "|" + "|".join(" ---: " for _ in header) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def _pct6(frac: float) -> str:
    """A fraction as % with 6 decimals, without solver noise or a '-0.000000'."""
    pct = 100.0 * frac
    return f"{pct if abs(pct) >= 5e-7 else 0.0:.6f}"


def operating_line(model: EngineModel, ambient: Ambient, health: Health,
                   npt_rpm: float | None, points: int) -> list[OperatingPoint]:
    """Steady states at ``points`` loads evenly spaced from 0 to rated power."""
    rated = model.params.rated_power_w
    return [model.trim(rated * i / (points - 1), ambient, health, npt_rpm)
            for i in range(points)]


def _operating_line_text(model: EngineModel, ops: Sequence[OperatingPoint],
                         markdown: bool) -> str:
    p = model.params
    header = ("load %", "load MW", "Ngg rpm", "Npt rpm", "Wf kg/s", "W_air kg/s", "PR",
              "PR surge", "SM %", "T3 K", "T4 K", "T45 K", "Texh K", "P3 kPa", "pe MW",
              "eta_th %", "GG bal. %", "PT bal. %")
    rows = []
    for op in ops:
        o = op.outputs
        gg, pt = model.shaft_power_errors(o)
        eta = o["pe"] / (op.wf_kgps * p.fuel_lhv_j_per_kg) if op.wf_kgps > 0 else math.nan
        rows.append((
            f"{100 * op.load_w / p.rated_power_w:.1f}", f"{op.load_w / 1e6:.2f}",
            f"{o['ngg']:.0f}", f"{o['npt']:.0f}", f"{op.wf_kgps:.4f}", f"{o['w_air']:.2f}",
            f"{o['pr']:.2f}", f"{o['pr_surge']:.2f}", f"{o['surge_margin_pct']:.1f}",
            f"{o['t3']:.1f}", f"{o['t4']:.1f}", f"{o['t45']:.1f}",
            f"{o['texh']:.1f}", f"{o['p3'] / 1e3:.1f}", f"{o['pe'] / 1e6:.3f}",
            f"{100 * eta:.2f}", _pct6(gg), _pct6(pt),
        ))
    return _table(header, rows, markdown)


def _design_point_text(model: EngineModel, markdown: bool) -> str:
    p, s = model.params, model.sizing
    op = model.trim(p.rated_power_w)
    o = op.outputs
    eta = o["pe"] / (op.wf_kgps * p.fuel_lhv_j_per_kg)
    rows = [
        ("ambient", "ISO 288.15 K, 101325 Pa", ""),
        ("rated electrical power", f"{p.rated_power_w / 1e6:.2f}", "MW"),
        ("PT shaft power", f"{o['pw_pt'] / 1e6:.2f}", "MW"),
        ("fuel flow (natural gas)", f"{op.wf_kgps:.4f}", "kg/s"),
        ("fuel LHV", f"{p.fuel_lhv_j_per_kg / 1e6:.1f}", "MJ/kg"),
        ("thermal efficiency (electrical)", f"{100 * eta:.2f}", "%"),
        ("heat rate", f"{3.6e6 / eta / 1e3:.0f}", "kJ/kWh"),
        ("air flow", f"{o['w_air']:.2f}", "kg/s"),
        ("fuel-air ratio", f"{o['far']:.5f}", "-"),
        ("compressor pressure ratio", f"{o['pr']:.2f}", "-"),
        ("surge line pressure ratio (design flow)", f"{o['pr_surge']:.2f}", "-"),
        ("surge margin (PR_surge - PR) / PR", f"{o['surge_margin_pct']:.1f}", "%"),
        ("Ngg (design)", f"{o['ngg']:.0f}", "rpm"),
        ("Npt (rated)", f"{o['npt']:.0f}", "rpm"),
        ("p3 (CDP)", f"{o['p3'] / 1e3:.1f}", "kPa"),
        ("p45 (PT inlet)", f"{o['p45'] / 1e3:.1f}", "kPa"),
        ("T3 (CDT)", f"{o['t3']:.1f}", "K"),
        ("T4 (turbine inlet)", f"{o['t4']:.1f}", "K"),
        ("T45 (PT inlet)", f"{o['t45']:.1f}", "K"),
        ("Texh (PT exit)", f"{o['texh']:.1f}", "K"),
        ("compressor / CT / PT efficiency",
         f"{o['eta_comp']:.3f} / {o['eta_ct']:.3f} / {o['eta_pt']:.3f}", "-"),
        ("compressor power", f"{o['pw_comp'] / 1e6:.2f}", "MW"),
        ("CT flow capacity K_ct", f"{s.k_ct:.5e}", "kg K^0.5/(s Pa)"),
        ("PT flow capacity K_pt", f"{s.k_pt:.5e}", "kg K^0.5/(s Pa)"),
        ("GG spool inertia", f"{p.j_gg_kgm2:.1f}", "kg m^2"),
        ("PT train inertia (at PT speed)", f"{s.j_pt_kgm2:.1f}", "kg m^2"),
        ("PT train inertia constant H", f"{p.h_pt_train_s:.2f}", "s"),
        ("lean blow-out fuel-air ratio", f"{p.far_lbo:.4f}", "-"),
    ]
    return _table(("quantity", "value", "unit"), rows, markdown)


def timing(model: EngineModel, repeat: int = 5, number: int = 2000) -> dict[str, float]:
    """Best-of-``repeat`` CPU time per call [s] of the hot-path methods at 80 % load, 100 Hz.

    CPU time (``time.process_time``) rather than wall time, so a busy machine inflates the
    numbers less (it still does: caches and frequency are shared).
    """
    import time
    import timeit

    op = model.trim(0.8 * model.params.rated_power_w)
    amb, h = Ambient(), Health()
    x, wf, load = op.x, op.wf_kgps, op.load_w
    calls = {
        "step (dt 10 ms)": lambda: model.step(x, wf, load, amb, h, 0.01),
        "derivatives": lambda: model.derivatives(x, wf, load, amb, h),
        "outputs": lambda: model.outputs(x, wf, load, amb, h),
    }
    clock = time.process_time
    result = {name: min(timeit.repeat(f, repeat=repeat, number=number, timer=clock)) / number
              for name, f in calls.items()}
    result["trim (80 % load)"] = min(timeit.repeat(
        lambda: model.trim(0.8 * model.params.rated_power_w), repeat=3, number=5,
        timer=clock)) / 5
    return result


def main(args: argparse.Namespace) -> int:
    if args.points < 2 or args.points > 200:
        raise UserError(f"--points: expected 2..200, got {args.points}")
    for name, value in (("--t0-k", args.t0_k), ("--p0-pa", args.p0_pa)):
        if not math.isfinite(value):
            raise UserError(f"{name}: expected a finite number, got {value}")
    try:
        ambient = Ambient(t0_k=args.t0_k, p0_pa=args.p0_pa)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    health = _health(args.health)
    model = EngineModel(_params(args.params))
    if args.design_point:
        print(_design_point_text(model, args.markdown))
    elif args.timing:
        rows = [(name, f"{1e6 * t:.1f}") for name, t in timing(model).items()]
        print(_table(("call", "CPU us per call (best of 5)"), rows, args.markdown))
    else:
        ops = operating_line(model, ambient, health, args.npt_rpm, args.points)
        print(_operating_line_text(model, ops, args.markdown))
    return 0
