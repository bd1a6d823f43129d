"""The lane's inputs: per control signal the assignment's source (own channel, other
channel, virtual estimate), falling down own -> other -> virtual from there, then holding the
last good value; readings accepted only finite and inside the transducer range, then low-pass
filtered for the loops (two first-order stages of tau/2); the ambient temperature for the
corrections. Steps of :class:`lanes.lane.Lane`.
"""

from __future__ import annotations

from operator import attrgetter
from typing import Any

from bus.messages import SensorFrame, VirtualEstimate
from bus.signals import SOURCES

CONTROL_SIGNALS = ("npt", "ngg", "p3", "texh")
"""Signals the control law uses; each is selected per the assignment with fallback."""

_ROW = (*CONTROL_SIGNALS, "t0")
_T0_POS = len(CONTROL_SIGNALS)
_read_struct = attrgetter(*_ROW)


def _read_row(values: Any) -> tuple[Any, ...]:
    """The readings of ``_ROW`` in one source's values (UNSET or None where absent): one
    call for a per-signal struct; () when the values cannot be read (every reading fails)."""
    try:
        return _read_struct(values)  # type: ignore[no-any-return]
    except AttributeError:  # a plain map, or a struct without some of the fields
        pass
    try:
        return tuple(values.get(s) for s in _ROW)
    except (AttributeError, TypeError, ValueError):
        return ()

_T0_RANGE = (180.0, 340.0)  # K, plausible ambient for the correction; else hold


class InputSelection:
    """How :class:`lanes.lane.Lane` reads its inputs (a mixin: it keeps the lane's last good
    readings and filter states)."""

    def _cross_lane_sources(self, k: int, o: SensorFrame | None,
                            v: VirtualEstimate | None) -> tuple[Any, Any]:
        """The other channel (cross-lane link) and the virtual estimate, when fresh enough."""
        other_vals = virt_vals = None
        if o is not None:
            try:
                if 0 <= k - o.k <= self._max_other_age:
                    other_vals = o.values
            except (AttributeError, TypeError):
                pass
        if v is not None:
            try:
                if 0 <= k - v.k <= self._max_virtual_age:
                    virt_vals = v.values
            except (AttributeError, TypeError):
                pass
        self._health = None if virt_vals is None else getattr(v, "health", None)
        return other_vals, virt_vals

    def _filter_coefficients(self, dt: float) -> tuple[float, ...]:
        """Each filter stage's gain for this dt. Frame times k / rate give a few distinct
        differences (last bits): their coefficients are kept, not formed again each frame."""
        coef = self._coefs.get(dt)
        if coef is None:
            if len(self._coefs) >= 64:
                self._coefs.clear()
            coef = self._coefs[dt] = tuple(
                dt / (0.5 * tau + dt) if tau > 0.0 and dt > 0.0 else
                (1.0 if tau <= 0.0 else 0.0) for tau in self._taus)
        return coef

    def _select_inputs(self, tables: tuple[Any, Any, Any], rows: list[tuple[Any, ...] | None],
                       dt: float) -> list[str]:
        """Per-signal selection with fallback; validated readings only. Returns the source
        used per control signal ("hold" when none is valid).

        Each selected reading goes through a filter for the loops: two cascaded first-order
        stages of tau/2, about the lag of one stage of tau but half the noise on
        frame-to-frame increments, which keeps probe noise out of the proportional terms (out
        of the fuel, out of the lane-to-lane bump). A filter restarts on the first reading
        after a hold."""
        good = self._good
        good_src = self._good_src
        filt = self._filt
        stage = self._stage
        held = self._was_held  # updated in place: previous frame's on entry, this frame's after
        coef = self._filter_coefficients(dt)
        used: list[str] = []
        for i, _, lo, hi, chain in self._plan:
            for idx in chain:
                vals = tables[idx]
                if vals is None:
                    continue
                row = rows[idx]
                if row is None:
                    row = rows[idx] = _read_row(vals)
                try:
                    x = row[i]  # UNSET (absent) fails the comparison, as anything not a number
                    if x is not None and lo <= x <= hi:
                        break
                except (TypeError, ValueError, IndexError):
                    pass
                self.rejected_readings += 1
            else:
                used.append("hold")
                held[i] = True
                continue
            x = float(x)
            src = SOURCES[idx]
            good[i] = x
            good_src[i] = src
            used.append(src)
            f = filt[i]
            c = coef[i]
            if f is None or held[i] or c >= 1.0:
                filt[i] = stage[i] = x
            else:
                m = stage[i] + (x - stage[i]) * c
                stage[i] = m
                filt[i] = f + (m - f) * c
            held[i] = False
        return used

    def _ambient_t0(self, tables: tuple[Any, Any, Any],
                    rows: list[tuple[Any, ...] | None]) -> float:
        """Ambient temperature for the corrections: own channel, else the other, else the
        last plausible one."""
        t0 = None
        for idx in (0, 1):
            vals = tables[idx]
            if vals is not None:
                row = rows[idx]
                if row is None:
                    row = rows[idx] = _read_row(vals)
                try:
                    x = row[_T0_POS]
                    if x is not None and _T0_RANGE[0] <= x <= _T0_RANGE[1]:
                        t0 = float(x)
                        break
                except (TypeError, ValueError, IndexError):
                    pass
        if t0 is None:
            return self._t0_good
        self._t0_good = t0
        return t0
