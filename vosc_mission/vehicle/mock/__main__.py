"""`python -m vosc_mission.vehicle.mock [options]`: run the mock PX4 vehicle
(commands/mock_vehicle.py; docs/mock-vehicle.md)."""

from __future__ import annotations

import sys

from vosc_mission.commands.mock_vehicle import main

if __name__ == "__main__":
    sys.exit(main())
