"""The Foxglove layout that opens a recording (docs/foxglove/layout.json), built with foxglove-sdk's
own layout types (``foxglove.layouts``), so that its format is Foxglove's and not written by hand.

Panels: a 3D panel in ``world`` (the map, the goal, the path, the pose and the choice arrow, seen
from above), the first-person image and the local map, a plot of the planner's 13 probabilities
over time (``/planner/decision.probs[k]``), and the episode's outcome as raw JSON.

    python -m services.record.layout [--check]    # write docs/foxglove/layout.json, or check that it is current
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import foxglove.layouts as fl

from protocol.actions import NUM_ACTIONS, TURN_STEP_DEG
from services.record import channels as ch

LAYOUT_PATH = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "layout.json"


def action_label(k: int) -> str:
    """``theta_o`` for action 0, else its turn in degrees (robot frame): ``0``, ``30``, ... ``330``."""
    return "theta_o" if k == 0 else f"turn {(k - 1) * TURN_STEP_DEG}"


def layout() -> fl.Layout:
    """The layout of a recording (``channels.py``'s topics)."""
    scene = fl.ThreeDeePanel(title="map, path and choice (world, from above)", config=fl.ThreeDeeConfig(
        follow_tf=ch.WORLD_FRAME, fixed_frame=ch.WORLD_FRAME, follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=25.0, phi=0.0, theta_offset=0.0),
        topics={
            ch.GRID_TOPIC: fl.BaseRendererGridTopicSettings(visible=True, color_mode="rgba-fields", draw_behind=True),
            ch.GOAL_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            ch.PATH_TOPIC: fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.04,
                                                             gradient=("#1f4fffff", "#1f4fffff")),
            ch.POSE_TOPIC: fl.BaseRendererPoseTopicSettings(visible=True, type="arrow", arrow_scale=(0.4, 0.08, 0.08),
                                                            color="#e02020ff"),
            ch.CHOICE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        }))
    fpv = fl.ImagePanel(title="first-person image", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic=ch.FPV_TOPIC)))
    local_map = fl.ImagePanel(title="local map (heading up)",
                              config=fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic=ch.LOCAL_MAP_TOPIC)))
    probs = fl.PlotPanel(title="the planner's probabilities of the 13 actions", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{ch.DECISION_TOPIC}.probs[{k}]", label=action_label(k), enabled=True,
                             timestamp_method="receiveTime") for k in range(NUM_ACTIONS)],
        min_y_value=0.0, max_y_value=1.0, show_legend=True, legend_display="left", x_axis_val="timestamp"))
    episode = fl.RawMessagesPanel(title="episode", config=fl.RawMessagesConfig(topic_path=ch.EPISODE_TOPIC))
    return fl.Layout(content=fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=2, content=scene),
            fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
                fl.SplitItem(content=fpv), fl.SplitItem(content=local_map)])),
        ])),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=3, content=probs), fl.SplitItem(proportion=1, content=episode)])),
    ]))


def layout_text() -> str:
    """The layout as the file holds it: indented JSON, one trailing newline."""
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only check that the file is current (exit 1 if not)")
    a = ap.parse_args(argv)
    text = layout_text()
    if a.check:
        current = LAYOUT_PATH.is_file() and LAYOUT_PATH.read_text() == text
        print(f"{LAYOUT_PATH} is {'current' if current else 'out of date: run python -m services.record.layout'}")
        return 0 if current else 1
    LAYOUT_PATH.parent.mkdir(parents=True, exist_ok=True)
    LAYOUT_PATH.write_text(text)
    print(f"wrote {LAYOUT_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
