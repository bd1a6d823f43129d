"""The options of a run: :class:`RunOptions`, the one thing built from ``duallane run``'s
arguments (:meth:`RunOptions.from_args`), by the Python API's keywords (:func:`deploy.api.run`)
or by a caller (the benchmarks, the campaigns), and checked here, in one place; and
:class:`DistributedOptions`, the same options completed for the launcher of a lockstep or
realtime run (the scenario file and the output folder it writes to)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.keys import DEFAULT_PREFIX
from bus.rig import DISTRIBUTED_MODES, RUN_MODES
from bus.session import DEFAULT_ENDPOINT
from bus.signals import NODES
from deploy.outputs.plots import FORMATS
from deploy.priority import POLICIES
from deploy.rig.build import nodes_from_args, parse_nodes
from deploy.stream.mcap import ENCODINGS

# the command-line flag of an option, where it is not ``--`` + the field's name
_FLAGS = {"duration_s": "--duration", "external_timeout_s": "--external-timeout",
          "plot_format": "--format", "plant_fmu": "--plant-fmu"}


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """How to run a scenario (:func:`deploy.rig.run.run`); the defaults are the Python API's
    (in memory, quiet, the full rig in process)."""

    mode: str = "inprocess"  # inprocess, lockstep or realtime (bus.rig.RUN_MODES)
    nodes: tuple[str, ...] = NODES  # the full rig; a part: see deploy.rig.build.parse_nodes
    duration_s: float | None = None  # override of the scenario's (passed to every node)
    seed: int | None = None  # override of the scenario's (inprocess only)
    out: Path | None = None  # where the outputs go; None: in memory (distributed: a temp folder)
    plots: bool = False
    plot_format: str = "png"  # png or svg (deploy.outputs.plots.FORMATS)
    csv: bool = False  # also the time series as CSV, one file per key (DIR/csv/)
    record: bool = False  # inprocess: also recording.mcap (a distributed run always records)
    encoding: str = "json"  # message encoding of recording.mcap (deploy.stream.mcap.ENCODINGS)
    prefix: str = DEFAULT_PREFIX
    quiet: bool = True  # no progress, no rig lines
    priority: str = "normal"  # "fifo": realtime runs under SCHED_FIFO (deploy/priority.py)
    # an FMU as the plant's engine, and its map (plant/fmu/): checked before anything starts
    plant_fmu: Path | None = None
    fmu_map: Path | None = None
    # --- lockstep and realtime only
    endpoint: str | None = None  # the launcher's listen address; None: a free loopback port
    secure: Path | None = None  # the secure profile: the PKI folder (bus.secure)
    # Several hosts (instruments/netns.py): a zenoh config file or profile for the launcher's
    # session and every node, ``endpoint`` then the launcher's listen address on any host;
    # and per node a command its own goes after (``ip netns exec NS``: the node's host).
    zenoh_config: str | None = None
    node_prefix: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    external: tuple[str, ...] = ()  # nodes left to outside processes (deploy/rig/external.py)
    external_timeout_s: float = 60.0  # how long the run waits for them before it starts
    grace_s: float = 3.0  # SIGTERM -> SIGKILL, and how long nodes may linger after the plant
    timeout_s: float | None = None  # wall-clock limit of the run; None: see run_timeout_s
    node_program: tuple[str, ...] = ()  # replaces ``python -m deploy.cli node`` (wrappers, tests)
    # --- inprocess only
    observer: Callable[[str, Any], None] | None = None  # also sees every publication
    collect: bool = True  # keep the stream as columns and summarise it (False: observer only)

    def __post_init__(self) -> None:
        distributed = self.mode in DISTRIBUTED_MODES
        if self.mode not in RUN_MODES:
            raise UserError(f"mode: expected one of {', '.join(RUN_MODES)}, got {self.mode!r}")
        try:
            object.__setattr__(self, "nodes", parse_nodes(self.nodes))
        except UserError as exc:
            raise UserError(f"nodes: {exc}") from None
        d = self.duration_s
        if d is not None and not (math.isfinite(d) and d > 0.0):
            raise UserError(f"duration: expected a duration > 0 s, got {d!r}")
        if self.seed is not None and self.seed < 0:
            raise UserError(f"seed: expected an integer >= 0, got {self.seed}")
        if self.seed is not None and distributed:
            raise UserError("seed: the node processes read the seed from the scenario file; "
                            "set `seed` there for a lockstep or realtime run")
        if self.out is None and (self.plots or self.csv or self.record):
            raise UserError("plots, csv and record write files: give out=DIR")
        for name, choices in (("plot_format", FORMATS), ("encoding", ENCODINGS),
                              ("priority", POLICIES)):
            if getattr(self, name) not in choices:
                raise UserError(f"{name}: expected one of {', '.join(choices)}, "
                                f"got {getattr(self, name)!r}")
        if (self.plant_fmu is None) != (self.fmu_map is None):
            raise UserError("--plant-fmu and --fmu-map: expected both (the FMU and its map)")
        if not (self.grace_s > 0 and (self.timeout_s is None or self.timeout_s > 0)):
            raise UserError("grace and timeout must be positive")
        if not self.external_timeout_s > 0:
            raise UserError(f"external_timeout: expected seconds > 0, "
                            f"got {self.external_timeout_s}")
        if self.secure and self.zenoh_config:
            raise UserError("--secure makes each node's zenoh config: no --zenoh-config with it")
        if not distributed:
            for name in ("endpoint", "secure", "external", "zenoh_config", "node_prefix",
                         "node_program"):
                if getattr(self, name):
                    raise UserError(f"{name}: only for mode lockstep or realtime")
        elif self.observer is not None:
            raise UserError("observer: only for an inprocess run (a lockstep or realtime run's "
                            "stream is its recording)")
        if not self.collect and (self.out is None) == distributed:
            raise UserError("collect=False keeps no outputs: inprocess without out, or "
                            "lockstep/realtime with out=DIR")

    @property
    def fifo(self) -> bool:
        """Real-time priorities in force: asked for, and a realtime run (lockstep has no
        deadlines to keep)."""
        return self.priority == "fifo" and self.mode == "realtime"

    @classmethod
    def from_args(cls, args: argparse.Namespace, scenario_name: str) -> RunOptions:
        """Options from ``duallane run``'s arguments (of scenario ``scenario_name``: the
        default output folder is ``runs/<name>``); a bad value names its flag."""
        distributed = args.mode in DISTRIBUTED_MODES
        nodes = nodes_from_args(args)
        external: tuple[str, ...] = tuple(args.external)
        if external and distributed:
            from deploy.rig.external import parse_external

            external = parse_external(args.external, nodes)
        fmu = {name: Path(getattr(args, name)) if getattr(args, name) else None
               for name in ("plant_fmu", "fmu_map")}
        try:
            return cls(
                mode=args.mode, nodes=nodes, duration_s=args.duration, seed=args.seed,
                out=Path(args.out) if args.out else Path("runs") / scenario_name,
                plots=not args.no_plots, plot_format=args.plot_format, csv=args.csv,
                record=args.record, encoding=args.encoding,
                prefix=args.prefix or DEFAULT_PREFIX, quiet=args.quiet,
                priority=args.priority, **fmu,
                endpoint=args.endpoint or (DEFAULT_ENDPOINT if distributed else None),
                secure=Path(args.secure) if args.secure else None, external=external,
                external_timeout_s=float(args.external_timeout))
        except UserError as exc:  # name the flag, not the field
            name, sep, rest = str(exc).partition(":")
            if not sep or " " in name:
                raise
            flag = _FLAGS.get(name) or _FLAGS.get(f"{name}_s") or "--" + name.replace("_", "-")
            raise UserError(f"{flag}:{rest.replace('mode lockstep', '--mode lockstep')}"
                            ) from None


@dataclass(frozen=True, kw_only=True)
class DistributedOptions(RunOptions):
    """A lockstep or realtime run as the launcher (:func:`deploy.rig.launcher.run_distributed`)
    takes it: the scenario file the nodes load and the folder the outputs go to; the defaults
    are those of ``duallane run``."""

    scenario: Path
    mode: str
    out: Path
    endpoint: str = DEFAULT_ENDPOINT
    plots: bool = True
    quiet: bool = False

    def __post_init__(self) -> None:
        if self.mode not in DISTRIBUTED_MODES:
            raise UserError(f"mode: expected one of {', '.join(DISTRIBUTED_MODES)}, got "
                            f"{self.mode!r}")
        super().__post_init__()
