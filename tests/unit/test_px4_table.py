"""The multi-flight judge of tests.px4.table: medians, the worst flight, the targets."""

from __future__ import annotations

from tests.px4.table import summary


def _flight(clear: float, exit_code: int = 0, speed: float = 0.95, truth: float | None = None,
            contact: bool = False) -> dict:
    return {"exit": exit_code, "goal": True, "goal_reached": True, "contact": contact,
            "min_clearance_m": clear, "speed_ratio": speed, "true_min_clearance_m": truth}


def _row(name: str, mock: float, sitl: dict) -> dict:
    return {"mission": name, "mock": _flight(mock), "sitl": sitl}


def test_a_mission_is_judged_over_all_its_flights() -> None:
    rows = [_row("a", 2.0, _flight(1.0, truth=0.8)), _row("a", 2.2, _flight(1.6, truth=1.5)),
            _row("a", 1.8, _flight(1.5, truth=1.4)),
            _row("b", 1.0, _flight(0.9)), _row("b", 1.0, _flight(-0.1, 3, contact=True)),
            _row("c", 1.0, _flight(0.9, speed=1.07))]
    lines = {ln.split(" | ")[0][2:]: ln for ln in summary(rows).splitlines()[2:]}
    # a: medians 2.0 (mock) and 1.5 (SITL): 75 %, worst 1.0, truth's worst 0.8: met
    assert "| 3 / 3 | 3 / 3 | 2.00 | 1.50 (1.00; 0.80) | 75% | 0.95 | met |" in lines["a"]
    assert "| 2 / 2 | 2 / 1 |" in lines["b"] and "not met: not every flight ok" in lines["b"]
    assert "not met: speed 1.07" in lines["c"]


def test_a_median_clearance_under_seventy_percent_is_not_met() -> None:
    text = summary([_row("h", 3.58, _flight(2.46)), _row("h", 3.58, _flight(2.40))])
    assert "| 68% |" in text and "not met: clearance 68%" in text
