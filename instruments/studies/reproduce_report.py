"""The written outputs of the seed-2 study (:func:`write_study_outputs`): its summary in Markdown,
the per-seed tables, and the JSON of every case."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from instruments.studies.paper import LEAK_AFTER, LEAK_BEFORE, table2
from instruments.studies.reproduce import (
    CONVENTIONS,
)
from supervisor.coefficients.diagnosis import (
    BIAS,
)


def _summary_md(
    table: dict[str, Any], intake: dict[str, Any] | None, engine: dict[str, Any] | None
) -> str:
    lines = [
        "# Coefficient diagnostics (seed 2): reproduction",
        "",
        "## Table 2 from Table 1",
        "",
        "| vector | ‖E‖ | bias (Dir1) | leak before (Dir2) | leak after (Dir3) | isolated |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, r in table.items():
        p = r["projections"]
        lines.append(
            f"| {name} | {r['norm_E']:.2f} | {p[BIAS]:.2f} | {p[LEAK_BEFORE]:.2f} | "
            f"{p[LEAK_AFTER]:.2f} | {r['isolated']} |"
        )
    if intake:
        pr = intake["probing"]
        cal = intake["calibration"]
        lines += [
            "",
            "## Simulated intake air path",
            "",
            f"Signals of the online chain below: {intake.get('signals', 'engineering')} "
            "(engineering: angle and speed centred, flow in g/s; voltage: V_MAF "
            "against V_TPS, V_RPM, raw, as eq. 16). "
            f"Speed mode: {intake.get('speed_mode', 'absorption')}.",
            "",
            f"Structure found by probing: `{', '.join(pr['structure'])}`; "
            f"model used: `{', '.join(pr['model'])}` (eq. 17: `{', '.join(pr['eq17'])}`).",
            "",
            f"Healthy fit error (RMS): {100 * cal['fit_error']:.2f} %; τ = {cal['tau']:.3f}.",
            "",
            "Batch fit: least squares on the noise-free faulty map (an exact "
            "adaptation), isolated under each signal convention: " + ", ".join(CONVENTIONS) + ".",
            "",
            "| case | ‖E‖ | detected | projections (bias / before / after) | isolated "
            "| isolated, eq. 11 directions | batch fit isolated, per convention "
            "| δ (mean, last 100) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for case, r in intake["cases"].items():
            f = r["final"]
            p = f["projections"]
            batch = " / ".join(_short(r["batch"][c]["isolated"]) for c in CONVENTIONS)
            lines.append(
                f"| {case} | {f['norm_E']:.3f} | {f['detected']} | "
                f"{p[BIAS]:.3f} / {p[LEAK_BEFORE]:.3f} / {p[LEAK_AFTER]:.3f} | "
                f"{f['isolated'] or '–'} | {r['eq11']['isolated'] or '–'} | "
                f"{batch} | {f['delta_mean']:+.4f} |"
            )
        lines += [
            "",
            "Physics at the cycle's points (min … max):",
            "",
            "| case | speed change [rpm] | fuel trim | P_m/P_atm "
            "| leak share of throttle flow (before) | leak / cylinder air (after) "
            "| flow δ vs healthy map | V_MAF δ vs healthy map "
            "| flow δ slope across tps / rpm |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]

        def rng_(v: list[float], k: float = 1.0, fmt: str = ".3f") -> str:
            return f"{k * v[0]:{fmt}} … {k * v[1]:{fmt}}"

        for case, r in intake["cases"].items():
            ph = r["physics"]
            lines.append(
                f"| {case} | {rng_(ph['speed_change_krpm'], 1000.0, '.0f')} | "
                f"{rng_(ph['trim'])} | {rng_(ph['pm_ratio'])} | "
                f"{rng_(ph['leak_before_share'])} | "
                f"{rng_(ph['leak_after_share'])} | {rng_(ph['delta_vs_healthy_map'])} | "
                f"{rng_(ph['delta_v_vs_healthy_map'])} | "
                f"{ph['delta_slope_tps']:+.3f} / {ph['delta_slope_rpm']:+.3f} |"
            )
        for sig, rows in intake.get("seeds", {}).items():
            lines += _seed_table(sig, rows)
    if engine:
        lines += [
            "",
            "## Engine cases",
            "",
            "| case | call | component | signal | δ of signal | models detected |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for case, r in engine["cases"].items():
            d = r["delta"]
            lines.append(
                f"| {case} | {r['call']} | {r['component'] or ''} | "
                f"{r['signal'] or ''} | {'' if d is None else f'{d:+.4f}'} | "
                f"{', '.join(r['detected'])} |"
            )
    return "\n".join(lines) + "\n"



def _counts(calls: list[str | None]) -> str:
    """``bias 3, before 2`` (``–``: not detected)."""
    names = [_short(c) for c in calls]
    return ", ".join(f"{n} {names.count(n)}" for n in dict.fromkeys(names))



def _seed_table(signals: str, rows: dict[str, Any]) -> list[str]:
    """Calls over seeds for one signal convention of the online chain."""
    seeds = list(rows)
    out = [
        "",
        f"Over seeds {', '.join(seeds)} (online chain with {signals} signals; each "
        "seed its own cycle points, noise and calibration; τ "
        + ", ".join(f"{rows[s]['tau']:.3f}" for s in seeds)
        + "):",
        "",
        "| case | detected | isolated (online) | ‖E‖ final (max on the way) "
        "| mean projections bias / before / after | δ (mean, last 100) | "
        + " | ".join(f"batch, {c}" for c in CONVENTIONS)
        + " |",
        "| --- | --- | --- | --- | --- | --- | " + " | ".join("---" for _ in CONVENTIONS) + " |",
    ]
    for case in rows[seeds[0]]["cases"]:
        cs = [rows[s]["cases"][case] for s in seeds]
        ne = [c["norm_E"] for c in cs]
        mx = [c["max_norm_E"] for c in cs]
        dl = [c["delta_mean"] for c in cs]
        pm = {
            k: float(np.mean([c["projections"][k] for c in cs]))
            for k in (BIAS, LEAK_BEFORE, LEAK_AFTER)
        }
        out.append(
            f"| {case} | {sum(c['detected'] for c in cs)}/{len(cs)} | "
            f"{_counts([c['isolated'] for c in cs])} | {min(ne):.2f} … {max(ne):.2f} "
            f"({min(mx):.2f} … {max(mx):.2f}) | {pm[BIAS]:.3f} / {pm[LEAK_BEFORE]:.3f} / "
            f"{pm[LEAK_AFTER]:.3f} | {min(dl):+.3f} … {max(dl):+.3f} | "
            + " | ".join(_counts([c["batch"][k] for c in cs]) for k in CONVENTIONS)
            + " |"
        )
    return out



def _short(path: str | None) -> str:
    return {BIAS: "bias", LEAK_BEFORE: "before", LEAK_AFTER: "after", None: "–"}.get(
        path, str(path)
    )



def write_study_outputs(
    out: Path, intake: dict[str, Any] | None, engine: dict[str, Any] | None = None
) -> list[Path]:
    """PNGs + summary.json + summary.md under ``out``; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    table = table2()
    summary: dict[str, Any] = {"table2": table}
    if intake:
        psd = intake.pop("_psd", [])
        summary["intake"] = intake
        fig, axes = plt.subplots(len(psd), 1, figsize=(8, 2.4 * len(psd)), sharex=True)
        for ax, (label, w, p) in zip(np.atleast_1d(axes), psd, strict=True):
            ax.semilogy(w, np.maximum(p, 1e-12), lw=0.8)
            ax.set_xlim(0, 40)
            ax.set_title(f"MAF PSD: {label}", fontsize=9)
            ax.set_ylabel("PSD")
        np.atleast_1d(axes)[-1].set_xlabel("ω [rad/s]")
        fig.tight_layout()
        files.append(out / "probing_psd.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
        names = intake["probing"]["model"]
        fig, ax = plt.subplots(figsize=(8, 3.5))
        cases = [c for c in intake["cases"] if c != "healthy"]
        width = 0.8 / max(len(cases), 1)
        for i, c in enumerate(cases):
            e = intake["cases"][c]["final"]["E"]
            ax.bar(np.arange(len(names)) + i * width, e, width, label=c)
        ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2, names, rotation=30)
        ax.set_ylabel("E = S(H − F)")
        ax.legend(fontsize=8)
        ax.set_title("Coefficient changes after adaptation", fontsize=9)
        fig.tight_layout()
        files.append(out / "coefficient_changes.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
        # The batch-fit E in the paper's voltage frame, with and without the TPS offset.
        frames = ("voltage", "voltage_tps_0V")
        fig, axes = plt.subplots(len(frames), 1, figsize=(8, 6), sharex=True)
        for ax, conv in zip(axes, frames, strict=True):
            for i, c in enumerate(cases):
                e = intake["cases"][c]["batch"][conv]["E"]
                ax.bar(np.arange(len(names)) + i * width, e, width, label=c)
            ax.set_ylabel("E (batch fit)")
            ax.set_title(f"Exact adaptation, {conv} frame", fontsize=9)
        axes[-1].set_xticks(np.arange(len(names)) + 0.4 - width / 2, names, rotation=30)
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        files.append(out / "coefficient_changes_voltage.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
        fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        for c, per in intake["cases"].items():
            h = per["history"]
            axes[0].plot(h["delta_mean"], label=c)
            axes[1].plot(h["norm_E"], label=c)
        axes[0].set_ylabel("δ (running mean)")
        axes[1].set_ylabel("‖E‖₂")
        axes[1].axhline(intake["calibration"]["tau"], color="k", ls="--", lw=0.8)
        axes[1].set_xlabel("steady point")
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        files.append(out / "delta_over_time.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
        leaks = [c for c in intake["cases"] if c.startswith("leak")]
        if leaks:
            fig, axes = plt.subplots(
                1, len(leaks), figsize=(3.2 * len(leaks), 3.2), sharey=True, squeeze=False
            )
            for ax, c in zip(axes[0], leaks, strict=True):
                pts = intake["cases"][c]["physics"]["points"]
                sc = ax.scatter(pts["tps"], pts["delta"], c=pts["rpm"], s=8, cmap="viridis")
                ax.set_title(c, fontsize=8)
                ax.set_xlabel("tps [rad]")
            axes[0][0].set_ylabel("δ against the healthy map")
            fig.subplots_adjust(bottom=0.17, left=0.08, right=0.86, wspace=0.08)
            fig.colorbar(sc, ax=axes[0].tolist(), label="rpm [krpm]")
            files.append(out / "leak_maps.png")
            fig.savefig(files[-1], dpi=110)
            plt.close(fig)
        before = [c for c in intake["cases"] if c.startswith("leak_before")]
        if before:
            fig, ax = plt.subplots(figsize=(5, 3.5))
            for c in before:
                pts = intake["cases"][c]["physics"]["points"]
                ax.scatter(pts["flow_g_s"], pts["leak_before_share"], s=8, label=c)
            ax.set_xlabel("throttle flow [g/s]")
            ax.set_ylabel("hole's share of the throttle flow")
            ax.set_title("Leak before the throttle: Darcy filter against an orifice", fontsize=9)
            ax.legend(fontsize=8)
            fig.tight_layout()
            files.append(out / "leak_before_share.png")
            fig.savefig(files[-1], dpi=110)
            plt.close(fig)
    if engine:
        summary["engine"] = engine
        fig, ax = plt.subplots(figsize=(8, 3.5))
        cases = list(engine["cases"])
        outs = list(engine["outputs"])
        width = 0.8 / len(outs)
        for i, o in enumerate(outs):
            vals = [engine["cases"][c]["models"][o]["delta_mean"] for c in cases]
            ax.bar(np.arange(len(cases)) + i * width, vals, width, label=o)
        ax.set_xticks(np.arange(len(cases)) + 0.4 - width / 2, cases, rotation=20, fontsize=8)
        ax.set_ylabel("δ per model")
        ax.legend(fontsize=8)
        fig.tight_layout()
        files.append(out / "engine_delta.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    files.append(out / "summary.json")
    files[-1].write_text(json.dumps(summary, indent=1, default=_json_default))
    files.append(out / "summary.md")
    files[-1].write_text(_summary_md(table, summary.get("intake"), engine))
    return files



def _json_default(o: object) -> object:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.floating | np.integer | np.bool_):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
