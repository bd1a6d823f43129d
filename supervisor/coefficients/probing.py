"""System probing: which regressors a steady-state model needs (seed 2, §2.1.1, eqs. 3–4).

Each input is excited with a sinusoid ``u_i = U0_i + U_i sin(ω_i t)`` at its own frequency
(no frequency an integer multiple of another), first alone with the other inputs held, then all
together. By eq. 4 a regressor ``u1^a u2^b`` puts power at ``|k ω1 + l ω2|`` with
``k ∈ {-a, -a+2, …, a}``, ``l ∈ {-b, …, b}``; its highest combinations ``a ω1 ± b ω2`` are its
signature. A regressor is kept when its signature peak stands ``snr_db`` above the PSD noise
floor and within ``range_db`` of the strongest peak. The search is recursive: the model is
fitted, and regressors whose signature still stands out in the residual PSD are added.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from bus.errors import UserError
from supervisor.coefficients.model import Powers, Structure, regressor_name

Simulator = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]
"""``simulate(t [s], u (n, r)) -> y (n,)``: the system's response to an input history."""


@dataclass(frozen=True)
class ProbingConfig:
    """Excitation and peak-picking settings.

    - ``offsets``, ``amplitudes``: operating point and sinusoid amplitude of each input.
    - ``omegas_rad_s``: excitation frequencies [rad/s] (paper: 10 throttle, 6 speed).
    - ``duration_s``, ``settle_s``, ``fs_hz``: record length kept for the PSD, initial part
      dropped (transient), sample rate.
    - ``max_power``: highest power of one input considered; ``max_cross``: highest total
      degree of a cross-product regressor.
    - ``snr_db``: a peak must stand this far above the noise floor (median PSD away from
      candidate lines); ``range_db``: and within this of the strongest line.
    - ``noise_sd``: white measurement noise added to the output (same units).
    - ``max_rounds``: recursive refinement rounds on the residual.
    """

    offsets: tuple[float, ...]
    amplitudes: tuple[float, ...]
    omegas_rad_s: tuple[float, ...]
    duration_s: float = 200.0
    settle_s: float = 5.0
    fs_hz: float = 50.0
    max_power: int = 3
    max_cross: int = 3
    snr_db: float = 15.0
    range_db: float = 45.0
    noise_sd: float = 0.0
    max_rounds: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        r = len(self.offsets)
        if not (len(self.amplitudes) == r == len(self.omegas_rad_s)) or r == 0:
            raise ValueError("offsets, amplitudes and omegas_rad_s need one entry per input")
        w = self.omegas_rad_s
        for i, j in itertools.permutations(range(r), 2):
            ratio = w[i] / w[j]
            if w[i] <= 0 or abs(ratio - round(ratio)) < 1e-9:
                raise ValueError(f"ω{i + 1} = {w[i]} must be positive, not a multiple of ω{j + 1}")
        if self.fs_hz <= 2 * self.max_power * max(w) / (2 * np.pi) * 2:
            raise ValueError("fs_hz too low for the harmonics of interest")


@dataclass
class Peak:
    regressor: str
    freq_rad_s: float
    level_db: float
    above_floor_db: float
    below_max_db: float
    kept: bool
    ambiguous: bool = False


@dataclass
class ProbeRun:
    """One excitation experiment and its output PSD."""

    label: str
    active: tuple[bool, ...]
    omega: NDArray[np.float64]  # rad/s
    psd: NDArray[np.float64]
    floor_db: float
    peaks: list[Peak] = field(default_factory=list)


@dataclass
class ProbingResult:
    structure: Structure
    runs: list[ProbeRun]
    rounds: list[list[str]]  # regressors added in each refinement round
    notes: list[str]


def signature(powers: Powers, omegas: Sequence[float]) -> list[float]:
    """Highest-order frequencies ``|Σ ±p_i ω_i|`` of a regressor (eq. 4), first sign fixed."""
    nz = [(p, w) for p, w in zip(powers, omegas, strict=True) if p > 0]
    if not nz:
        return [0.0]
    out = set()
    for signs in itertools.product((1, -1), repeat=len(nz) - 1):
        f = nz[0][0] * nz[0][1] + sum(s * p * w for s, (p, w) in zip(signs, nz[1:], strict=True))
        out.add(round(abs(f), 9))
    return sorted(out)


