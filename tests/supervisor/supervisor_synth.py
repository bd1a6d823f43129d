"""Synthetic residual sequences for the supervisor tests: no engine, just numbers.

Every signal sits at a level with white noise of sigma per channel; the virtual value is the
true level plus a slow "model error" of about sigma_a. Faults are callables that add to one
channel's reading at frame k.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bus.codec import Invalid, KeyOrigin, Rejected, decode, encode, verdict
from bus.messages import Actuator, Event, LaneCommand, LaneStatus, SensorFrame, VirtualEstimate
from bus.signals import SIGNALS
from supervisor.config import SignalThresholds, SupervisorConfig, Thresholds
from supervisor.logic import SignalDiagnoser
from supervisor.node import Supervisor, SupervisorInputs, SupervisorOutputs

LEVEL = {"ngg": 10_000.0, "npt": 6_000.0, "p3": 1.5e6, "t3": 700.0, "texh": 760.0, "wf": 1.1}
SIGMA = {"ngg": 5.0, "npt": 3.0, "p3": 1500.0, "t3": 0.7, "texh": 0.61, "wf": 0.001}
SIGMA_A = {s: 2.0 * SIGMA[s] for s in SIGNALS}  # noise plus model error
TAU_MIN, TAU_MAX = 4.0, 10.0

Fault = Callable[[int], float]


def thresholds(**over: float) -> Thresholds:
    return Thresholds(signals={
        s: SignalThresholds(sigma=SIGMA[s], sigma_a=SIGMA_A[s],
                            tau_min=over.get("tau_min", TAU_MIN),
                            tau_max=over.get("tau_max", TAU_MAX))
        for s in SIGNALS})


def step_fault(k0: int, size: float) -> Fault:
    return lambda k: size if k >= k0 else 0.0


def ramp_fault(k0: int, per_frame: float) -> Fault:
    return lambda k: per_frame * (k - k0) if k >= k0 else 0.0


def through_edge(cmd: LaneCommand) -> LaneCommand | Invalid | None:
    """A lane command as the supervisor is handed it: decoded against its key, a rejected
    one as its verdict."""
    payload, origin = encode(cmd), KeyOrigin(src=cmd.src, lane=cmd.lane)
    try:
        return decode(payload, LaneCommand, origin)
    except Rejected as r:
        return verdict(payload, r, origin)


@dataclass
class SynthRig:
    """Feeds a Supervisor with synthetic frames; lanes answer unless told otherwise."""

    seed: int = 0
    config: SupervisorConfig = field(default_factory=SupervisorConfig)
    th: Thresholds = field(default_factory=thresholds)
    faults: dict[tuple[str, int], Fault] = field(default_factory=dict)  # (signal, channel)
    common: dict[str, Fault] = field(default_factory=dict)  # both channels, same value
    virtual_alive: Callable[[int], bool] = lambda k: True
    lane_alive: dict[str, Callable[[int], bool]] = field(default_factory=dict)
    lane_wf: dict[str, Callable[[int], float]] = field(default_factory=dict)
    heartbeat_stuck: dict[str, int] = field(default_factory=dict)  # lane -> frame it freezes
    epoch_offset: dict[str, int] = field(default_factory=dict)  # lane -> epoch error

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.sup = Supervisor(self.config, self.th)
        self.k = 0
        self.last_epoch = 0
        self.outputs: list[SupervisorOutputs] = []

    def frame_inputs(self, k: int) -> SupervisorInputs:
        t = k / self.config.frame_rate_hz
        frames = []
        for c in (1, 2):
            values = {}
            for s in SIGNALS:
                z = LEVEL[s] + SIGMA[s] * float(self.rng.standard_normal())
                z += self.faults.get((s, c), lambda k: 0.0)(k)
                z += self.common.get(s, lambda k: 0.0)(k)
                values[s] = z
            frames.append(SensorFrame(k=k, t=t, src="plant", t_wall=1000.0 + t, channel=c,
                                      values=values))
        virtual = None
        if self.virtual_alive(k):
            values = {s: LEVEL[s] + 0.8 * SIGMA_A[s] * math.sin(0.01 * k + i)
                      for i, s in enumerate(SIGNALS)}
            virtual = VirtualEstimate(k=k, t=t, src="virtual_sensor", t_wall=1000.0 + t,
                                      values=values, health={}, indices={},
                                      kappa=dict.fromkeys(SIGNALS, 1.0), status="tuning")
        commands: dict[str, LaneCommand | Invalid | None] = {}
        status: dict[str, LaneStatus | None] = {}
        for lane in ("A", "B"):
            if not self.lane_alive.get(lane, lambda k: True)(k):
                commands[lane] = None
                status[lane] = None
                continue
            wf = self.lane_wf.get(lane, lambda k: 1.1)(k)
            epoch = self.last_epoch + self.epoch_offset.get(lane, 0)
            commands[lane] = through_edge(LaneCommand(
                k=k, t=t, src=f"lane_{lane}", lane=lane, wf_demand=wf, mode="normal",
                role="active", epoch=epoch, limiter="speed"))
            hb = min(k, self.heartbeat_stuck.get(lane, k))
            status[lane] = LaneStatus(k=k, t=t, src=f"lane_{lane}", lane=lane, role="active",
                                      mode="normal", epoch=epoch,
                                      sources=dict.fromkeys(SIGNALS, "own"), heartbeat=hb,
                                      limiter="speed")
        return SupervisorInputs(sensors=(frames[0], frames[1]), virtual=virtual,
                                lane_commands=commands, lane_status=status)

    def run(self, n: int, requests: dict[int, list] | None = None) -> list[SupervisorOutputs]:
        out = []
        for _ in range(n):
            inp = self.frame_inputs(self.k)
            if requests and self.k in requests:
                inp = SupervisorInputs(inp.sensors, inp.virtual, inp.lane_commands,
                                       inp.lane_status, None, requests[self.k])
            o = self.sup.step(inp)
            self.last_epoch = o.assignment.epoch
            out.append(o)
            self.k += 1
        self.outputs += out
        return out

    def events(self, kind: str | None = None) -> list:
        return [e for o in self.outputs for e in o.events if kind is None or e.kind == kind]


def bus_stream(rig: SynthRig, n: int, fault: dict, k0: int, actuator_delay: int = 1,
               epoch_lag: int = 0) -> list:
    """Supervisor outputs plus what a plant would publish: the fault event, the actuator."""
    out = rig.run(n)
    stream: list = []
    for k, o in enumerate(out):
        if k >= actuator_delay:
            a = out[k - actuator_delay].assignment
            # epoch_lag: the applied command was computed under an older assignment
            e = out[max(k - actuator_delay - epoch_lag, 0)].assignment.epoch
            stream.append(("duallane/rig0/plant/actuator", Actuator(
                k=k, t=k / 100, src="plant", t_wall=1000 + k / 100, wf_demand=1.1,
                wf_applied=1.1, lane=a.active_lane, epoch=e, source="assigned")))
        if k == k0:
            stream.append(("duallane/rig0/supervisor/event", Event(
                k=k, t=k / 100, src="plant", t_wall=1000 + k / 100, kind="fault_injected",
                detail={"fault": fault})))
        stream.append(("duallane/rig0/supervisor/diagnosis", o.diagnosis))
        stream.append(("duallane/rig0/supervisor/assignment", o.assignment))
        stream += [("duallane/rig0/supervisor/event", e) for e in o.events]
    return stream


# One signal's diagnoser on synthetic readings (texh-like thresholds, sigma 1).
def diagnoser(**cfg) -> SignalDiagnoser:
    th = SignalThresholds(sigma=1.0, sigma_a=2.0, tau_min=4.0, tau_max=10.0)
    return SignalDiagnoser("texh", th, SupervisorConfig(**cfg))


def feed(d: SignalDiagnoser, n: int, rng, b1=0.0, b2=0.0, level=700.0, virtual=True):
    steps = []
    for _ in range(n):
        z1 = level + rng.normal() + (b1(len(steps)) if callable(b1) else b1)
        z2 = level + rng.normal() + (b2(len(steps)) if callable(b2) else b2)
        steps.append(d.step((z1, z2), level if virtual else None))
    return steps


def feed_model(d: SignalDiagnoser, n: int, rng, b1=0.0, b2=0.0, model_error=0.0,
                model_wide=False, level=700.0):
    """Channels with biases b1, b2 against a virtual value off by ``model_error``."""
    steps = []
    for _ in range(n):
        z1 = level + rng.normal() + b1
        z2 = level + rng.normal() + b2
        steps.append(d.step((z1, z2), level - model_error, model_wide))
    return steps
