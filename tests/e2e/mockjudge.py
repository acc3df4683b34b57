"""How far from its goal the built-in mock's true trajectory may end: its estimate wanders
from the truth (vehicle/mock/estimate.py), and the service flies on the estimate."""

from vosc_mission.vehicle.mock.config import MockConfig
from vosc_mission.vehicle.mock.estimate import error_bound

_DEFAULT = MockConfig()
MOCK_GOAL_SLACK = (error_bound(_DEFAULT.position_sigma)
                   if _DEFAULT.estimate_drift is not None else 0.0)  # m