def all_lines(powers: Powers, omegas: Sequence[float]) -> set[float]:
    """Every frequency a regressor contributes about a zero offset (eq. 4)."""
    ranges = [range(-p, p + 1, 2) if p > 0 else (0,) for p in powers]
    return {round(abs(sum(k * w for k, w in zip(ks, omegas, strict=True))), 9)
            for ks in itertools.product(*ranges)}


def candidates(n_inputs: int, max_power: int, max_cross: int) -> list[Powers]:
    """Single-input powers up to ``max_power`` and cross products up to total ``max_cross``."""
    out: list[Powers] = []
    for i in range(n_inputs):
        for p in range(1, max_power + 1):
            out.append(tuple(p if j == i else 0 for j in range(n_inputs)))
    for powers in itertools.product(range(max_power + 1), repeat=n_inputs):
        if sum(1 for p in powers if p > 0) >= 2 and sum(powers) <= max_cross:
            out.append(tuple(powers))
    return out


def output_psd(y: NDArray[np.float64], fs_hz: float) -> tuple[NDArray, NDArray]:
    """PSD of the output (Hann-windowed periodogram, mean removed); ω in rad/s."""
    f, pxx = signal.periodogram(y - np.mean(y), fs=fs_hz, window="hann", scaling="density")
    return 2 * np.pi * f, pxx


def _line_level(omega: NDArray, pxx: NDArray, w0: float, half_width: float) -> float:
    sel = np.abs(omega - w0) <= half_width
    return float(pxx[sel].max()) if np.any(sel) else 0.0


def _analyse(
    label: str,
    active: tuple[bool, ...],
    omega: NDArray,
    pxx: NDArray,
    cands: list[Powers],
    inputs: Sequence[str],
    cfg: ProbingConfig,
    ref_db: float | None = None,
) -> ProbeRun:
    """Peak table of one PSD for the candidate regressors the active inputs can reveal."""
    omegas = cfg.omegas_rad_s
    dw = omega[1] - omega[0]
    half = 3 * dw
    # The floor: median PSD away from every line any candidate could produce.
    lines = set().union(*(all_lines(p, omegas) for p in cands)) if cands else set()
    mask = (omega > 4 * dw) & (omega < 0.9 * omega[-1])
    for w in lines:
        mask &= np.abs(omega - w) > 6 * dw
    floor = float(np.median(pxx[mask])) if np.any(mask) else float(np.median(pxx))
    floor = max(floor, np.finfo(float).tiny)
    floor_db = 10 * np.log10(floor)
    visible = [p for p in cands if all(a or q == 0 for a, q in zip(active, p, strict=True))]
    sigs = {p: signature(p, omegas) for p in visible}
    levels = {}
    for p in visible:
        levels[p] = [(w, _line_level(omega, pxx, w, half)) for w in sigs[p]]
    strongest = max((lv for v in levels.values() for _, lv in v), default=floor)
    top_db = ref_db if ref_db is not None else 10 * np.log10(max(strongest, floor))
    run = ProbeRun(label, active, omega, pxx, floor_db)
    for p in visible:
        # A signature line shared with another visible candidate cannot name this one.
        others = set().union(*(set(sigs[q]) for q in visible if q != p))
        own = [(w, lv) for w, lv in levels[p] if round(w, 9) not in others]
        ambiguous = not own
        w, lv = max(own or levels[p], key=lambda t: t[1])
        db = 10 * np.log10(max(lv, np.finfo(float).tiny))
        kept = (not ambiguous) and db - floor_db >= cfg.snr_db and top_db - db <= cfg.range_db
        run.peaks.append(
            Peak(regressor_name(p, inputs), w, db, db - floor_db, top_db - db, kept, ambiguous)
        )
    return run


