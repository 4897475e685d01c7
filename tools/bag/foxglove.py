"""A Foxglove Studio layout for a run's bag (written beside it as `foxglove_layout.json`):
a 3-D panel (the robot from /robot_description and /tf, the task frames and their
`NAME_setpoint` frames), and plots of the tank E_t with E_min, the valves alpha and sigma,
each task's error, and the commanded torques |tau_j| with the torque bounds where the spec has
them. Import it in Foxglove (Layouts > Import from file) and open the bag's .mcap file. The
message paths are the bag's own field names (tests/test_bags.py checks each against the bag);
the layout has not been opened in Foxglove here (no display on the build machine)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec, diag_layout

from .messages import field_name
from .write import DIAG_TOPIC, JOINT_STATES


def _series(path: str, label: str) -> dict:
    return {"value": path, "enabled": True, "timestampMethod": "headerStamp", "label": label}


def layout(spec: Spec) -> dict:
    names = {s.name for s in diag_layout(spec)}
    d = DIAG_TOPIC
    plots = {
        "Plot!tank": {"title": "tank E_t [J]", "paths": [_series(f"{d}.tank_energy", "E_t")] + (
            [_series(f"{d}.storage", "S")] if "storage" in names else []),
            "referenceLines": [] if spec.tank is None else [{"value": spec.tank.E_min, "color": "#888888"}]},
        "Plot!valves": {"title": "valves alpha, sigma [1]", "paths": [_series(f"{d}.alpha", "alpha"),
                                                                       _series(f"{d}.hierarchy_valve", "sigma")]},
        "Plot!errors": {"title": "task errors (diag err_NAME) [m, rad]", "paths": [
            _series(f"{d}.{field_name(s.name)}" + ("" if s.size == 1 else f"[{i}]"),
                    s.name[4:] + ("" if s.size == 1 else f"[{i}]"))
            for s in diag_layout(spec) if s.name.startswith("err_") for i in range(s.size)]},
        "Plot!torque": {"title": "commanded torque [Nm]", "paths": [
            _series(f"{JOINT_STATES}.effort[{j}]", name) for j, name in enumerate(robot_for(spec.robot).joint_names)],
            "referenceLines": [] if spec.limits is None or spec.limits.torque is None else
            [{"value": sign * float(b), "color": "#cc4444"} for b in sorted(set(spec.limits.torque.tolist()))
             if math.isfinite(b) for sign in (1.0, -1.0)]},  # an unbounded joint has no line (JSON has no inf)
    }
    for cfg in plots.values():
        cfg.update({"showLegend": True, "isSynced": True, "xAxisVal": "timestamp"})
    three_d = {"3D!robot": {"followTf": "world", "scene": {}, "topics": {"/robot_description": {"visible": True},
                                                                         "/tf": {"visible": True}},
                            "transforms": {"showLabel": True}, "layers": {}}}
    return {
        "configById": {**three_d, **plots},
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"direction": "row", "first": "3D!robot", "splitPercentage": 45,
                   "second": {"direction": "column", "first": {"direction": "column", "first": "Plot!tank",
                                                               "second": "Plot!valves"},
                              "second": {"direction": "column", "first": "Plot!errors", "second": "Plot!torque"}}},
    }


def write_layout(spec: Spec, bag: Path) -> Path:
    path = Path(bag) / "foxglove_layout.json"
    path.write_text(json.dumps(layout(spec), indent=2, allow_nan=False) + "\n")
    return path
