"""TwinLift's Foxglove layout: a 3D panel, swing-angle and error plots, the log panel.

The layout is built with the Foxglove SDK's layout classes (``foxglove.layouts``)
and shipped as ``docs/foxglove/twinlift-layout.json``; import it in Foxglove
(Layouts -> Import from file) and open a log or ``ws://127.0.0.1:8765``.
``python -m groundstation.flightlog.layout > docs/foxglove/twinlift-layout.json``
writes it again (a test checks that the shipped file is this one).
"""

from __future__ import annotations

import json
import sys

import foxglove.layouts as fl

from groundstation.flightlog import scene
from groundstation.flightlog import schema as logschema

__all__ = ["twinlift_layout", "layout_json"]

_BLUE, _ORANGE, _GREY = "#1f77b4", "#ff7f0e", "#7f7f7f"


def _series(path: str, label: str, colour: str, dashed: bool = False) -> fl.PlotSeries:
    return fl.PlotSeries(
        value=path,
        label=label,
        color=colour,
        line_style="dashed" if dashed else "solid",
        timestamp_method="receiveTime",
    )


def _plot(title: str, series: list[fl.PlotSeries]) -> fl.PlotPanel:
    return fl.PlotPanel(
        title=title,
        config=fl.PlotConfig(paths=series, show_legend=True, legend_display="top", is_synced=True),
    )


def twinlift_layout() -> fl.Layout:
    """The layout (see the module docstring)."""
    out = logschema.CONTROL_OUTPUT_TOPIC
    three_d = fl.ThreeDeePanel(
        title="TwinLift: vehicles, cables, cargo (world ENU)",
        config=fl.ThreeDeeConfig(
            follow_tf="world",
            camera_state=fl.ThreeDeeCameraState(
                distance=9.0, perspective=True, phi=55.0, theta_offset=45.0, target=(0, 0, 1.5)
            ),
            topics={
                scene.SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                scene.ESTIMATES_TOPIC: fl.BaseRendererPosesTopicSettings(
                    visible=True, type="axis", axis_scale=0.4
                ),
                scene.TRUTH_POSES_TOPIC: fl.BaseRendererPosesTopicSettings(visible=False),
            },
        ),
    )
    swing = _plot(
        "swing angle θs (rad)",
        [
            _series(f"{logschema.SWING_TOPIC}.swing_angle", "θs measured", _BLUE),
            _series(f"{logschema.TRUTH_TOPIC}.swing_angle", "θs truth", _GREY, dashed=True),
        ],
    )
    errors = _plot(
        "position errors e = ξ - ξd (m)",
        [
            _series(f"{out}.error[{k}]", f"e{1 + k // 3} {'xyz'[k % 3]}", colour, dashed=k >= 3)
            for k, colour in zip(
                range(6),
                ("#d62728", "#2ca02c", "#1f77b4", "#d62728", "#2ca02c", "#1f77b4"),
                strict=True,
            )
        ],
    )
    log = fl.LogPanel(
        title="mission events",
        config=fl.LogConfig(topic_to_render=scene.LOG_TOPIC, min_log_level=1, show_name=False),
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=3, content=three_d),
                fl.SplitItem(
                    proportion=2,
                    content=fl.SplitContainer(
                        direction="column",
                        items=[
                            fl.SplitItem(content=swing),
                            fl.SplitItem(content=errors),
                            fl.SplitItem(proportion=0.7, content=log),
                        ],
                    ),
                ),
            ],
        )
    )


def layout_json() -> str:
    """The layout as the JSON text shipped in the repository (indented, sorted)."""
    return json.dumps(json.loads(twinlift_layout().to_json()), indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":  # pragma: no cover - writes the shipped file
    sys.stdout.write(layout_json())
