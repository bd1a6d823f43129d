"""The runner's loops: the plant paces the frames (lockstep: on its inputs; realtime: on
the monotonic clock), the followers step on their trigger. A mixin of
:class:`bus.runner._Runner`."""

from __future__ import annotations

from bus.runner.inbox import missing


class Loops:
    """The loops of :class:`bus.runner._Runner` (its state is the runner's)."""

    def run_plant(self) -> None:
        cfg = self.config
        wanted = [n for n in self.nodes if n != self.name] + list(self.wait_for)
        self.wait_until(
            lambda: all(n in self.alive for n in wanted), self.clock() + cfg.startup_timeout_s
        )
        self.report.missing_peers = [n for n in wanted if n not in self.alive]
        every = max(1, round(1.0 / self.dt))
        t0 = self.clock()
        for k in range(self.frames):
            if self.stop.is_set():
                self.report.stopped_by = "stop"
                return
            if self.lockstep:
                self._wait_inputs(k, cfg.lockstep_timeout_s, count=True)
            else:
                deadline = t0 + k * self.dt
                while (now := self.clock()) < deadline and not self.stop.is_set():
                    self.pump(deadline - now)
            self.pump(0.0)
            self.step(k)
            if not self.lockstep:
                lateness = self.clock() - (t0 + k * self.dt)
                if lateness > self.dt:
                    self.report.late_frames += 1
                self.report.max_lateness_ms = max(
                    self.report.max_lateness_ms, round(lateness * 1e3, 3)
                )
            if self.on_progress is not None and ((k + 1) % every == 0 or k + 1 == self.frames):
                self.on_progress(k + 1, self.report.late_frames)
        if self.lockstep:  # let the last frame's replies arrive before leaving
            self._wait_inputs(self.frames, cfg.lockstep_timeout_s, count=False)
        self.report.stopped_by = "end"

    def _needs(self, k: int) -> list[tuple[str, int]]:
        needs = self.spec.needs(k, self.present())
        if self.lockstep:
            return needs
        # Realtime never waits for an earlier frame's input (the newest one is used): only
        # for what frame k itself produces upstream (the rest of the plant's burst, and for
        # the supervisor the estimate and lane outputs computed from it).
        return [(key, f) for key, f in needs if f >= k]

    def _wait_inputs(self, k: int, timeout_s: float, count: bool) -> None:
        def complete() -> bool:
            return not missing(self.store, self._needs(k))

        if self.wait_until(complete, self.clock() + timeout_s):
            return
        if count:
            self.report.timeouts += 1
        # A node that let a wait time out (hung, or far behind) is not waited for again
        # until something from it arrives: a hung lane costs one timeout, not one per frame.
        gone = set(missing(self.store, self._needs(k)))
        for need in self.spec.need_list:
            if (need.key, k + need.offset) in gone:
                self.late.add(need.node)

    def run_follower(self) -> None:
        cfg = self.config
        if not self.wait_until(lambda: self.plant_seen, self.clock() + cfg.startup_timeout_s):
            self.report.stopped_by = "stop" if self.stop.is_set() else "no_plant"
            return
        trigger = self.spec.trigger
        assert trigger is not None
        last = -1
        while True:
            if self.stop.is_set():
                self.report.stopped_by = "stop"
                return
            if not self.lockstep:
                self.pump(0.0)  # the newest arrivals decide between catching up and skipping
            pending = [f for f in self.store.frames(trigger) if f > last]
            if not pending:
                if self.plant_gone:
                    self.pump(0.0)
                    if not [f for f in self.store.frames(trigger) if f > last]:
                        self.report.stopped_by = "plant_gone"
                        return
                    continue
                self.pump(0.05)
                continue
            first, newest = min(pending), max(pending)
            k = first if self.lockstep or newest - first < cfg.catch_up_frames else newest
            if not self.lockstep and last >= 0:
                self.report.skipped += max(0, k - last - 1)
            wait = cfg.lockstep_timeout_s if self.lockstep else cfg.gather_frac * self.dt
            self._wait_inputs(k, wait, count=self.lockstep)
            self.step(k)
            last = k
            if k >= self.frames - 1:
                self.report.stopped_by = "end"
                return
