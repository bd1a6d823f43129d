"""What the plant watches in itself each frame, and says as events: the surge line
(``surge``), the island's under-frequency load shedding (``load_shed``) and a lane limiter
holding the power under the demand (``power_limited``); steps of :class:`plant.node.Plant`.
"""

from __future__ import annotations

from collections.abc import Mapping

from bus.messages import Event

POWER_LIMITS = ("ngg_max", "p3_max", "texh_max", "surge_margin", "wf_max")
"""Lane limiters that cap the power (the acceleration schedule only delays it)."""

POWER_LIMITED_S = 1.0
"""A limiter holding the delivered power under 99 % of the demand this long is a
``power_limited`` event (once per episode; the episode ends after as long without)."""

SURGE_CLEAR_PCT = 2.0
"""A surge episode ends when the margin is back above this [%]: the next crossing of the
line is a new ``surge`` event (no chatter of events on a margin hovering at 0)."""


class Protections:
    """The plant's own protections and their events, as steps of :class:`plant.node.Plant`
    (a mixin: they read and keep the plant's state)."""

    def _surge_check(self, sm: float, out: Mapping[str, float], t: float, t_wall: float,
                     events: list[Event]) -> None:
        """Crossing the surge line (margin <= 0) is a ``surge`` event and marks the run
        surged (``Truth.surged``, latched); an episode ends above ``SURGE_CLEAR_PCT``."""
        if sm <= 0.0 and not self._in_surge:
            self._in_surge = self.surged = True
            self.surges += 1
            events.append(self._event(
                "surge", t, t_wall, surge_margin_pct=sm, pr=out.get("pr"),
                pr_surge=out.get("pr_surge"), wc_rel=out.get("wc_rel"), ngg=out.get("ngg"),
                wf=self.wf_kgps, episode=self.surges))
        elif self._in_surge and sm > SURGE_CLEAR_PCT:
            self._in_surge = False

    def _under_frequency(self, out: Mapping[str, float], load_w: float, t: float, t_wall: float,
                         events: list[Event]) -> None:
        """Island under-frequency protection: ``shed_delay_s`` under ``shed_speed_frac`` of
        rated PT speed sheds ``shed_step_frac`` of the connected load (event ``load_shed``);
        each further delay under it sheds again. Shed load stays off for the run."""
        if out["npt"] >= self._shed_rpm or load_w <= 0.0:
            self._under_s = 0.0
            return
        self._under_s += self.dt_s
        if self._under_s < self.scenario.load.shed_delay_s - 1e-9:
            return
        self._under_s = 0.0
        before = self.connected_frac
        self.connected_frac = before * (1.0 - self.scenario.load.shed_step_frac)
        self.sheds += 1
        events.append(self._event(
            "load_shed", t, t_wall, npt=out["npt"], shed_speed_rpm=self._shed_rpm,
            connected_frac=self.connected_frac, previous_connected_frac=before,
            load_w=load_w * self.connected_frac / before, stage=self.sheds))

    def _power_limit(self, out: Mapping[str, float], load_w: float, lane: str, t: float,
                     t_wall: float, events: list[Event]) -> None:
        """``power_limited`` (the limit's name) when a lane limiter in ``POWER_LIMITS`` has
        held the delivered power under 99 % of the demand for ``POWER_LIMITED_S``."""
        limit = self._applied_limiter if lane else ""
        if limit in POWER_LIMITS and out.get("pe", 0.0) < 0.99 * load_w:
            self._free_s = 0.0
            self._limited_s += self.dt_s
            if not self._limited and self._limited_s >= POWER_LIMITED_S - 1e-9:
                self._limited = True
                events.append(self._event(
                    "power_limited", t, t_wall, limit=limit, lane=lane, pe_w=out.get("pe"),
                    demand_w=load_w, npt=out.get("npt")))
            return
        self._limited_s = 0.0
        if self._limited:
            self._free_s += self.dt_s
            if self._free_s >= POWER_LIMITED_S - 1e-9:
                self._limited = False
