"""The shipped Foxglove layout is the one the code makes, and names only channels and fields
the flight log has; without --live nothing of the Foxglove SDK is loaded."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from vosc_mission.mcaplog import CHANNELS

ROOT = Path(__file__).resolve().parents[2]


def _strings(node) -> list[str]:
    if isinstance(node, dict):
        return [s for v in node.values() for s in _strings(v)] + [
            k for k in node if isinstance(k, str) and k.startswith("/")]
    if isinstance(node, list):
        return [s for v in node for s in _strings(v)]
    return [node] if isinstance(node, str) else []


def test_the_shipped_layout_is_the_generated_one_and_names_real_channels() -> None:
    pytest.importorskip("foxglove")
    from vosc_mission.viz.layout import LAYOUT_FILE, layout_json

    shipped = (ROOT / LAYOUT_FILE).read_text()
    assert shipped == layout_json(), "regenerate: vosc_mission.viz.layout.write_layout"
    paths = [s for s in _strings(json.loads(shipped)) if s.startswith("/")]
    assert paths
    for path in paths:
        topic, _, field = path.partition(".")
        assert topic in CHANNELS, path
        if field:
            props = json.loads(CHANNELS[topic][1])["properties"]
            assert field in props, path
    panels = {p["panelType"] for p in _panels(json.loads(shipped)["content"])}
    assert {"ThreeDee", "Plot", "RawMessages"} <= panels


def _panels(node: dict) -> list[dict]:
    if node.get("type") == "panel":
        return [node]
    return [p for item in node.get("items", []) for p in _panels(item["content"])]


def test_without_live_nothing_of_the_sdk_is_loaded(tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from vosc_mission.kernel_cache import configure\n"
        "configure()\n"
        "from vosc_mission.mission import load_mission\n"
        "from vosc_mission.sim.simulator import run_simulation\n"
        "import vosc_mission.cli, vosc_mission.service.runner\n"
        f"run_simulation(load_mission(Path({str(ROOT / 'missions/cases/crossing.yaml')!r})),"
        f" out_dir=Path({str(tmp_path)!r}))\n"
        "assert (Path({0!r}) / 'flight.mcap').exists()\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('foxglove', 'websockets')))\n"
    ).replace("{0!r}", repr(str(tmp_path)))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
