"""Issue 11's failure classes, one test each: every bad spec, path or flag gets one line
naming it, the value and what is valid (exit 2 from the CLI); legitimate input works."""

from __future__ import annotations

import copy
import math
import os
import re

import numpy as np
import pytest
import yaml

from tankctl.cli import EXIT_BAD_INPUT, EXIT_INTERNAL, main, run_command
from tankctl.errors import OutputPathError, SpecError, TankctlError
from tankctl.spec.load import load_spec, parse_spec, resolve_spec_path


@pytest.fixture(scope="module")
def panda_raw():
    return yaml.safe_load(resolve_spec_path("panda_paper").read_text())


@pytest.fixture(scope="module")
def ur5_raw():
    from pathlib import Path

    return yaml.safe_load((Path(__file__).parent / "specs" / "ur5_mixed.yaml").read_text())


def _edited(raw, edit):
    raw = copy.deepcopy(raw)
    edit(raw)
    return raw


def _spec_error(raw, *fragments, kind=SpecError):
    with pytest.raises(kind) as info:
        parse_spec(raw)
    text = str(info.value)
    assert "\n" not in text
    for fragment in fragments:
        assert fragment in text, f"{fragment!r} not in {text!r}"
    return text


def _cli(capsys, *argv):
    """(exit code, stderr lines) of the CLI run in this process."""
    code = main(list(map(str, argv)))
    err = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("tankctl: building")]
    return code, err


# ---------------------------------------------------------------- NaN / Inf anywhere

NONFINITE = {
    "q0": (lambda r, x: r["q0"].__setitem__(3, x), "q0[3]"),
    "locked joint value": (lambda r, x: r["robot"].update(lock={"panda_finger_joint1": x, "panda_finger_joint2": 0.0}),
                           "robot.lock.panda_finger_joint1"),
    "frame translation": (lambda r, x: r["robot"].update(frames=[{"name": "t2", "parent": "panda_hand_tcp",
                                                                  "translation": [0, x, 0]}]), "robot.frames[0].translation[1]"),
    "frame rpy_deg": (lambda r, x: r["robot"].update(frames=[{"name": "t2", "parent": "panda_hand_tcp",
                                                              "rpy_deg": [x, 0, 0]}]), "robot.frames[0].rpy_deg[0]"),
    "axes angle_deg": (lambda r, x: r["tasks"][0]["axes"]["rotation"].update(angle_deg=x), "tasks[0].axes.rotation.angle_deg"),
    "E0": (lambda r, x: r["tank"].update(E0=x), "tank.E0"),
    "step offset": (lambda r, x: r["scenario"]["steps"][0].update(offset=[x, 0.0]), "scenario.steps[0].offset[0]"),
    "step time": (lambda r, x: r["scenario"]["steps"][0].update(t=x), "scenario.steps[0].t"),
    "initial": (lambda r, x: r["scenario"].update(initial={"x2": [x]}), "scenario.initial.x2[0]"),
}


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 10**400])
@pytest.mark.parametrize("case", list(NONFINITE))
def test_every_number_is_finite(case, value, panda_raw):
    edit, field = NONFINITE[case]
    _spec_error(_edited(panda_raw, lambda r: edit(r, value)), field, "a finite number")