def probe(
    simulate: Simulator, inputs: Sequence[str], cfg: ProbingConfig,
    scales: Sequence[float] = (), offsets: Sequence[float] = (),
) -> ProbingResult:
    """Run the probing experiments on ``simulate`` and return the identified structure."""
    r = len(inputs)
    if len(cfg.offsets) != r:
        raise UserError(f"{r} inputs but {len(cfg.offsets)} offsets")
    rng = np.random.default_rng(cfg.seed)
    n_settle = round(cfg.settle_s * cfg.fs_hz)
    n = round(cfg.duration_s * cfg.fs_hz)
    t = np.arange(n_settle + n) / cfg.fs_hz
    cands = candidates(r, cfg.max_power, cfg.max_cross)
    runs: list[ProbeRun] = []
    chosen: list[Powers] = []
    notes: list[str] = []

    def excite(active: tuple[bool, ...]) -> tuple[NDArray, NDArray]:
        u = np.column_stack([
            cfg.offsets[i] + (cfg.amplitudes[i] * np.sin(cfg.omegas_rad_s[i] * t) if active[i]
                              else 0.0 * t)
            for i in range(r)
        ])
        y = np.asarray(simulate(t, u), dtype=float)
        if cfg.noise_sd > 0:
            y = y + rng.normal(0.0, cfg.noise_sd, y.shape)
        return u[n_settle:], y[n_settle:]

    for i in range(r):
        active = tuple(j == i for j in range(r))
        _, y = excite(active)
        omega, pxx = output_psd(y, cfg.fs_hz)
        single = [p for p in cands if sum(1 for q in p if q > 0) == 1]
        run = _analyse(f"{inputs[i]} alone", active, omega, pxx, single, inputs, cfg)
        runs.append(run)
        chosen += [p for p in single if p[i] > 0
                   and any(pk.kept and pk.regressor == regressor_name(p, inputs)
                           for pk in run.peaks)]
    active = (True,) * r
    u_all, y_all = excite(active)
    omega, pxx = output_psd(y_all, cfg.fs_hz)
    run = _analyse("all inputs", active, omega, pxx, cands, inputs, cfg)
    runs.append(run)
    top_db = 10 * np.log10(max(pk_level(run), np.finfo(float).tiny))
    cross = [p for p in cands if sum(1 for q in p if q > 0) >= 2]
    names_kept = {pk.regressor for pk in run.peaks if pk.kept}
    chosen += [p for p in cross if regressor_name(p, inputs) in names_kept]
    rounds = [[regressor_name(p, inputs) for p in chosen]]
    const: Powers = (0,) * r
    # Recursive refinement: fit, look at what the residual still holds (§2.1.1).
    for k in range(cfg.max_rounds):
        s = Structure(tuple(inputs), (const, *chosen), tuple(scales), tuple(offsets))
        phi = s.matrix(u_all)
        coef, *_ = np.linalg.lstsq(phi, y_all, rcond=None)
        resid = y_all - phi @ coef
        omega_r, pxx_r = output_psd(resid, cfg.fs_hz)
        rest = [p for p in cands if p not in chosen]
        rrun = _analyse(f"residual, round {k + 1}", active, omega_r, pxx_r, rest, inputs, cfg,
                        ref_db=top_db)
        runs.append(rrun)
        added = [p for p in rest if any(pk.kept and pk.regressor == regressor_name(p, inputs)
                                        for pk in rrun.peaks)]
        rounds.append([regressor_name(p, inputs) for p in added])
        if not added:
            break
        chosen += added
    for run_ in runs:
        for pk in run_.peaks:
            if pk.ambiguous:
                notes.append(f"{run_.label}: {pk.regressor} shares its lines with a higher "
                             "regressor; not decidable from this run")
    order = sorted(chosen, key=lambda p: (sum(p), [-q for q in p]))
    structure = Structure(tuple(inputs), (const, *order), tuple(scales), tuple(offsets))
    return ProbingResult(structure, runs, rounds, notes)


def pk_level(run: ProbeRun) -> float:
    """Strongest candidate line of a run (linear PSD units)."""
    return max((10 ** (pk.level_db / 10) for pk in run.peaks), default=0.0)
