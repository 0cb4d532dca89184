"""A Foxglove layout for a fleet's derived channels: the same live (the viewer) and for a recording.

Built with ``foxglove.layouts`` (the SDK's own model of the app's layout
file), so that what it names are the channels the viewer and the recorder
write: a 3D panel in the ``world`` frame with the scene
(``/derived/<fleet>/paths``: reference paths, robots, trails) and the
transforms, a Plot of each robot's position error and heading error, and a
Log panel on ``/derived/<fleet>/log``. A robot's errors are on the channel
its odometry makes them: its item of ``/derived/<fleet>/errors`` when the
robot-sim sends it batched, ``/derived/<fleet>/<robot>/errors`` when it
talks on its own keys (an outside or a ROS 2 robot, or any with wire
``robot``).
``docs/foxglove-layout.json`` is this layout for the demo fleet.
"""

from __future__ import annotations

import json

import foxglove.layouts as fl

from ...schemas.config import RobotSpec
from ...schemas.fleet import FleetConfig
from ...schemas.settings import Wire
from ..logs.layout import WORLD_FRAME, derived_topic, fleet_derived_topic, log_topic, paths_topic

PLOTTED_ROBOTS = 8
"""Robots given a series of their own in the Plot (a larger fleet: the first ones; add more in the app)."""


def on_own_keys(spec: RobotSpec, wire: Wire) -> bool:
    """Whether a robot's odometry, and so the errors derived from it, comes on its own keys: an outside robot and
    the ROS 2 adapter publish each robot's own, the robot-sim batches its robots unless its wire is ``robot``."""
    return not spec.simulated or wire == "robot"


def errors_path(fleet: FleetConfig, spec: RobotSpec, wire: Wire) -> str:
    """The message path of one robot's errors (a ``zentrack.TrackingErrors``), on the channel they arrive on."""
    if on_own_keys(spec, wire):
        return derived_topic(fleet.name, spec.id, "errors")
    return f'{fleet_derived_topic(fleet.name, "errors")}.items[:]{{robot_id=="{spec.id}"}}'


def error_series(fleet: FleetConfig, wire: Wire = "columns") -> list[str]:
    """The Plot's message paths: each plotted robot's position error, then each one's heading error."""
    robots = [errors_path(fleet, spec, wire) for spec in fleet.robots[:PLOTTED_ROBOTS]]
    return [f"{path}.position_error" for path in robots] + [f"{path}.e_theta" for path in robots]


def foxglove_layout(fleet: FleetConfig, wire: Wire = "columns") -> fl.Layout:
    """3D (world frame) on the left; the errors' Plot above the safety states' Log on the right."""
    three_dee = fl.ThreeDeePanel(
        title=f"{fleet.name}: robots, paths, trails",
        config=fl.ThreeDeeConfig(
            follow_tf=WORLD_FRAME,
            follow_mode="follow-none",
            camera_state=fl.ThreeDeeCameraState(perspective=False, distance=40.0),
            topics={paths_topic(fleet.name): fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        ),
    )
    plot = fl.PlotPanel(
        title="tracking errors: position (m), heading (rad)",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=path, enabled=True, timestamp_method="receiveTime")
                for path in error_series(fleet, wire)
            ],
            show_legend=True,
            time_window_mode="sliding",
            following_view_width=30.0,
        ),
    )
    log = fl.LogPanel(
        title="safety states", config=fl.LogConfig(topic_to_render=log_topic(fleet.name), min_log_level=1)
    )
    right = fl.SplitContainer(
        direction="column", items=[fl.SplitItem(proportion=2, content=plot), fl.SplitItem(proportion=1, content=log)]
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[fl.SplitItem(proportion=3, content=three_dee), fl.SplitItem(proportion=2, content=right)],
        )
    )


def layout_text(fleet: FleetConfig, wire: Wire = "columns") -> str:
    """The layout as the file the app imports (indented, so that a change reads well in a diff)."""
    return json.dumps(json.loads(foxglove_layout(fleet, wire).to_json()), indent=2) + "\n"
