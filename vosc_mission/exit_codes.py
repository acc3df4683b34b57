"""Process exit codes of every `vosc` command (README "Command line", docs/service.md)."""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """One set for all commands; a command uses the ones its help names."""

    OK = 0  # done: goal reached / file written / vehicle ready / benchmark ran
    BUG = 1  # an unexpected error (a traceback is in the log)
    BAD_INPUT = 2  # unreadable mission or spec, bad option or URL
    FAILED = 3  # ran but failed: contact, time-out, refusal; `check`: vehicle not ready;
    #             the built-in mock vehicle did not start (check and fly-mission alike)
    NOT_READY = 3  # `vosc check`: the vehicle cannot fly (the same code as FAILED)
    CONNECT_TIMEOUT = 4  # no autopilot heard on --connect within the timeout
    NO_VEHICLE = 4  # `vosc check`'s name for it
    NO_POSITION = 5  # no local position / not armable within the timeout
    ARM_DENIED = 6  # the vehicle refused to arm
    TAKEOFF_FAILED = 7  # takeoff refused or the climb did not finish
    OFFBOARD_DENIED = 8  # the vehicle refused offboard mode
    ALREADY_ARMED = 9  # found the vehicle armed at start: not taking control (restart safety)
    INTERRUPTED = 10  # SIGINT / SIGTERM: offboard stopped, then held or landed
    UNFLYABLE = 11  # PX4's speed limits leave the route unflyable: not armed, nothing commanded
    STOPPED = 130  # `vosc bench sweep` stopped by Ctrl-C (rows kept, --resume continues)
