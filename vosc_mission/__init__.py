"""vosc-mission: VOSC velocity-obstacle avoidance for PX4 drones through MAVSDK."""

__version__ = "0.1.0"
