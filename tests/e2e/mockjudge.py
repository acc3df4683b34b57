"""How far from its goal the built-in mock's true trajectory may end: its estimate wanders
from the truth (vehicle/mock/estimate.py), and the service flies on the estimate."""

from vosc_mission.vehicle.mock.config import MockConfig
from vosc_mission.vehicle.mock.estimate import goal_slack

MOCK_GOAL_SLACK = goal_slack(MockConfig())  # m