def test_infinite_E0_says_finite_not_E_min(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(resolve_spec_path("panda_paper").read_text().replace("E0: 1.8", "E0: .inf"))
    with pytest.raises(SpecError, match=r"tank\.E0: inf is not valid; expected a finite number"):
        load_spec(path)


# ---------------------------------------------------------------- files


def _write(tmp_path, name, data: bytes):
    path = tmp_path / name
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("make, fragment", [
    (lambda d: _write(d, "latin1.yaml", "name: caf\xe9\n".encode("latin-1")), "is not UTF-8 text (byte 0xe9 at offset 9)"),
    (lambda d: d, "is a folder; expected a YAML file"),
    (lambda d: d / "missing.yaml", "does not exist"),
    (lambda d: d / "sub" / "missing", "does not exist"),
    (lambda d: "/dev/null", "is empty; expected a YAML mapping"),
    (lambda d: _write(d, "empty.yaml", b"# only a comment\n"), "is empty"),
    (lambda d: _write(d, "list.yaml", b"- 1\n- 2\n"), "<spec>: [1, 2] is not valid; expected a YAML mapping"),
])
def test_spec_file_problems_are_named(make, fragment, tmp_path):
    with pytest.raises(TankctlError) as info:
        load_spec(make(tmp_path))
    assert fragment in str(info.value) and "unknown spec" not in str(info.value)


def test_bad_robot_files_name_the_line_and_hide_the_parser_source(tmp_path, panda_raw):
    urdf = _write(tmp_path, "r.urdf", b'<robot name="r">\n  <link name="a">\n</robot>\n')
    with pytest.raises(TankctlError, match=r"not well-formed XML at line 3, column 3: mismatched tag"):
        parse_spec(_edited(panda_raw, lambda r: r["robot"].update(name=str(urdf), lock=[])))
    mjcf = _write(tmp_path, "r.xml", b'<mujoco><worldbody><body name="a"><joint type="hingex"/>'
                                     b'<geom size="0.1"/></body></worldbody></mujoco>')
    with pytest.raises(TankctlError) as info:
        parse_spec(_edited(panda_raw, lambda r: r["robot"].update(name=str(mjcf), lock=[])))
    assert "Unknown joint type" in str(info.value)
    assert ".cpp" not in str(info.value) and "\n" not in str(info.value)


# ---------------------------------------------------------------- outputs, checked before the work


def test_output_folder_problems(tmp_path):
    from tankctl.outputs import output_dir, output_file

    a_file = _write(tmp_path, "f", b"x")
    with pytest.raises(OutputPathError, match="is an existing file; expected a folder"):
        output_dir(a_file, "-o")
    with pytest.raises(OutputPathError, match=r"'.*/f' is a file, not a folder"):
        output_dir(a_file / "sub", "-o")
    with pytest.raises(OutputPathError, match="bytes; the file system allows at most"):
        output_dir(tmp_path / ("x" * 300), "-o")
    with pytest.raises(OutputPathError, match="bytes; the file system allows at most"):
        output_dir(tmp_path, "-o", files=["lib" + "y" * 300 + ".so"])
    # /proc refuses new folders even for root, so this holds on any machine.
    with pytest.raises(OutputPathError, match="cannot create the folder"):
        output_dir("/proc/tankctl-out", "--out")
    with pytest.raises(OutputPathError, match="is a folder; expected a file name"):
        output_file(tmp_path, "--json")
    assert output_dir(tmp_path / "new" / "deeper", "--out").name == "deeper"
    assert (tmp_path / "new" / "deeper").is_dir() and not list((tmp_path / "new" / "deeper").iterdir())


@pytest.mark.parametrize("argv, fragment", [
    (["generate", "double_pendulum_paper", "-o", "{file}"], "-o/--output '{file}': is an existing file"),
    (["generate", "double_pendulum_paper", "-o", "{file}/sub"], "is a file, not a folder"),
    (["simulate", "double_pendulum_paper", "--out", "{file}"], "--out '{file}': is an existing file"),
    (["simulate", "--interaction", "--out", "{file}"], "--out '{file}': is an existing file"),
    (["demo", "--out", "{file}"], "--out '{file}': is an existing file"),
    (["bench", "double_pendulum_paper", "--json", "{dir}"], "--json '{dir}': is a folder"),
    (["bench", "--scale", "--json", "{dir}"], "--json '{dir}': is a folder"),
])
def test_cli_output_checks_come_before_the_work(argv, fragment, tmp_path, capsys):
    a_file = _write(tmp_path, "f", b"x")
    fill = {"file": str(a_file), "dir": str(tmp_path)}
    code, err = _cli(capsys, *(a.format(**fill) for a in argv))
    assert code == EXIT_BAD_INPUT and len(err) == 1, err
    assert fragment.format(**fill) in err[0]
    assert "Traceback" not in err[0]


def test_long_controller_name_is_a_spec_error(panda_raw):
    _spec_error(_edited(panda_raw, lambda r: r.update(name="a" * 300)), "name", "at most 64 characters")


# ---------------------------------------------------------------- scenario and run length


@pytest.mark.parametrize("edit, fragments", [
    (lambda r: r["scenario"]["steps"][0].update(t=9.0), ["scenario.steps[0].t", "9.0", "[0, scenario.duration = 8.0)"]),
    (lambda r: r["scenario"]["steps"][0].update(t=-1.0), ["scenario.steps[0].t", "a time in [0"]),
    (lambda r: r.update(sample_time=10.0), ["scenario.duration", ">= sample_time = 10.0 s"]),
])
def test_scenario_times(edit, fragments, panda_raw):
    _spec_error(_edited(panda_raw, edit), *fragments)


@pytest.mark.parametrize("duration, fragment", [
    ("0", "--duration 0.0 is not valid"),
    ("-1", "--duration -1.0 is not valid"),
    ("nan", "--duration nan is not valid"),
    ("inf", "--duration inf is not valid"),
    ("1.5", "> 2.0 s, the scenario's last set-point step"),
    ("1e-5", ">= the sample time 0.001 s"),
])
def test_simulate_duration(duration, fragment, tmp_path, capsys):
    code, err = _cli(capsys, "simulate", "panda_paper", "--duration", duration, "--out", tmp_path / "o")
    assert code == EXIT_BAD_INPUT and len(err) == 1 and fragment in err[0], err


def test_run_refuses_a_run_without_a_step():
    from tankctl.tools.sim.loop import run

    with pytest.raises(TankctlError, match=r"duration 0.0 is not valid; expected a finite duration >= the sample time"):
        run(load_spec("double_pendulum_paper"), "numeric", duration=0.0, progress=False)


# ---------------------------------------------------------------- accepted but wrong


def test_task_names_differing_in_case_are_refused(panda_raw):
    _spec_error(_edited(panda_raw, lambda r: r["tasks"][1].update(name="X1")), "tasks[1].name", "'X1'",
                "ignoring case", "'x1' is taken")


def _renamed(raw, names, method):
    def edit(r):
        old = [t["name"] for t in r["tasks"]]
        r["method"] = method
        for t, n in zip(r["tasks"], names):
            t["name"] = n
        for step in r["scenario"]["steps"]:
            step["task"] = names[old.index(step["task"])]
    return _edited(raw, edit)


@pytest.mark.parametrize("names, method, fragments", [
    (["x1", "r", "p_r", "x4"], "previous", ["PANDA_PAPER_PARAM_K_P_R", "K_P_r (drift gain of task r)",
                                              "K_p_r (stiffness of task p_r", "rename a task"]),
    (["x1", "x2", "x3", "blend"], "proposed", ["PANDA_PAPER_DIAG_STIFFNESS_BLEND", "task blend", "rename a task"]),
])
def test_task_names_whose_c_macros_collide_are_refused(names, method, fragments, panda_raw):
    """Task names can make two layout entries one C macro (the later #define would win
    silently): K_P of task r and K of task p_r; the stiffness of task `blend` and the blend."""
    _spec_error(_renamed(panda_raw, names, method), "tasks[].name", *fragments)


@pytest.mark.parametrize("R", [[2, 0, 0, 0, 2, 0, 0, 0, 2], [0.0] * 9, [1, 0, 0, 0, 1, 0, 0, 0, -1]])
def test_orientation_setpoints_must_be_rotations(R, panda_raw):
    _spec_error(_edited(panda_raw, lambda r: r["scenario"]["steps"].append({"t": 3.0, "task": "x3", "value": R})),
                "scenario.steps[2].value", "a rotation matrix")
    _spec_error(_edited(panda_raw, lambda r: r["scenario"].update(initial={"x3": R})), "scenario.initial.x3",
                "a rotation matrix")


def test_rotation_setpoint_accepted():
    import numpy as np
    import pinocchio as pin

    raw = yaml.safe_load(resolve_spec_path("panda_paper").read_text())
    R = pin.exp3(np.array([0.1, -0.2, 0.3]))
    raw["scenario"]["steps"].append({"t": 3.0, "task": "x3", "value": R.reshape(-1).tolist()})
    assert np.allclose(parse_spec(raw).scenario.steps[-1].value, R.reshape(-1))


def test_q0_and_locked_values_within_joint_limits(panda_raw):
    # panda_joint4's URDF limits are [-3.0718, -0.0698] rad
    _spec_error(_edited(panda_raw, lambda r: r["q0"].__setitem__(3, 0.5)), "q0[3]", "0.5",
                "limits of joint panda_joint4: [-3.0718, -0.0698]")
    _spec_error(_edited(panda_raw, lambda r: r["robot"].update(lock={"panda_finger_joint1": 0.5,
                                                                     "panda_finger_joint2": 0.0})),
                "robot.lock.panda_finger_joint1", "0.5", "within the joint's limits [0, 0.04]")


def test_duplicate_yaml_keys_are_refused(tmp_path):
    text = resolve_spec_path("panda_paper").read_text().replace("method: proposed\n", "method: proposed\nmethod: classical\n")
    path = tmp_path / "dup.yaml"
    path.write_text(text)
    with pytest.raises(TankctlError, match=r"line (\d+), column 1: duplicate key 'method' \(first at line (\d+)\)") as info:
        load_spec(path)
    second, first = map(int, re.search(r"line (\d+), .* line (\d+)\)", str(info.value)).groups())
    lines = text.splitlines()
    assert lines[first - 1] == "method: proposed" and lines[second - 1] == "method: classical"


def test_E0_above_E_max_is_refused(panda_raw):
    _spec_error(_edited(panda_raw, lambda r: r["tank"].update(E0=11.0)), "tank.E0", "11.0", "<= E_max = 10.0")


def test_ragged_K_is_a_spec_error(ur5_raw):
    _spec_error(_edited(ur5_raw, lambda r: r["tasks"][1].update(D=[[8, 1], [1, 6, 0], [0, 0, 5]])),
                "tasks[1].D", "rows of equal length")


# ---------------------------------------------------------------- YAML 1.1 numbers


def test_exponent_numbers_without_a_dot_are_numbers(tmp_path):
    text = resolve_spec_path("panda_paper").read_text()
    text = text.replace("sample_time: 0.001", "sample_time: 1e-3").replace("    K: 300\n", "    K: 3e2\n")
    path = tmp_path / "exp.yaml"
    path.write_text(text)
    spec = load_spec(path)
    assert spec.sample_time_s == 1e-3 and spec.tasks[0].K[0, 0] == 300.0
    assert isinstance(spec.raw["sample_time"], float)


# ---------------------------------------------------------------- messages that said the wrong thing


def test_empty_task_item_says_what_a_task_is(panda_raw):
    text = _spec_error(_edited(panda_raw, lambda r: r["tasks"].__setitem__(0, None)), "tasks[0]: null", "a mapping")
    assert "name, type, K, D" in text and "is not of type" not in text


def test_axes_on_an_orientation_task(panda_raw):
    _spec_error(_edited(panda_raw, lambda r: r["tasks"][2].update(axes={"select": ["x"]})),
                "tasks[2].axes", "no 'axes' key in an orientation task")


def test_name_with_a_trailing_newline_is_refused(panda_raw):
    _spec_error(_edited(panda_raw, lambda r: r.update(name="panda\n")), "name", "'panda\\n'")
    _spec_error(_edited(panda_raw, lambda r: r["tasks"][0].update(name="x1\n")), "tasks[0].name")


def test_long_values_are_shortened_in_messages(panda_raw):
    text = _spec_error(_edited(panda_raw, lambda r: r.update(q0=list(range(1000)))), "q0")
    assert len(text) < 400


# ---------------------------------------------------------------- the CLI's exit codes


def test_flag_errors_are_one_line_with_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        main(["generate", "--method", "passive"])
    err = capsys.readouterr().err.strip().splitlines()
    assert info.value.code == EXIT_BAD_INPUT and len(err) == 1
    assert "invalid choice: 'passive'" in err[0] and "see tankctl generate --help" in err[0]


def test_bench_scale_refuses_a_spec(capsys):
    code, err = _cli(capsys, "bench", "--scale", "panda_paper")
    assert code == EXIT_BAD_INPUT and "--scale benchmarks its own built-in specs" in err[0]


def test_internal_errors_exit_1_with_a_request_to_report(capsys, monkeypatch):
    monkeypatch.delenv("TANKCTL_DEBUG", raising=False)

    def broken(args):
        return {}["missing"]

    assert run_command(broken, None) == EXIT_INTERNAL
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tankctl: internal error: KeyError")
    assert "please report" in err[0]


def test_failing_file_operations_exit_2(capsys, tmp_path):
    def write_into_missing_folder(args):
        (tmp_path / "no" / "such" / "file").write_text("x")

    assert run_command(write_into_missing_folder, None) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No such file or directory" in err[0] and os.fspath(tmp_path) in err[0]


def test_cli_reference_matches_the_parser(request):
    """tools/docs/cli-reference.md lists every command and flag (update: --update-generated)."""
    from pathlib import Path

    from tankctl.cli import parser
    from tankctl.cli_reference import render_markdown

    doc = Path(__file__).resolve().parents[1] / "tools" / "docs" / "cli-reference.md"
    if request.config.getoption("--update-generated"):
        doc.write_text(render_markdown())
    text = doc.read_text()
    assert text == render_markdown(), "run `pytest --update-generated` to rewrite tools/docs/cli-reference.md"
    sub = next(a for a in parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        assert f"## `tankctl {name}`" in text
        for action in p._actions:
            for flag in action.option_strings if action.dest != "help" else ():
                assert flag in text, (name, flag)
    assert "3  the controller failed a check" in text


# ---------------------------------------------------------------- papercuts


def test_results_table_escapes_pipes_in_cells():
    """GitHub splits a table cell at an unescaped |: every row has as many cells as the header."""
    from tankctl.tools.sim.metrics import results_markdown

    text = results_markdown(load_spec("panda_paper"), [])
    rows = [line for line in text.splitlines() if line.startswith("|")]
    cells = [len(re.split(r"(?<!\\)\|", row)) for row in rows]
    assert len(rows) == 2 and cells[0] == cells[1], rows
    assert "max \\|tau\\| per joint [Nm]" in rows[0]


def _panda_with_fingers() -> dict:
    """Panda with its two prismatic finger joints as joint tasks (n = 9)."""
    return {"name": "panda_fingers", "robot": {"name": "panda"}, "method": "proposed", "sample_time": 0.001,
            "q0": [0.0, 0.0, 0.0, -1.5707963267948966, 0.0, 1.5707963267948966, 0.7853981633974483, 0.02, 0.02],
            "tank": {"E0": 2.0, "E_min": 1.0, "E_max": 5.0, "delta_alpha": 0.05},
            "tasks": [{"name": "p", "type": "position", "frame": "panda_hand_tcp", "K": 300, "D": 35},
                      {"name": "r", "type": "orientation", "frame": "panda_hand_tcp", "K": 50, "D": [8, 7, 6]},
                      {"name": "f1", "type": "joint", "joint": "panda_finger_joint1", "K": 200, "D": 10},
                      {"name": "f2", "type": "joint", "joint": "panda_finger_joint2", "K": 200, "D": 10},
                      {"name": "j1", "type": "joint", "joint": "panda_joint1", "K": 30, "D": 3, "beta": 0.5}]}


def test_header_lists_joints_axes_gains_and_prismatic_units():
    from tankctl.codegen.emit import _header

    spec = parse_spec(_panda_with_fingers())
    header = _header(spec, spec.n)
    assert " *   0: panda_joint1 (revolute, rad)" in header
    assert " *   7: panda_finger_joint1 (prismatic, m)" in header
    assert " *        axes (rows, world frame): (1, 0, 0); (0, 1, 0); (0, 0, 1)" in header
    assert " *        K = 50 Nm/rad, D = diag(8, 7, 6) Nms/rad" in header
    assert " *        K = 200 N/m, D = 10 Ns/m" in header  # a prismatic joint task: N/m, not Nm/rad
    assert " *        K = 30 Nm/rad, D = 3 Nms/rad, beta = 0.5" in header
    assert "#define PANDA_FINGERS_XD_F1 12  /* [1] m: position of prismatic joint panda_finger_joint1 */" in header
    assert "#define PANDA_FINGERS_XD_J1 14  /* [1] rad: angle of joint panda_joint1 */" in header
    assert "Tveter et al., IEEE Robotics and Automation Letters, 2025" in header
    assert "rad (or m, prismatic)" not in header


def test_header_comments_cannot_be_closed_by_names():
    from tankctl.codegen.header_doc import comment_safe

    assert comment_safe("a*/b\nc") == "a* /b c"


def test_interaction_acts_on_the_top_position_task_frame():
    from tankctl.errors import UnknownNameError
    from tankctl.tools.sim.interaction import interaction_frame, scenes, simulate

    pendulum = load_spec("double_pendulum_paper")
    assert interaction_frame(pendulum) == "tip" and interaction_frame(load_spec("panda_paper")) == "panda_hand_tcp"
    with pytest.raises(UnknownNameError, match="--frame: unknown frame 'nope'"):
        interaction_frame(pendulum, "nope")
    joint_only = parse_spec(_edited(_panda_with_fingers(), lambda r: r.update(tasks=[
        {"name": f"q{k}", "type": "joint", "joint": j, "K": 10, "D": 1} for k, j in enumerate(
            [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"])])))
    with pytest.raises(TankctlError, match="no position or orientation task .* --frame"):
        interaction_frame(joint_only)
    spring = scenes(pendulum)["spring"]
    assert spring.frame == "tip"
    ir = simulate(pendulum, spring, backend="numeric", duration=0.01)
    # At t = 0 the tip is at the spring's anchor: no force yet; the set-point step then moves it.
    assert np.allclose(ir.wrench[0], 0.0) and np.abs(ir.wrench[-1, :3]).max() > 0


def test_simulate_frame_flag_needs_interaction(capsys, tmp_path):
    code, err = _cli(capsys, "simulate", "--frame", "tip", "--out", tmp_path)
    assert code == EXIT_BAD_INPUT and "--frame 'tip' applies only with --interaction" in err[0]


def test_progress_goes_to_the_current_stderr(tmp_path):
    """Found by the fuzzer run after other tests: `stream=sys.stderr` defaults were bound at
    import time, so once that stream was closed every later call failed (exit 1)."""
    import contextlib
    import io

    from tankctl.pipeline import generate

    spec = load_spec("double_pendulum_paper")
    first = io.StringIO()
    with contextlib.redirect_stderr(first):
        generate(spec, tmp_path / "a", compile=False)
    first.close()
    second = io.StringIO()
    with contextlib.redirect_stderr(second):
        generate(spec, tmp_path / "b", compile=False)
    assert "building the proposed law for 'double_pendulum_paper'" in second.getvalue()


def test_a_diverged_run_exits_3_not_2(capsys):
    """A closed loop that blows up is a failed check of valid input (exit 3), whichever command
    ran it (simulate --interaction raised it through the bad-input path, exit 2, before)."""
    from tankctl.cli import EXIT_CHECK_FAILED, run_command
    from tankctl.tools.sim.record import SimulationDiverged

    def diverging(_args):
        raise SimulationDiverged("run x proposed (generated) diverged at t = 0.1 s", None)

    assert run_command(diverging, None) == EXIT_CHECK_FAILED
    err = capsys.readouterr().err
    assert err.startswith("tankctl: error: run x proposed") and err.count("\n") == 1
