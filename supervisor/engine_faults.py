"""The engine's own faults, a part of :class:`supervisor.node.Supervisor`: the component-fault
test (docs/diagnosis.md "Component faults") and the coefficient monitor (seed 2,
``supervisor/coefficients/online.py``) fed with the usable channels."""

from __future__ import annotations

import math

from bus.errors import UserError
from bus.messages import Event, SensorFrame, VirtualEstimate
from bus.signals import SIGNALS
from supervisor.coefficients.engine import DEFAULT_CALIBRATION_PATH, load_engine_calibration
from supervisor.coefficients.online import OnlineCoefficients
from supervisor.component import FIT_SIGNALS
from supervisor.frame import SupervisorInputs, number, readings

_BOTH_HARD = ["hard", "hard"]


class EngineFaults:
    """The supervisor's component test and coefficient monitor (a mixin of
    :class:`supervisor.node.Supervisor`)."""

    def _start_coefficients(self) -> None:
        """Load the calibration and build the monitor; any failure turns it off (an event)."""
        cc = self.config.coefficients
        path = cc.calibration or str(DEFAULT_CALIBRATION_PATH)
        if not cc.enabled:
            self.coef_status = {"state": "off", "reason": "disabled in the configuration"}
            return
        try:
            cal = load_engine_calibration(path)
            self.coef = OnlineCoefficients(cal, cc, self.config.frame_rate_hz)
        except (UserError, ValueError) as exc:
            self.coef_status = {"state": "off", "reason": str(exc), "calibration": path}
            return
        unknown = [s for s in self.coef.fed if s not in self.diag]
        if unknown:
            self.coef = None
            self.coef_status = {"state": "off", "calibration": path,
                                "reason": f"models need unmeasured signals {unknown}"}
            return
        self._fed_index = tuple(SIGNALS.index(s) for s in self.coef.fed)
        self.coef_status = {"state": "on", "calibration": path,
                            "outputs": list(self.coef.outputs)}

    def _test_component(self, inputs: SupervisorInputs, virtual: VirtualEstimate | None,
                        events: list[Event], t_wall: float) -> None:
        """One frame of the component-fault test (docs/diagnosis.md "Component faults"):
        both channels' mean residual per fit signal into its filter, and the test's step; a
        ``component_fault`` event when health explains a departure."""
        ct = self.component
        if ct is None:
            return
        z1s, z2s = self._z
        e = self._e_mean
        zvs = None if virtual is None else readings(virtual.values, None)
        for n, j in enumerate(self._fit_index):
            d = self.diag[SIGNALS[j]]
            x = None
            if zvs is not None and z1s is not None and z2s is not None:
                a, b, v = z1s[j], z2s[j], zvs[j]
                st = d.state
                if v is None:
                    pass
                elif st[0] != "hard" and st[1] != "hard":
                    # Two readings that agree (a disagreement is the one-channel rules').
                    if (a == a and b == b and d.last_r_cc <= d.th.cc_threshold
                            and not d.last_r_ccs > self.config.soft_cross_check):
                        x = 0.5 * (a + b) - v
                elif st[0] != "hard" and a == a:
                    x = a - v
                elif st[1] != "hard" and b == b:
                    x = b - v
            e[n] = x
        ct.filter(e)
        # Not while a signal is on its virtual copy (both channels hard): the model has lost
        # what tunes it there, and its other residuals move with it.
        judged = (virtual is not None and not self.outside
                  and not any(d.state == _BOTH_HARD for d in self.diag.values()))
        operating = None
        health: dict[str, float] = {}
        if judged:
            f = next((f for f in inputs.sensors if f is not None), None)
            if f is not None:
                pe = number(f.values.get("pe"), None)
                t0 = number(f.values.get("t0"), None)
                p0 = number(f.values.get("p0"), None)
                if pe is not None and t0 is not None and p0 is not None:
                    operating = (pe, t0, p0)
            health = dict(virtual.health) if virtual is not None else {}
        common = [n for n, j in enumerate(self._fit_index)
                  if self.diag[SIGNALS[j]].common_pattern]
        detail = ct.step(self.k, common, judged, operating, health)
        if detail is None:
            # (The fit signals left with one channel: no cross-check under the tuner's move.)
            single = frozenset(n for n, s in enumerate(FIT_SIGNALS)
                               if len(self.channels.get(s, ())) < 2)
            detail = ct.absorbed(self.k, judged, operating, health, single)
        if detail is None:
            detail = ct.drift(self.k, judged, operating, health)
        if detail is not None:
            events.append(self._event("component_fault", t_wall, **detail))

    def _confirm_component(self, events: list[Event], t_wall: float) -> None:
        """The coefficient monitor's steady-state call on a component fault called from the
        fast residuals: once it has ``confirm_points`` steady points taken after the call, a
        second ``component_fault`` says whether it confirms it (its call is ``component``,
        naming the same module or ``several``: a worn engine's losses with the new one) or
        revises it (``revised``: another module, or a sensor bias)."""
        ct = self.component
        pend = None if ct is None else ct.pending_confirm
        if ct is None or pend is None or self.coef is None:
            return
        pend["points"] = pend.get("points", 0) + 1
        if pend["points"] < self.config.component.confirm_points:
            return
        ct.pending_confirm = None
        r = self.coef.summary
        call, module = str(r.get("call")), r.get("component")
        confirmed = call == "component" and module in (pend["module"], "several")
        events.append(self._event(
            "component_fault", t_wall, module=module if call == "component" else pend["module"],
            revised=not confirmed, call=call, fast_module=pend["module"],
            by="coefficient_monitor", health=r.get("health"), points=r.get("points")))

    # -- coefficient monitor ---------------------------------------------------------------
    def _feed_coefficients(self, frames: tuple[SensorFrame | None, SensorFrame | None],
                           events: list[Event], t_wall: float) -> None:
        """One frame into the monitor: pe, t0 and each model's usable-channel mean."""
        coef = self.coef
        assert coef is not None
        pe = t0 = p0 = math.nan
        for f in frames:  # non-redundant: both frames carry the same reading
            if f is not None:
                values = f.values
                v, w = number(values.get("pe"), None), number(values.get("t0"), None)
                if v is not None and w is not None:
                    pe, t0, p0 = v, w, number(values.get("p0"), math.nan)  # type: ignore[assignment]
                    break
        ys: list[float | None] = []
        common = self.config.coefficients.common_mode
        z = self._z  # the frame's readings (NaN: none), as _diagnose read them
        for s, j in zip(coef.fed, self._fed_index, strict=True):
            chans = self.channels.get(s, ())
            if (not chans and common
                    and self.diag[s].last_r_cc <= self.thresholds.signals[s].cc_threshold):
                chans = (1, 2)  # both flagged but agreeing (filtered cross-check): common mode
            total, n = 0.0, 0
            for c in chans:
                zc = z[c - 1]
                v = None if zc is None else zc[j]
                if v is not None and v == v:
                    total += v
                    n += 1
            ys.append(total / n if n else None)
        before = coef.call
        changed = coef.push(pe, t0, ys, p0) and coef.call != before
        point = coef.take_point()
        if point is not None:
            events.append(self._event("coefficient_point", t_wall, **point))
            if point.get("status") == "used":
                self._confirm_component(events, t_wall)
        if changed:
            r = coef.summary
            events.append(self._event(
                "coefficient_call", t_wall, call=r["call"], previous=before,
                signal=r["signal"], delta=r["delta"], component=r["component"],
                detected=r["detected"], points=r["points"],
                deltas={o: m["delta"] for o, m in r["models"].items()}))
