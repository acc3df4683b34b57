"""The Foxglove layout shipped as foxglove/vosc-layout.json, made with the SDK's layout
types (foxglove.layouts): a 3D panel on the scene channels in the ENU frame, plots of the
speed against the command and of the clearance to the nearest obstacle, the planner's
mode over time and the raw messages of the planner's decision. Needs foxglove-sdk.
"""

from __future__ import annotations

import json
from pathlib import Path

from vosc_mission.viz.scene_msgs import FRAME

SCENE_TOPICS = ("/scene", "/scene/global", "/scene/local")
LAYOUT_FILE = "foxglove/vosc-layout.json"  # in the repository


def layout_json() -> str:
    """The layout as JSON text (indented, one trailing newline)."""
    import foxglove.layouts as fl

    three_d = fl.ThreeDeePanel(title="scene (ENU)", config=fl.ThreeDeeConfig(
        follow_tf=FRAME, fixed_frame=FRAME, follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(distance=60.0, perspective=True, phi=55.0,
                                            theta_offset=45.0, target=(0.0, 0.0, 0.0)),
        topics={t: fl.BaseRendererSceneUpdateTopicSettings(visible=True)
                for t in SCENE_TOPICS},
        layers={"grid": fl.BaseRendererGridLayerSettings(frame_id=FRAME, size=200.0,
                                                         divisions=40.0)}))
    speed = fl.PlotPanel(title="speed (m/s)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value="/planner/cones.speed_mps", label="flown"),
        fl.PlotSeries(value="/planner/cones.command_mps", label="command")],
        show_legend=True))
    clearance = fl.PlotPanel(title="clearance to the nearest obstacle (m)",
                             config=fl.PlotConfig(paths=[fl.PlotSeries(
                                 value="/planner/cones.clearance_m", label="clearance")],
                                 min_y_value=0.0, show_legend=True))
    raw = fl.RawMessagesPanel(title="planner decision",
                              config=fl.RawMessagesConfig(topic_path="/planner/decision"))
    cones = fl.RawMessagesPanel(title="collision cones",
                                config=fl.RawMessagesConfig(topic_path="/planner/cones"))
    side = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=speed), fl.SplitItem(content=clearance),
        fl.SplitItem(content=raw), fl.SplitItem(content=cones)])
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=three_d), fl.SplitItem(proportion=1, content=side)]))
    return json.dumps(json.loads(layout.to_json()), indent=2) + "\n"


def write_layout(path: str | Path) -> Path:
    """Write layout_json() to `path` (the shipped file is made this way)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(layout_json())
    return out
