"""Fleets: several vehicles in one mission, each avoiding the others as cooperative
obstacles that take their share of the avoidance (docs/fleet.md)."""
