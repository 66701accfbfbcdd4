"""Write the Foxglove layouts for crn-hil recordings (run: python layouts/make_layouts.py).

* crn-hil.json      — the Foxglove app's layout file format (Layouts > Import from file);
* crn-hil.sdk.json  — the same views in foxglove-sdk's ``foxglove.layouts`` format: the
  layout every recording with views holds as its ``foxglove.layout`` metadata record
  (``crn_hil.io.log.layout``), here for the default scenario's 5 nodes.
Paths follow the topic table in docs/recording.md.
"""

from __future__ import annotations

import json
from pathlib import Path

from crn_hil.io.log.layout import NODE_SERIES, foxglove_layout

NODES = 5
HERE = Path(__file__).parent
COLORS = ["#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7"]


def series(path: str, label: str, i: int = 0) -> dict:
    return {
        "value": path,
        "label": label,
        "enabled": True,
        "color": COLORS[i % len(COLORS)],
        "timestampMethod": "receiveTime",
    }


def plots() -> dict[str, dict]:
    return {
        "Plot!sinr": {
            "title": "SINR per node (estimated, dB)",
            "paths": [
                series(f"/viz/scalars.sinr_est_db[{m}]", f"node {m}", m) for m in range(NODES)
            ],
            "xAxisVal": "timestamp",
            "showLegend": True,
        },
        "Plot!channel": {
            "title": "channel per node",
            "paths": [series(f"/viz/scalars.channel[{m}]", f"node {m}", m) for m in range(NODES)],
            "xAxisVal": "timestamp",
            "showLegend": True,
        },
        "Plot!feedback": {
            "title": "F_a: feedback values per node per frame (running mean)",
            "paths": [series("/viz/scalars.feedback_avg", "F_a")],
            "xAxisVal": "timestamp",
        },
        "Plot!regret": {
            "title": "regret",
            "paths": [
                series("/viz/scalars.regret", "per frame", 0),
                series("/viz/scalars.cumulative_regret", "cumulative", 1),
            ],
            "xAxisVal": "timestamp",
        },
        "Plot!error": {
            "title": "CC position error (m, vs truth)",
            "paths": [series("/viz/scalars.position_error_m", "error")],
            "xAxisVal": "timestamp",
        },
    }


def app_layout() -> dict:
    config = {
        "3D!scene": {
            "followTf": "world",
            "topics": {"/viz/scene": {"visible": True}},
            "cameraState": {
                "distance": 16000,
                "targetOffset": [5000, 5000, 0],
                "phi": 0,
                "thetaOffset": 0,
                "perspective": False,
            },
        },
        "Image!rd0": {"imageMode": {"imageTopic": "/viz/node/0/range_doppler"}},
        "Image!rd1": {"imageMode": {"imageTopic": "/viz/node/1/range_doppler"}},
        "RawMessages!state": {"topicPath": "/cc/state"},
        "StateTransitions!nodes": {
            "paths": [
                series(f"/viz/scalars.{field}[{m}]", f"node {m} {what}", m)
                for m in range(NODES)
                for field, what in NODE_SERIES
            ],
        },
        "Log!events": {"topicToRender": "/viz/events", "minLogLevel": 2},
        **plots(),
    }
    views = {
        "direction": "row",
        "splitPercentage": 45,
        "first": {
            "direction": "column",
            "first": "3D!scene",
            "second": {"direction": "row", "first": "Image!rd0", "second": "Image!rd1"},
            "splitPercentage": 65,
        },
        "second": {
            "direction": "column",
            "first": {"direction": "column", "first": "Plot!sinr", "second": "Plot!channel"},
            "second": {
                "direction": "column",
                "first": {"direction": "row", "first": "Plot!feedback", "second": "Plot!regret"},
                "second": {
                    "direction": "row",
                    "first": "Plot!error",
                    "second": "RawMessages!state",
                },
            },
        },
    }
    layout = {
        "direction": "row",
        "splitPercentage": 75,
        "first": views,
        "second": {
            "direction": "column",
            "first": "StateTransitions!nodes",
            "second": "Log!events",
        },
    }
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": layout,
    }


if __name__ == "__main__":
    (HERE / "crn-hil.json").write_text(json.dumps(app_layout(), indent=2) + "\n")
    sdk = json.loads(foxglove_layout(NODES))
    (HERE / "crn-hil.sdk.json").write_text(json.dumps(sdk, indent=2) + "\n")
    print("wrote", HERE / "crn-hil.json", "and", HERE / "crn-hil.sdk.json")
