"""Mock PX4 vehicle over real MAVLink 2 (UDP), for flights without hardware.

Run it with `python -m vosc_mission.vehicle.mock` / `vosc mock-vehicle`, or from Python
with `vosc_mission.vehicle.mock.process.start_mock(...)`. The only package of the project
that imports pymavlink (server.py, transport.py, receive.py). User guide: docs/mock-vehicle.md.
"""
