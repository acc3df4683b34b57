"""Body of `vosc mock-vehicle` and `python -m vosc_mission.vehicle.mock`: run the mock PX4
vehicle.

Prints one JSON line {"event": "ready", "mavlink_port": .., "control_port": .., "pid": ..}
on stdout when the sockets are bound, then logs to stderr. SIGTERM/SIGINT: flush the
ground-truth logs and exit 0. Bad options or mission: one line on stderr, exit 2.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys

from vosc_mission.exit_codes import ExitCode


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    from vosc_mission.vehicle.mock.config import ConfigError, build_parser, config_from_args

    parser = build_parser(prog) if prog else build_parser()
    ns = parser.parse_args(argv)
    try:
        cfg = config_from_args(ns)
    except ConfigError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s mock %(levelname)s %(message)s")
    from vosc_mission.mission import MissionError
    from vosc_mission.vehicle.mock.fleet import FleetMockError, make_mock

    try:
        vehicle = make_mock(cfg)
    except (MissionError, FleetMockError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except ValueError as exc:  # e.g. a seed the mission's generator refuses
        print(f"{parser.prog}: error: --seed: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except OSError as exc:
        print(f"{parser.prog}: error: {cfg.mission}: {exc.strerror or exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    try:
        ports = vehicle.open()
    except OSError as exc:
        print(f"{parser.prog}: error: cannot bind: {exc.strerror or exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT

    def stop(signum, frame) -> None:
        vehicle.request_stop()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    ready = {"event": "ready", "mavlink_port": vehicle.mavlink_port,
             "control_port": vehicle.control_port, "pid": os.getpid()}
    if isinstance(ports, dict):  # a fleet: every vehicle's ports
        ready["vehicles"] = ports
    sys.stdout.write(json.dumps(ready) + "\n")
    sys.stdout.flush()
    logging.getLogger("vosc.mock").info(
        "ready: MAVLink udp %s:%d (MAVSDK: udpout://%s:%d), control %s:%d%s",
        cfg.bind[0], vehicle.mavlink_port, cfg.bind[0], vehicle.mavlink_port,
        cfg.control_bind[0], vehicle.control_port,
        "".join(f", sending to {h}:{p}" for h, p in cfg.connect_to))
    try:
        vehicle.run()
    finally:
        vehicle.close()
    return ExitCode.OK
