"""How a flight ends: `Abort` (raised anywhere in the flight, carries the exit code) and
`FlightResult` (what FlightService.run returns)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from vosc_mission.service.config import ExitCode


class Abort(Exception):
    """Ends the flight with an exit code. `touch=False`: someone else has the vehicle."""

    def __init__(self, code: ExitCode, reason: str, touch: bool = True) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason
        self.touch = touch


@dataclass
class FlightResult:
    code: ExitCode
    reason: str
    summary: dict[str, Any] = field(default_factory=dict)


