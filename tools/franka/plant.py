"""franky-sim's physics without its protocol: its MJCF as a plant for `tankctl simulate`.

`franky_plant_xml()` is the simulator's arm (franky-sim's `fr3.xml`: MuJoCo Menagerie's FR3
with joint damping, armature and frictionloss, and the Franka hand) made standalone:
meshes dropped (every body has an explicit inertial; meshes only shape looks and
contacts), the finger joints removed so the fingers are part of the hand (the controller's
model locks them too), and the finger tendon, equality, actuators and keyframe removed.

`write_franky_plant(path)` writes it for `tankctl simulate SPEC --plant-mjcf PATH`, which
runs the scenario on it with the controller's torque (its own g(q) included) applied
directly. Compared with the protocol run, what differs is what the protocol and the robot
side add: one cycle of latency, the robot's gravity compensation (franky-sim's own model
of the arm and hand instead of the controller's g), the fingers' servo, the move to q0
before the run, and the integrator (RK4 there, franky-sim's implicitfast here).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from tankctl.errors import TankctlError
from tankctl.spec.model import Spec
from tankctl.tools.sim.record import Run


def _franky_mjcf_path():
    import importlib.util

    found = importlib.util.find_spec("franky_sim")
    if found is None or not found.submodule_search_locations:
        raise TankctlError("franky-sim is not installed; install it with pip install 'tankctl[franka]'")
    return Path(next(iter(found.submodule_search_locations))) / "assets" / "fr3.xml"


def franky_plant_xml(joint_names: list[str] | None = None) -> str:
    """The standalone plant MJCF (see the module docstring) as a string; `joint_names`: the
    spec's names for fr3_joint1..7 (a Panda spec calls them panda_joint1..7; plants match
    joints by name)."""
    root = ET.parse(_franky_mjcf_path()).getroot()
    if joint_names is not None:
        rename = {f"fr3_joint{k + 1}": name for k, name in enumerate(joint_names)}
        for joint in root.iter("joint"):
            if joint.get("name") in rename:
                joint.set("name", rename[joint.get("name")])
    for parent in list(root.iter()):
        for child in list(parent):
            drop = (child.tag == "mesh" or (child.tag == "geom" and "mesh" in child.attrib)
                    or (child.tag == "joint" and child.get("class") == "finger")
                    or child.tag in ("actuator", "tendon", "equality", "keyframe"))
            if drop:
                parent.remove(child)
    compiler = root.find("compiler")
    if compiler is not None:
        compiler.attrib.pop("meshdir", None)
    return ET.tostring(root, encoding="unicode")


def write_franky_plant(path: Path, load=None, joint_names: list[str] | None = None) -> Path:
    """Write the standalone plant MJCF to `path`, for `tankctl simulate --plant-mjcf PATH`;
    `load` (tankctl.tools.franka.load.FrankaLoad): a body it carries at the flange, as the
    server's arm carries it (`serve --payload`); `joint_names`: see franky_plant_xml."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = franky_plant_xml(joint_names)
    if load is not None:  # merge_into_link7 leaves a zero load out
        from .load import merge_into_link7

        root = ET.fromstring(text)
        merge_into_link7(root, "fr3_link7", load.mass_kg, load.com_flange_m, load.inertia_flange_kgm2)
        text = ET.tostring(root, encoding="unicode")
    path.write_text(text)
    return path


def simulate_on_franky_plant(spec: Spec, mjcf: Path, duration: float | None = None, progress: bool = False) -> Run:
    """`tankctl simulate SPEC --plant-mjcf MJCF` for one law: the controller's torque applied
    directly to the plant (RK4 at the sample time), no protocol."""
    from tankctl.tools.sim.loop import run
    from tankctl.spec.plant import plant_of

    return run(spec, "generated", duration, progress, plant=plant_of(spec, {"mjcf": str(mjcf)}))


def compare(protocol: Run, simulated: Run) -> dict[str, object]:
    """How a protocol run and the simulate run of the same law differ: max |dq| per joint
    [rad] over the common samples and the final task errors of both."""
    from tankctl.tools.sim.metrics import final_errors

    n = min(len(protocol.t), len(simulated.t))
    return {"max_abs_dq": np.abs(protocol.q[:n] - simulated.q[:n]).max(axis=0),
            "final_protocol": final_errors(protocol), "final_simulate": final_errors(simulated)}


def comparison_markdown(spec: Spec, rows: dict[str, dict], command: str) -> str:
    from tankctl.tools.sim.metrics import _fmt_error

    head = ["method", "max abs q difference [rad]"] + [f"final error {t.name}: protocol / simulate" for t in spec.tasks]
    lines = [f"## {spec.name}: protocol run vs `tankctl simulate` on the same MJCF", "",
             f"`{command}`: the controller's torque applied directly (RK4), no protocol; the "
             "protocol run adds one cycle of latency, the robot's gravity model, the move to q0 and "
             "the fingers' servo.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, c in rows.items():
        errs = [f"{_fmt_error(t, a)} / {_fmt_error(t, b)}"
                for t, a, b in zip(spec.tasks, c["final_protocol"], c["final_simulate"])]
        lines.append("| " + " | ".join([m, f"{float(np.max(c['max_abs_dq'])):.3g}"] + errs) + " |")
    return "\n".join(lines) + "\n"
