"""Contact scenes (spec key `scenario.scene`): a surface the simulator adds to the plant.

`table`: a flat, horizontal box (its top normal is world +z) that a *probe* on the robot
touches: a sphere of `probe_radius` on the robot frame `frame` (default: the frame of the
first task with a commanded force, else of the first position task). The scene is placed
from the robot's own geometry: at q0 the table's top lies `gap` below the probe's lowest
point, centred under it, `size` wide. Only the probe touches the table (the robot's other
links pass through it): a press, wipe or insertion study is about the tool, not the arm.

Contact is MuJoCo's soft contact (tools/sim/scene): `timeconst` and `dampratio` are its
solref (the contact's stiffness as the time constant of its restoring motion; smaller is
stiffer), `friction` its sliding coefficient (default 0: with friction, a probe sliding
along the table makes and breaks contact at micrometre height from one sample to the next,
so the force comes as spikes whose mean over 0.1 s is the press force; without it the force
is smooth). `removed_at`: the table vanishes at that time (contact loss). The scene is part of the scenario, which the controller never sees: the
controller's hash and its compiled C are the same with or without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..errors import SpecError, UnknownNameError

TYPES = ("table",)
DEFAULT_GAP_M = 0.01
DEFAULT_PROBE_RADIUS_M = 0.01
DEFAULT_SIZE_M = 0.6
DEFAULT_TIMECONST_S = 0.02  # MuJoCo's default solref
DEFAULT_DAMPRATIO = 1.0
DEFAULT_FRICTION = 0.0  # frictionless: MuJoCo's soft frictional contact chatters when the probe slides
MIN_TIMECONST_STEPS = 2  # MuJoCo's contact is stable for solref time constants >= 2 time steps

_num = {"type": "number"}

SCENE_SCHEMA: dict = {
    "type": "object",
    "description": "a contact surface in the simulated plant (tankctl simulate, tankctl franka --sim); placed from "
                   "the robot's geometry at q0; it runs on the controller's own model, so not beside a plant: "
                   "section; removed_at is checked against scenario.duration (a shorter --duration ends the run "
                   "before the removal)",
    "additionalProperties": False,
    "required": ["type"],
    "properties": {
        "type": {"enum": list(TYPES), "description": "table: a horizontal surface below a probe on the robot"},
        "frame": {"type": "string", "description": "robot frame carrying the probe sphere (default: the first "
                  "force task's frame, else the first position task's)"},
        "probe_radius": {**_num, "description": "radius of the probe sphere [m], in (0, 0.5] (default "
                         f"{DEFAULT_PROBE_RADIUS_M})"},
        "gap": {**_num, "description": "distance from the probe's lowest point at q0 down to the table top [m], "
                f"in [0, 1] (default {DEFAULT_GAP_M})"},
        "size": {**_num, "description": f"edge length of the square table top [m], in (0, 10] (default {DEFAULT_SIZE_M})"},
        "timeconst": {**_num, "description": "MuJoCo contact stiffness as the solref time constant [s], >= 2 "
                      f"sample times; smaller is stiffer (default {DEFAULT_TIMECONST_S})"},
        "dampratio": {**_num, "description": "MuJoCo contact damping ratio (solref), in (0, 100] (default "
                      f"{DEFAULT_DAMPRATIO})"},
        "friction": {**_num, "description": f"sliding friction coefficient, in [0, 10] (default {DEFAULT_FRICTION}: "
                     "with friction a sliding probe chatters in MuJoCo's soft contact)"},
        "removed_at": {**_num, "description": "time at which the table vanishes [s], in (0, scenario.duration) "
                       "(default: never)"},
    },
}


@dataclass(frozen=True)
class TableScene:
    frame: str  # robot frame carrying the probe
    probe_radius_m: float
    gap_m: float  # probe's lowest point at q0 -> table top
    size_m: float  # edge of the square top
    timeconst_s: float  # MuJoCo solref[0]
    dampratio: float  # MuJoCo solref[1]
    friction: float  # sliding
    removed_at_s: float | None  # contact loss time; None: never
    type = "table"


def _default_frame(tasks) -> str | None:
    for t in tasks:
        if t.force is not None and t.frame is not None:
            return t.frame
    return next((t.frame for t in tasks if t.type == "position"), None)


def parse_scene(raw: Any, robot, tasks, duration_s: float, sample_time_s: float,
                plant: Any = None) -> TableScene | None:
    """The parsed `scenario.scene` (None without one); SpecError naming the bad field.
    `plant`: the spec's plant section (a scene runs on the controller's own model only)."""
    if raw is None:
        return None
    f = "scenario.scene"
    if plant:
        raise SpecError(f, raw.get("type"), f"no scene beside a plant: section (here plant.{next(iter(plant))}): the "
                        "scene runs on the controller's own model; remove one of the two")
    frame = raw.get("frame", _default_frame(tasks))
    if frame is None:
        raise SpecError(f"{f}.frame", "<missing>", "a robot frame for the probe (the spec has no position task "
                        "whose frame could be the default)")
    moving = [fr.name for fr in robot.model.frames if fr.parentJoint != 0]
    if frame not in moving:
        if frame in [fr.name for fr in robot.model.frames]:
            raise SpecError(f"{f}.frame", frame, "a frame that moves with the robot (this one is fixed to its base); "
                            f"e.g. {moving[-1]!r}")
        raise UnknownNameError("frame", frame, moving, f"{f}.frame")

    def number(key: str, default: float, ok, valid: str) -> float:
        value = raw.get(key, default)
        x = float(value)
        if not (math.isfinite(x) and ok(x)):
            raise SpecError(f"{f}.{key}", value, valid)
        return x

    min_tc = MIN_TIMECONST_STEPS * sample_time_s
    removed = raw.get("removed_at")
    if removed is not None:
        removed = number("removed_at", 0.0, lambda x: 0.0 < x < duration_s,
                         f"a time in (0, scenario.duration = {duration_s:g}) [s], or no key (never)")
    return TableScene(
        frame=frame,
        probe_radius_m=number("probe_radius", DEFAULT_PROBE_RADIUS_M, lambda x: 0 < x <= 0.5, "a radius in (0, 0.5] [m]"),
        gap_m=number("gap", DEFAULT_GAP_M, lambda x: 0 <= x <= 1.0, "a distance in [0, 1] [m]"),
        size_m=number("size", DEFAULT_SIZE_M, lambda x: 0 < x <= 10.0, "an edge length in (0, 10] [m]"),
        timeconst_s=number("timeconst", DEFAULT_TIMECONST_S, lambda x: min_tc <= x <= 10.0,
                           f"a time constant in [{min_tc:g}, 10] [s] (at least {MIN_TIMECONST_STEPS} sample times: "
                           "MuJoCo's contact is unstable below)"),
        dampratio=number("dampratio", DEFAULT_DAMPRATIO, lambda x: 0 < x <= 100.0, "a damping ratio in (0, 100]"),
        friction=number("friction", DEFAULT_FRICTION, lambda x: 0 <= x <= 10.0, "a coefficient in [0, 10]"),
        removed_at_s=removed,
    )
