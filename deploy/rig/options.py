"""The options of a run over zenoh (lockstep or realtime): :class:`DistributedOptions`, made
from ``duallane run``'s arguments or by a caller (the API, the benchmarks)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.keys import DEFAULT_PREFIX
from bus.rig import DISTRIBUTED_MODES
from bus.session import DEFAULT_ENDPOINT
from bus.signals import NODES
from deploy.priority import POLICIES
from deploy.rig.build import nodes_from_args
from deploy.stream.mcap import ENCODINGS


@dataclass(frozen=True, slots=True)
class DistributedOptions:
    """What a distributed run needs; the defaults are those of ``duallane run``."""

    scenario: Path
    mode: str
    out: Path
    endpoint: str = DEFAULT_ENDPOINT
    prefix: str = DEFAULT_PREFIX
    nodes: tuple[str, ...] = NODES  # the full rig; a part: see deploy.rig.build.parse_nodes
    duration_s: float | None = None  # override of the scenario file, passed to every node
    grace_s: float = 3.0  # SIGTERM -> SIGKILL, and how long nodes may linger after the plant
    timeout_s: float | None = None  # wall-clock limit of the run; None: see run_timeout_s
    quiet: bool = False
    plots: bool = True
    csv: bool = False  # also the time series as CSV, one file per key (DIR/csv/)
    plot_format: str = "png"  # png or svg (deploy.outputs.plots.FORMATS)
    node_program: tuple[str, ...] = ()  # replaces ``python -m deploy.cli node`` (wrappers, tests)
    priority: str = "normal"  # "fifo": realtime runs under SCHED_FIFO (deploy/priority.py)
    encoding: str = "json"  # message encoding of recording.mcap (deploy.stream.mcap.ENCODINGS)
    secure: Path | None = None  # the secure profile: the PKI folder (deploy.rig.secure.certs)
    # Several hosts (deploy/rig/netns.py): a zenoh config file or profile for the launcher's
    # session and every node, ``endpoint`` then the launcher's listen address on any host;
    # and per node a command its own goes after (``ip netns exec NS``: the node's host).
    zenoh_config: str | None = None
    node_prefix: dict[str, tuple[str, ...]] = field(default_factory=dict)
    external: tuple[str, ...] = ()  # nodes left to outside processes (deploy/rig/external.py)
    external_timeout_s: float = 60.0  # how long the run waits for them before it starts
    # an FMU as the plant's engine, and its map (plant/fmu.py): passed to the plant only
    plant_fmu: Path | None = None
    fmu_map: Path | None = None

    def __post_init__(self) -> None:
        if self.mode not in DISTRIBUTED_MODES:
            raise UserError(f"mode: expected one of {', '.join(DISTRIBUTED_MODES)}, got "
                            f"{self.mode!r}")
        if not (self.grace_s > 0 and (self.timeout_s is None or self.timeout_s > 0)):
            raise UserError("grace and timeout must be positive")
        if not self.external_timeout_s > 0:
            raise UserError(f"--external-timeout: expected seconds > 0, "
                            f"got {self.external_timeout_s}")
        if self.encoding not in ENCODINGS:
            raise UserError(f"encoding: expected one of {', '.join(ENCODINGS)}, "
                            f"got {self.encoding!r}")
        if self.secure and self.zenoh_config:
            raise UserError("--secure makes each node's zenoh config: no --zenoh-config with it")
        if self.priority not in POLICIES:
            raise UserError(f"priority: expected one of {', '.join(POLICIES)}, "
                            f"got {self.priority!r}")

    @property
    def fifo(self) -> bool:
        """Real-time priorities in force: asked for, and a realtime run (lockstep has no
        deadlines to keep)."""
        return self.priority == "fifo" and self.mode == "realtime"

    @classmethod
    def from_args(cls, scenario: Any, args: argparse.Namespace) -> DistributedOptions:
        """Options from ``duallane run``'s scenario (a loaded Scenario) and arguments."""
        path = Path(getattr(scenario, "path", "") or str(scenario))
        name = getattr(scenario, "name", path.stem)
        out = Path(args.out) if getattr(args, "out", None) else Path("runs") / name
        kw: dict[str, Any] = {}
        if getattr(args, "seed", None) is not None:
            raise UserError("--seed: the node processes read the seed from the scenario file; "
                            "set `seed` there for a lockstep or realtime run")
        for name_ in ("endpoint", "prefix", "quiet", "priority", "encoding"):
            value = getattr(args, name_, None)
            if value is not None:
                kw[name_] = value
        if getattr(args, "secure", None):
            kw["secure"] = Path(args.secure)
        kw["plots"] = not getattr(args, "no_plots", False)
        kw["csv"] = bool(getattr(args, "csv", False))
        kw["plot_format"] = getattr(args, "plot_format", None) or "png"
        if getattr(args, "duration", None) is not None:
            kw["duration_s"] = float(args.duration)
        kw["nodes"] = nodes_from_args(args)
        if getattr(args, "plant_fmu", None):
            kw["plant_fmu"] = Path(args.plant_fmu).resolve()
            kw["fmu_map"] = Path(args.fmu_map).resolve()
        if getattr(args, "external", None):
            from deploy.rig.external import parse_external

            kw["external"] = parse_external(args.external, kw["nodes"])
            kw["external_timeout_s"] = float(args.external_timeout)
        return cls(scenario=path, mode=args.mode, out=out, **kw)
