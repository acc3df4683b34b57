"""The mock vehicle's MAVLink transport: its identity and streamed messages, UDP sockets,
kernel receive stamps and small value helpers (pymavlink's common dialect, MAVLink 2)."""

from __future__ import annotations

import ipaddress
import math
import socket
import struct
import sys

from pymavlink.dialects.v20 import common as mavlink

SYSID, COMPID = 1, 1
EARTH_RADIUS = 6_371_000.0  # m
FIRMWARE_VERSION = (1 << 24) | (15 << 16) | (4 << 8) | 0xFF  # "v1.15.4 release", as PX4 packs it
MAX_PEERS = 8
MAX_DATAGRAMS_PER_TICK = 256
CONTROL_MAX = 65_507  # bytes
# Kernel receive stamps (Linux): SO_TIMESTAMPNS puts a struct timespec (CLOCK_REALTIME) in
# the ancillary data of every datagram, so a stamp does not include the mock's own delay.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None)
TIMESPEC = struct.Struct("@ll")

# Streamed messages and their default intervals (s); SET_MESSAGE_INTERVAL changes them.
M = mavlink
DEFAULT_INTERVALS = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.02,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.02,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.02,
    M.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2,
    M.MAVLINK_MSG_ID_ODOMETRY: 1.0 / 30.0,  # PX4 SITL's rate on the API link
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR: 0.1,  # PX4 SITL's downward range (SIH's), 10 Hz there
}
# the downward range sensor as PX4 SITL's SIH reports it: 0-100 m, in cm, facing down
RANGE_MAX_CM = 10000
RANGE_DOWN = mavlink.MAV_SENSOR_ROTATION_PITCH_270
POSITION_MESSAGES = {
    M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ODOMETRY,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_GPS_RAW_INT,
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR,
}
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | M.MAV_SYS_STATUS_SENSOR_GPS)
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)


def finite_or(x: float, default: float = math.nan) -> float:
    return float(x) if math.isfinite(x) else default


def int_param(x: float) -> int | None:
    return int(round(x)) if math.isfinite(x) and abs(x) < 2**31 else None


def reset_parser(parser: mavlink.MAVLink) -> None:
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def udp_socket(addr: tuple[str, int]) -> socket.socket:
    family = socket.AF_INET6 if ":" in addr[0] else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    sock.bind(addr)
    sock.setblocking(False)
    return sock


def enable_kernel_stamps(sock: socket.socket) -> int:
    """Ask for kernel receive stamps on `sock`; the ancillary buffer size to pass to
    recvmsg (0: not available on this OS, stamps fall back to time.time())."""
    if SO_TIMESTAMPNS is None:
        return 0
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return 0
    return socket.CMSG_SPACE(TIMESPEC.size)


def kernel_stamp(ancdata: list) -> float | None:
    """The SO_TIMESTAMPNS receive time (UNIX s) in recvmsg ancillary data, or None."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= TIMESPEC.size:
            sec, nsec = TIMESPEC.unpack_from(data)
            return sec + nsec * 1e-9
    return None
