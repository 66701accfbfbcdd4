"""The Foxglove layout of a recording, in foxglove-sdk's ``foxglove.layouts`` format.

``foxglove_layout(nodes)`` builds the views of a run with ``nodes`` nodes: the 3D scene and
node 0's range-Doppler map; plots of SINR and channel per node, F_a, regret and position
error; a State Transitions panel of each node's state, dwell mode (where it aimed: its own
track, its search, a cue) and channel; the Log panel of the events. A recording with views
holds it as the metadata record ``foxglove.layout`` (one key, ``""``, whose value is the
layout's JSON), the record foxglove-sdk's ``MCAPWriter.write_layout`` writes;
``layouts/make_layouts.py`` writes the same layout for the default scenario into
``layouts/``.
"""

from __future__ import annotations

import json
from collections import Counter
from typing import Any

from crn_hil.io.log import topics

LAYOUT_METADATA_NAME = "foxglove.layout"
LAYOUT_KEY = ""
#: the State Transitions panel's series per node: (plot-scalar field, label)
NODE_SERIES = (("node_state", "state"), ("dwell_mode", "aim"), ("channel", "channel"))


def _scalar(field: str) -> str:
    return f"{topics.SCALARS}.{field}"


def _plot(title: str, paths: list[tuple[str, str]]) -> Any:
    import foxglove.layouts as fl  # only a writer of the views loads foxglove-sdk

    series = [fl.PlotSeries(value=v, label=label) for v, label in paths]
    return fl.SplitItem(
        proportion=1, content=fl.PlotPanel(title=title, config=fl.PlotConfig(paths=series))
    )


def _scene_column() -> Any:
    import foxglove.layouts as fl  # only a writer of the views loads foxglove-sdk

    scene = fl.ThreeDeePanel(
        config=fl.ThreeDeeConfig(
            follow_tf="world",
            topics={topics.SCENE: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        )
    )
    image = fl.ImagePanel(
        config=fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic=topics.range_doppler(0)))
    )
    return fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=2, content=scene),
            fl.SplitItem(proportion=1, content=image),
        ],
    )


def _plot_column(nodes: range) -> Any:
    import foxglove.layouts as fl  # only a writer of the views loads foxglove-sdk

    return fl.SplitContainer(
        direction="column",
        items=[
            _plot(
                "SINR per node (dB)", [(_scalar(f"sinr_est_db[{m}]"), f"node {m}") for m in nodes]
            ),
            _plot("channel per node", [(_scalar(f"channel[{m}]"), f"node {m}") for m in nodes]),
            _plot("F_a", [(_scalar("feedback_avg"), "F_a")]),
            _plot(
                "regret",
                [(_scalar("regret"), "regret"), (_scalar("cumulative_regret"), "cumulative")],
            ),
            _plot("position error (m)", [(_scalar("position_error_m"), "error")]),
        ],
    )


def _event_column(nodes: range) -> Any:
    import foxglove.layouts as fl  # only a writer of the views loads foxglove-sdk

    series = [
        fl.StateTransitionsSeries(value=_scalar(f"{field}[{m}]"), label=f"node {m} {what}")
        for m in nodes
        for field, what in NODE_SERIES
    ]
    states = fl.StateTransitionsPanel(
        title="node state, aim and channel", config=fl.StateTransitionsConfig(paths=series)
    )
    log = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render=topics.EVENTS))
    return fl.SplitContainer(
        direction="column",
        items=[fl.SplitItem(proportion=1, content=states), fl.SplitItem(proportion=1, content=log)],
    )


def foxglove_layout(nodes: int) -> str:
    """The layout of a run with ``nodes`` nodes, as foxglove-sdk's ``Layout.to_json()``."""
    import foxglove.layouts as fl

    m = range(nodes)
    columns = [_scene_column(), _plot_column(m), _event_column(m)]
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row", items=[fl.SplitItem(proportion=1, content=c) for c in columns]
        )
    ).to_json()


def layout_metadata(nodes: int) -> dict[str, str]:
    """The ``foxglove.layout`` metadata record of a run with ``nodes`` nodes."""
    return {LAYOUT_KEY: foxglove_layout(nodes)}


def describe_layout(record: dict[str, str]) -> str:
    """The panels of a ``foxglove.layout`` record (e.g. ``9 panels (ThreeDee, Plot x5, ...)``),
    or why they cannot be read; a crafted record gives a text, never an exception."""

    def walk(node, depth: int = 0) -> list[str]:
        if depth > 64:
            raise ValueError("nested too deep")
        if isinstance(node, list):
            return [t for x in node for t in walk(x, depth + 1)]
        if not isinstance(node, dict):
            return []
        own = [str(node.get("panelType"))] if node.get("type") == "panel" else []
        inner = [v for k, v in node.items() if k != "config"]
        return own + [t for v in inner for t in walk(v, depth + 1)]

    try:
        found = Counter(walk(json.loads(record.get(LAYOUT_KEY, ""))))
    except (ValueError, RecursionError) as exc:
        return f"UNREADABLE ({str(exc)[:60]})"
    listed = ", ".join(f"{t} x{n}" if n > 1 else t for t, n in found.items())
    return f"{sum(found.values())} panels ({listed})"
