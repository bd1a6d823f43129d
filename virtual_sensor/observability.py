"""Which health parameters the sensor set can estimate, and which sensors inform which.

From the quasi-steady sensitivity H (:func:`plant.engine.sensitivity`), rows scaled to
"standard deviations of the channel-average measurement per 1 % change" and the parameters held
by a tight prior (``p0_std <= pin_std``, combustion efficiency by default) taken as known:

- a parameter is *observable* when its unit vector lies in the measurable subspace: the norm
  of its projection on the right singular vectors of H whose singular value exceeds
  ``s_min`` (a 1 % move along weaker directions shifts the measurements by less than
  ``s_min`` sigma) is at least ``threshold``;
- sensor j *informs* parameter i when i is observable with all sensors and not without j.
  That is the compensation table of seed 1, eqs. 20–27: when j fails, i must freeze.

``python -m virtual_sensor.observability`` prints the tables (docs/virtual_sensor.md).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from bus.signals import HEALTH_PARAMS
from plant.engine import Ambient, EngineModel, EngineParams, Health, sensitivity
from virtual_sensor.config import TUNED_SIGNALS, VirtualConfig

PIN_STD = 0.005
"""Parameters whose prior standard deviation is at most this are treated as known."""
S_MIN = 0.5
"""Singular values below this (sigma per 1 %) count as unobservable directions."""
THRESHOLD = 0.95
"""Projection norm from which a parameter counts as separately observable."""


def normalised(H: np.ndarray, signals: Sequence[str], config: VirtualConfig) -> np.ndarray:
    """H in channel-average standard deviations per 1 % health change."""
    sig = np.array([np.sqrt(config.sigma[s] ** 2 / 2.0 + config.model_sigma[s] ** 2)
                    for s in signals])
    return H / sig[:, None] / 100.0


def free_params(config: VirtualConfig, pin_std: float = PIN_STD) -> list[int]:
    """Indices of the parameters not pinned by their prior."""
    return [i for i, p in enumerate(HEALTH_PARAMS) if config.p0_std[p] > pin_std]


def observability(Hn: np.ndarray, free: Sequence[int], s_min: float = S_MIN) -> np.ndarray:
    """Per parameter (HEALTH_PARAMS order): projection norm in [0, 1]; pinned ones get 1."""
    out = np.ones(Hn.shape[1])
    if Hn.shape[0] == 0:
        out[list(free)] = 0.0
        return out
    sub = Hn[:, list(free)]
    _, s, vt = np.linalg.svd(sub, full_matrices=True)
    rows = vt[: len(s)][s > s_min]
    out[list(free)] = np.linalg.norm(rows, axis=0) if len(rows) else 0.0
    return out


def informs_from_h(Hn: np.ndarray, signals: Sequence[str], free: Sequence[int],
                   threshold: float = THRESHOLD, s_min: float = S_MIN
                   ) -> dict[str, tuple[str, ...]]:
    """Signal -> parameters it informs (observable with it, not without it)."""
    full = observability(Hn, free, s_min) >= threshold
    table: dict[str, tuple[str, ...]] = {}
    for j, s in enumerate(signals):
        keep = [i for i in range(len(signals)) if i != j]
        without = observability(Hn[keep], free, s_min) >= threshold
        table[s] = tuple(p for i, p in enumerate(HEALTH_PARAMS)
                         if i in free and full[i] and not without[i])
    return table


def design_h(model: EngineModel, config: VirtualConfig, load_frac: float = 1.0,
             health: Health | None = None) -> np.ndarray:
    """Raw H (signal units per unit multiplier) at ``load_frac`` of rated power, ISO."""
    p = model.params
    sens = sensitivity(model, load_frac * p.rated_power_w, p.npt_rated_rpm, Ambient(),
                       health or Health(), TUNED_SIGNALS, config.fd_step)
    return sens.H


INFORMS_LOADS: tuple[float, ...] = (1.0, 0.5, 0.1)
"""Load fractions whose tables are merged into the tuner's compensation table."""


def informs_table(model: EngineModel, config: VirtualConfig,
                  load_fracs: Sequence[float] = INFORMS_LOADS) -> dict[str, tuple[str, ...]]:
    """The compensation table used by the tuner: the union of the tables at ``load_fracs``
    (a sensor that informs a parameter anywhere on the operating line freezes it)."""
    free = free_params(config)
    merged: dict[str, set[str]] = {s: set() for s in TUNED_SIGNALS}
    for frac in load_fracs:
        Hn = normalised(design_h(model, config, frac), TUNED_SIGNALS, config)
        for s, params in informs_from_h(Hn, TUNED_SIGNALS, free).items():
            merged[s].update(params)
    return {s: tuple(p for p in HEALTH_PARAMS if p in merged[s]) for s in TUNED_SIGNALS}


def report(model: EngineModel, config: VirtualConfig,
           load_fracs: Sequence[float] = (1.0, 0.5, 0.1)) -> str:
    """Markdown: H, observability with every sensor and with each one missing, the table."""
    free = free_params(config)
    lines: list[str] = []
    head = "| | " + " | ".join(HEALTH_PARAMS) + " |"
    rule = "|---" * (len(HEALTH_PARAMS) + 1) + "|"
    for frac in load_fracs:
        Hn = normalised(design_h(model, config, frac), TUNED_SIGNALS, config)
        lines += [f"### Load {frac:.0%} of rated, ISO ambient, new engine", "",
                  "Sensitivity H, channel-average sigma per 1 % health change "
                  "(fixed fuel flow and load):", "", head, rule]
        lines += [f"| {s} | " + " | ".join(f"{v:+.2f}" for v in Hn[j]) + " |"
                  for j, s in enumerate(TUNED_SIGNALS)]
        sv = np.linalg.svd(Hn[:, free], compute_uv=False)
        lines += ["", "Singular values (free parameters): "
                  + ", ".join(f"{v:.2f}" for v in sv), ""]
        vt6 = np.linalg.svd(Hn)[2]
        lines += ["Unobservable direction with all six parameters free: "
                  + ", ".join(f"{p} {v:+.2f}" for p, v in zip(HEALTH_PARAMS, vt6[-1],
                                                                strict=True)), ""]
        lines += ["Observability (projection norm; >= "
                  f"{THRESHOLD} = separately observable; pinned by prior = 1):", "", head,
                  rule]
        lines.append("| all sensors | " + " | ".join(
            f"{v:.2f}" for v in observability(Hn, free)) + " |")
        for j, s in enumerate(TUNED_SIGNALS):
            keep = [i for i in range(len(TUNED_SIGNALS)) if i != j]
            lines.append(f"| without {s} | " + " | ".join(
                f"{v:.2f}" for v in observability(Hn[keep], free)) + " |")
        table = informs_from_h(Hn, TUNED_SIGNALS, free)
        lines += ["", "Compensation table (signal informs):", ""]
        lines += [f"- `{s}`: " + (", ".join(ps) if ps else "none") for s, ps in table.items()]
        lines.append("")
    lines += ["### Table used by the tuner (union over loads "
              f"{', '.join(map(str, INFORMS_LOADS))})", ""]
    lines += [f"- `{s}`: " + (", ".join(ps) if ps else "none")
              for s, ps in informs_table(model, config).items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m virtual_sensor.observability",
                                     description="observability and compensation tables")
    parser.add_argument("--load", type=float, nargs="*", default=[1.0, 0.5, 0.1],
                        help="load fractions of rated power")
    args = parser.parse_args(argv)
    print(report(EngineModel(EngineParams()), VirtualConfig(), args.load))
    return 0


if __name__ == "__main__":
    sys.exit(main())
