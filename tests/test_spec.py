"""Bad specs: each gets an error naming the field, the value and what would be valid;
the CLI exits with status 2 and prints no traceback."""

from __future__ import annotations

import copy
import subprocess
import sys

import pytest
import yaml

from tankctl.errors import SpecError, TankctlError, UnknownNameError
from tankctl.spec.load import load_spec, parse_spec, resolve_spec_path


@pytest.fixture(scope="module")
def panda_raw():
    return yaml.safe_load(resolve_spec_path("panda_paper").read_text())


def _bad(raw, edit):
    raw = copy.deepcopy(raw)
    edit(raw)
    return raw


CASES = {
    "unknown robot": (lambda r: r["robot"].update(name="pandaa"), UnknownNameError, ["robot.name", "'pandaa'", "panda", "ur5"]),
    "unknown frame": (lambda r: r["tasks"][0].update(frame="hand"), UnknownNameError, ["tasks[0].frame", "'hand'", "panda_hand_tcp"]),
    "unknown joint": (lambda r: r["tasks"][3].update(joint="joint1"), UnknownNameError, ["tasks[3].joint", "'joint1'", "panda_joint1"]),
    "unknown locked joint": (lambda r: r["robot"].update(lock=["finger"]), UnknownNameError, ["robot.lock", "'finger'", "panda_finger_joint1"]),
    "dimensions": (lambda r: r["tasks"].pop(3), SpecError, ["tasks", "x1=2, x2=1, x3=3", "n = 7", "sum to 6"]),
    "singular at q0": (lambda r: r["tasks"][1].update(axes={"select": ["x"]}, frame="panda_hand_tcp") or r["tasks"][0].update(axes={"select": ["x", "y"]}),
                       SpecError, ["tasks", "x1, x2", "non-singular at q0", "smallest singular value"]),
    "K not SPD": (lambda r: r["tasks"][0].update(K=[300, -1]), SpecError, ["tasks[0].K", "[300, -1]", "positive definite"]),
    "K not symmetric": (lambda r: r["tasks"][0].update(K=[[300, 1], [0, 300]]), SpecError, ["tasks[0].K", "symmetric"]),
    "D not SPD": (lambda r: r["tasks"][1].update(D=0), SpecError, ["tasks[1].D", "0", "positive definite"]),
    "K wrong size": (lambda r: r["tasks"][2].update(K=[1, 2]), SpecError, ["tasks[2].K", "3 per-axis values"]),
    "saturation <= 0": (lambda r: r["tasks"][0].update(saturation=0), SpecError, ["tasks[0].saturation", "0", "> 0"]),
    "E0 < E_min": (lambda r: r["tank"].update(E0=0.5), SpecError, ["tank.E0", "0.5", ">= E_min = 1.0"]),
    "E_min <= 0": (lambda r: r["tank"].update(E_min=0.0, E0=1.0), SpecError, ["tank.E_min", "0.0", "> 0"]),
    "delta_alpha < 0": (lambda r: r["tank"].update(delta_alpha=-0.1), SpecError, ["tank.delta_alpha", "-0.1", ">= 0"]),
    "beta > 1": (lambda r: r["tasks"][1].update(beta=1.5), SpecError, ["tasks[1].beta", "1.5", "[0, 1]"]),
    "beta < 0": (lambda r: r["tasks"][1].update(beta=-0.1), SpecError, ["tasks[1].beta", "-0.1", "[0, 1]"]),
    "E_max <= E_min": (lambda r: r["tank"].update(E_max=1.0), SpecError, ["tank.E_max", "1.0", "> E_min"]),
    "anisotropic orientation": (lambda r: r["tasks"][2].update(K=[100, 50, 100]), SpecError, ["tasks[2].K", "isotropic", "not supported"]),
    "unknown method": (lambda r: r.update(method="passive"), SpecError, ["method", "'passive'", "classical | previous | proposed"]),
    "unknown task type": (lambda r: r["tasks"][0].update(type="pose"), SpecError, ["tasks[0].type", "'pose'", "position | orientation | joint"]),
    "unknown key": (lambda r: r["tasks"][0].update(stiffness=3), SpecError, ["tasks[0].stiffness", "no such key here", "valid keys are D, K, K_P"]),
    "missing K": (lambda r: r["tasks"][0].pop("K"), SpecError, ["tasks[0].K: missing", "stiffness"]),
    "q0 length": (lambda r: r.update(q0=[0, 0]), SpecError, ["q0", "7 joint values"]),
    "sample time": (lambda r: r.update(sample_time=0), SpecError, ["sample_time", "> 0"]),
    "tank missing": (lambda r: r.pop("tank"), SpecError, ["tank", "tank section", "proposed"]),
    "K_P missing for previous": (lambda r: (r.update(method="previous"), r["tasks"][1].pop("K_P")), SpecError, ["tasks[1].K_P", "drift gain"]),
    "saturation with full K": (lambda r: r["tasks"][0].update(K=[[300, 10], [10, 300]]), SpecError, ["tasks[0].K", "diagonal stiffness when saturation"]),
    "duplicate task": (lambda r: r["tasks"][1].update(name="x1"), SpecError, ["tasks[1].name", "'x1'"]),
    "step task unknown": (lambda r: r["scenario"]["steps"][0].update(task="x9"), UnknownNameError, ["scenario.steps[0].task", "'x9'", "x1"]),
    "step offset size": (lambda r: r["scenario"]["steps"][0].update(offset=[1.0]), SpecError, ["scenario.steps[0].offset", "2 values"]),
    "axes not unit": (lambda r: r["tasks"][1].update(axes=[[0, 0, 2]]), SpecError, ["tasks[1].axes", "unit row vectors"]),
    "name not an identifier": (lambda r: r.update(name="Panda-1"), SpecError, ["name", "'Panda-1'"]),
    # Values as the YAML spells them (true, not Python's True), counts in the right number.
    "budget mode on classical": (lambda r: (r.update(method="classical"), r["tank"].update(pays_setpoints=True)),
                                 SpecError, ["tank.pays_setpoints: true is not valid", "false for method 'classical'"]),
    "force size": (lambda r: r["tasks"][1].update(force=[1.0, 2.0]), SpecError,
                   ["tasks[1].force", "expected 1 finite value (one per task coordinate)"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_spec_message(case, panda_raw):
    edit, kind, fragments = CASES[case]
    with pytest.raises(kind) as info:
        parse_spec(_bad(panda_raw, edit))
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, f"{case}: {fragment!r} not in {message!r}"


def test_malformed_yaml_names_the_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: x\nrobot:\n  name: panda\n tasks: [\n")
    with pytest.raises(TankctlError, match=r"malformed YAML at line \d+"):
        load_spec(path)


def test_unknown_spec_name_lists_shipped_specs():
    with pytest.raises(UnknownNameError, match="panda_paper.*|.*double_pendulum_paper"):
        load_spec("no_such_spec")


@pytest.mark.parametrize("args, fragment", [
    (["generate", "no_such_spec"], "unknown spec 'no_such_spec'"),
    (["generate", "BAD"], "line"),
])
def test_cli_exits_2_without_traceback(args, fragment, tmp_path):
    if args[-1] == "BAD":
        bad = tmp_path / "bad.yaml"
        bad.write_text("name: [unclosed\n")
        args = args[:-1] + [str(bad)]
    proc = subprocess.run([sys.executable, "-m", "tankctl.cli", *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert fragment in proc.stderr


def test_paper_specs_parse_with_the_papers_numbers():
    panda = load_spec("panda_paper")
    assert panda.method == "proposed" and panda.n == 7 and [t.dim for t in panda.tasks] == [2, 1, 3, 1]
    assert (panda.tank.E0, panda.tank.E_min, panda.tank.delta_alpha) == (1.8, 1.0, 0.05)
    assert [float(t.K[0, 0]) for t in panda.tasks] == [300, 100, 100, 100]
    assert [t.saturation for t in panda.tasks] == [15, 15, 10, 10]
    pend = load_spec("double_pendulum_paper")
    assert [float(t.K[0, 0]) for t in pend.tasks] == [750, 200]
    assert (pend.tank.E0, pend.tank.E_min, pend.tank.delta_alpha) == (15.0, 1.0, 0.003)


def test_spec_reference_matches_the_schema(request):
    """tools/docs/spec-reference.md is generated from the schema (update: --update-generated)."""
    from pathlib import Path

    from tankctl.spec.reference import render_markdown
    from tankctl.spec.schema import SCHEMA

    doc = Path(__file__).resolve().parents[1] / "tools" / "docs" / "spec-reference.md"
    if request.config.getoption("--update-generated"):
        doc.write_text(render_markdown())
    assert doc.read_text() == render_markdown(), "run `tankctl spec-reference > tools/docs/spec-reference.md`"
    text = doc.read_text()

    def keys(node, path=""):
        for k, child in node.get("properties", {}).items():
            yield f"{path}.{k}" if path else k
            sub = child.get("items") if child.get("type") == "array" and isinstance(child.get("items"), dict) else child
            yield from keys(sub, (f"{path}.{k}" if path else k) + ("[]" if sub is not child else ""))

    for key in keys(SCHEMA):
        assert f"`{key}`" in text, key


def test_example_spec_parses_and_matches_the_paper_spec(tmp_path):
    """`tankctl example-spec` prints a valid spec: the paper's Panda tasks under another name."""
    proc = subprocess.run([sys.executable, "-m", "tankctl.cli", "example-spec"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.count("#") > 30
    path = tmp_path / "mine.yaml"
    path.write_text(proc.stdout)
    mine, paper = load_spec(path), load_spec("panda_paper")
    assert mine.name == "my_robot" and [t.dim for t in mine.tasks] == [t.dim for t in paper.tasks]


def test_example_spec_commented_plant_section_is_valid(tmp_path):
    """Uncommented as its comment says, the example's `plant:` section is a valid plant with
    every feature on (simulate would run it)."""
    import yaml

    from tankctl.spec.plant import plant_of

    text = subprocess.run([sys.executable, "-m", "tankctl.cli", "example-spec"], capture_output=True, text=True,
                          timeout=60).stdout
    block = text[text.index("# plant:"):text.index("# What `tankctl simulate`")]
    lines = [ln[2:] for ln in block.splitlines() if ln.startswith("# ") and not ln.startswith("#   # ")]
    raw = yaml.safe_load(text)
    raw["plant"] = yaml.safe_load("\n".join(lines))["plant"]
    plant = plant_of(parse_spec(raw))
    assert not plant.exact and plant.delay == 1 and plant.torque_rate_Nm_s == 1000.0
    assert plant.noise_q is not None and plant.quant_q is not None and plant.perturbation_pct == 5.0


def test_every_subcommand_has_help():
    from tankctl.cli import parser

    ap = parser()
    sub = next(a for a in ap._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        assert p.description, f"tankctl {name} has no description"
        for action in p._actions:
            if action.dest != "help":
                assert action.help, f"tankctl {name} {action.dest} has no help"


@pytest.mark.parametrize("command", ["check", "generate"])
def test_a_bad_plant_section_fails_every_command_at_load(command, tmp_path, capsys):
    """The plant: section is checked with the rest of the spec (one line, exit 2), not only by
    simulate: a wrong-length per-joint list stops check and generate before any build."""
    import yaml

    from tankctl.cli import main

    raw = load_spec("panda_real_plant").raw
    path = tmp_path / "bad_plant.yaml"
    path.write_text(yaml.safe_dump({**raw, "plant": {**raw["plant"], "armature": [0.1, 0.2]}}))
    args = [command, str(path)] + (["-o", str(tmp_path / "g")] if command == "generate" else [])
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "plant.armature: [0.1, 0.2] is not valid" in err[0] and "7 values" in err[0]
    assert not (tmp_path / "g").exists()


def _tiago_arm(robot: dict) -> dict:
    return {"name": "tiago_arm", "robot": {"name": "tiago", **robot}, "method": "proposed", "sample_time": 0.001,
            "q0": [0.2, -0.5, -1.5, 1.5, 0.0, 0.5, 0.0],
            "tank": {"E0": 3.0, "E_min": 1.0, "E_max": 10.0, "delta_alpha": 0.05},
            "tasks": [{"name": "p", "type": "position", "frame": "arm_tool_link", "K": 300, "D": 30},
                      {"name": "r", "type": "orientation", "frame": "arm_tool_link", "K": 20, "D": 2},
                      {"name": "elbow", "type": "joint", "joint": "arm_3_joint", "K": 10, "D": 1}]}


def test_robot_keep_locks_every_other_joint():
    """TIAGo's arm by its 7 joints instead of locking the other 41 by name: the same joints
    and the same model as the explicit lock (others at 0, or at a given lock value)."""
    import numpy as np
    import pinocchio as pin

    from tankctl.robots import load_robot
    from tankctl.spec.load import robot_for

    arm = [f"arm_{i}_joint" for i in range(1, 8)]
    kept = parse_spec(_tiago_arm({"keep": arm, "lock": {"torso_lift_joint": 0.2}}))
    others = [j for j in load_robot("tiago").joint_names if j not in arm]
    locked = parse_spec(_tiago_arm({"lock": {**{j: 0.0 for j in others}, "torso_lift_joint": 0.2}}))
    a, b = robot_for(kept.robot), robot_for(locked.robot)
    assert a.joint_names == b.joint_names == arm and kept.robot.lock == locked.robot.lock
    q = np.array(kept.q0)
    assert np.array_equal(pin.crba(a.model, a.model.createData(), q), pin.crba(b.model, b.model.createData(), q))


@pytest.mark.parametrize("robot,field", [
    ({"keep": ["arm_1_joint", "elbow"]}, "robot.keep[1]"),  # not a joint
    ({"keep": ["arm_1_joint"], "lock": ["arm_1_joint"]}, "robot.keep[0]"),  # kept and locked
    ({"keep": ["arm_1_joint", "arm_1_joint"]}, "robot.keep"),
    ({"keep": []}, "robot.keep"),
])
def test_bad_robot_keep_names_the_entry(robot, field):
    with pytest.raises(TankctlError) as exc:
        parse_spec(_tiago_arm(robot))
    assert str(exc.value).startswith(field + ":")


def test_robot_keep_with_a_misspelt_lock_is_refused():
    with pytest.raises(UnknownNameError, match="robot.lock: unknown joint 'torso_lift_jiont'"):
        parse_spec(_tiago_arm({"keep": [f"arm_{i}_joint" for i in range(1, 8)], "lock": {"torso_lift_jiont": 0.2}}))
