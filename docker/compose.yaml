# Example: the service on the companion board, flight controller on the Pi's UART.
#   docker compose -f docker/compose.yaml up -d    (build context = repository root)
# Put the mission to fly at ./missions/mission.yaml on the host (read-only in the container).
services:
  vosc:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: vosc-mission:latest
    # Host networking: the service's UDP track listener binds 127.0.0.1 (the HOST's
    # loopback here), so only processes on the board can send tracks. Nothing is
    # published to other machines unless you pass --tracks udp://0.0.0.0:PORT yourself.
    network_mode: host
    devices:
      - /dev/ttyAMA0:/dev/ttyAMA0
    group_add:
      - dialout
    volumes:
      - ../missions:/missions:ro
      - vosc-logs:/var/log/vosc
    # Never "always": a restarted service does not re-arm or re-enter offboard on its
    # own (see docs/hardware.md), so restarting a failed flight only re-runs preflight.
    restart: "no"
    command:
      - fly-mission
      - /missions/mission.yaml
      - --connect
      - serial:///dev/ttyAMA0:921600

  # One-shot preflight: docker compose -f docker/compose.yaml run --rm check
  check:
    image: vosc-mission:latest
    network_mode: host
    devices:
      - /dev/ttyAMA0:/dev/ttyAMA0
    group_add:
      - dialout
    volumes:
      - ../missions:/missions:ro
    profiles: ["tools"]
    command:
      - check
      - --connect
      - serial:///dev/ttyAMA0:921600
      - --mission
      - /missions/mission.yaml

volumes:
  vosc-logs:
