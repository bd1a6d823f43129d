"""The exit codes of every ``duallane`` command (docs/running.md "Exit codes").

One code per kind of outcome, so a script can tell a typo from a rig that is not there or a
request the rig refused. A :class:`bus.errors.UserError` ends a command with
:attr:`ExitCode.USAGE` unless it names another code in ``exit_code`` (as
:class:`RigUnreachable` does).
"""

from __future__ import annotations

import enum

from bus.errors import UserError


class ExitCode(enum.IntEnum):
    """What a ``duallane`` command's exit status means."""

    OK = 0
    """Done: the run completed, the request was accepted."""
    RUN_FAILED = 1
    """A run did not complete: the plant failed, a node had step errors, the run timed out."""
    USAGE = 2
    """Bad arguments or input (argparse's own code): a bad option, scenario or config file."""
    UNREACHABLE = 3
    """No rig answers at the endpoint and prefix (no plant alive, no answer in time)."""
    REJECTED = 4
    """The rig answered and refused the request (``request_rejected``)."""
    NODE_DIED = 5
    """A multi-process run completed, but a node died before the plant finished (the rig
    ran on without it; ``distributed.node_deaths`` of summary.json)."""
    TARGET_MISSED = 6
    """A benchmark ran, and at least one of its targets was not met (each printed as
    ``target: ... NOT met`` with the measure it reads)."""
    LANES_LOST = 7
    """A run completed, but the rig lost its lanes: the supervisor found no healthy lane to
    give control to (a ``no_healthy_lane`` event)."""
    CRITICAL_TIME_MISSED = 8
    """A run completed, but a hard fault's lane decision was not applied within the critical
    time (``fits_critical_time`` false in ``summary.json`` ``fault_timing``)."""
    RIG_OVERLOADED = 9
    """A realtime run completed, but its host made frames late: the supervisor marked them
    (``rig_overloaded`` episodes, ``distributed.rig_timing`` of summary.json) and confirmed no
    fault on them, so what the run measured on those frames is not the rig's own."""
    INTERRUPTED = 130
    """Stopped by Ctrl-C or SIGTERM (128 + SIGINT, the shell's convention)."""


DEGRADED_PRECEDENCE: tuple[ExitCode, ...] = (
    ExitCode.LANES_LOST, ExitCode.NODE_DIED, ExitCode.CRITICAL_TIME_MISSED,
    ExitCode.RIG_OVERLOADED)
"""The codes of a run that completed degraded, most severe first; when several apply, the
run ends with the first (docs/running.md "Exit codes"): the engine left without a healthy
lane before a node that died (the rig ran on without it), before a decision that came too
late, before a host that made frames late."""


class RigUnreachable(UserError):
    """No rig answers: nothing alive under the prefix, or no answer within the timeout."""

    exit_code = ExitCode.UNREACHABLE


def exit_code_of(exc: UserError) -> ExitCode:
    """The exit code a command ends with when ``exc`` stops it."""
    return ExitCode(getattr(exc, "exit_code", ExitCode.USAGE))


class RunFailed(UserError):
    """A run did not complete (the plant failed, a node had step errors, a timeout)."""

    exit_code = ExitCode.RUN_FAILED
