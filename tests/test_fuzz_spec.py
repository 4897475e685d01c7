"""Property-based fuzzing of spec loading and of the CLI (hypothesis).

Valid specs are mutated (types, NaN/Inf, shapes and lengths, missing and extra keys,
duplicate keys, unicode, huge and tiny numbers, bytes that are not UTF-8) and every
outcome must be either a valid spec — whose numbers are then all finite and whose C
macro names are unique — or a TankctlError with a one-line message; from the CLI, exit 0
or exit 2 with one line on stderr. Never another exception, never exit 1.

The runs are derandomized (a fixed seed: the same examples every run, so a failure in CI
reproduces locally). TANKCTL_FUZZ_EXAMPLES=N multiplies the example counts by N/100
(default 100: the CI size; e.g. TANKCTL_FUZZ_EXAMPLES=2000 for a 20x longer search).
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from tankctl.cli import EXIT_BAD_INPUT, EXIT_OK, main
from tankctl.errors import TankctlError
from tankctl.spec.load import load_spec, parse_spec, resolve_spec_path, robot_for
from tankctl.spec.model import Spec, c_macro, diag_layout, params_layout, state_layout, xd_layout

HERE = Path(__file__).parent
SCALE = int(os.environ.get("TANKCTL_FUZZ_EXAMPLES", "100")) / 100


def _settings(examples: int):
    return settings(max_examples=max(1, int(examples * SCALE)), derandomize=True, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


def _raw(name_or_path) -> dict:
    return yaml.safe_load(resolve_spec_path(name_or_path).read_text())


BASES = {name: _raw(name) for name in ("panda_paper", "double_pendulum_paper")}
BASES["ur5_mixed"] = _raw(HERE / "specs" / "ur5_mixed.yaml")

# ------------------------------------------------------------------ strategies

SPECIAL_NUMBERS = [0, -0.0, 1, -1, 0.5, 1e-300, -1e-300, 5e-324, 1e300, -1e300, 1.7976931348623157e308,
                   math.nan, math.inf, -math.inf, 10**400, -(10**400), 2**63, 1e-3, 1e3]
NAMES = ["", "x1", "X1", "x2", "x3", "x4", "p", "r", "j", "tip", "tool0", "tcp", "panda_hand_tcp", "panda_joint1",
         "panda_joint4", "panda_finger_joint1", "shoulder_pan_joint", "joint", "orientation", "position",
         "classical", "previous", "proposed", "panda", "ur5", "double_pendulum", "x", "y", "z", "1e-3", "nan",
         "é中\u202e", "*/", "a\nb", "a" * 300, "robot.urdf", "K", "D", "name"]
KEYS = ["name", "type", "frame", "joint", "axes", "K", "D", "saturation", "K_P", "beta", "select", "rotation",
        "axis", "angle_deg", "lock", "frames", "parent", "translation", "rpy_deg", "initial", "steps", "t",
        "task", "offset", "value", "dq0", "duration", "E0", "E_min", "E_max", "delta_alpha", "method",
        "singular_threshold", "tank", "scenario", "unknown_key"]

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**30), 10**30),
                    st.sampled_from(SPECIAL_NUMBERS))
scalars = st.one_of(st.none(), st.booleans(), numbers, st.sampled_from(NAMES), st.text(max_size=8))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=10),
                                                       st.dictionaries(st.sampled_from(KEYS), inner, max_size=4)),
                      max_leaves=12)


def _places(node, path=()):
    """Every (container, key) in the tree: what a mutation can touch."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield node, k
            yield from _places(v, path + (k,))
    elif isinstance(node, list):
        for k, v in enumerate(node):
            yield node, k
            yield from _places(v, path + (k,))


ALL_KINDS = ["number"] * 6 + ["value", "delete", "add_key", "list_len", "list_len", "copy_name", "stringify",
                              "sibling_name", "setpoint", "setpoint"]


def _named_tasks(raw: dict) -> list[tuple[int, str]]:
    """(index, name) of the tasks that still have a string name (earlier mutations may break any of it)."""
    tasks = raw.get("tasks")
    return [(k, t["name"]) for k, t in enumerate(tasks if isinstance(tasks, list) else [])
            if isinstance(t, dict) and isinstance(t.get("name"), str)]


def _add_setpoint(data, raw: dict) -> None:
    """A set-point for a random task: a step (offset or value) or an initial value, of a likely size."""
    task = data.draw(st.sampled_from([name for _, name in _named_tasks(raw)] or ["x1"]))
    size = data.draw(st.sampled_from([1, 2, 3, 9, 9]), label="size")
    near_rotation = np.eye(3).reshape(-1) * data.draw(st.sampled_from([1.0, 2.0, 0.0, -1.0]))
    vec = data.draw(st.sampled_from(["rotation-like", "random"]), label="vector")
    value = (near_rotation.tolist() if size == 9 and vec == "rotation-like"
             else data.draw(st.lists(st.floats(-3, 3), min_size=size, max_size=size)))
    scenario = raw.setdefault("scenario", {}) if isinstance(raw.get("scenario", {}), dict) else {}
    where = data.draw(st.sampled_from(["step value", "step offset", "initial"]), label="setpoint kind")
    if where == "initial":
        if not isinstance(scenario.get("initial", {}), dict):
            scenario["initial"] = {}
        scenario.setdefault("initial", {})[task] = value
    else:
        step = {"t": data.draw(st.sampled_from([0.0, 0.5, 1.0, 3.0])), "task": task,
                ("value" if where == "step value" else "offset"): value}
        if not isinstance(scenario.get("steps", []), list):
            scenario["steps"] = []
        scenario.setdefault("steps", []).append(step)


def _mutate_once(data, raw: dict, kinds=ALL_KINDS) -> None:
    kind = data.draw(st.sampled_from(kinds), label="kind")
    named = _named_tasks(raw)
    if kind == "setpoint":
        return _add_setpoint(data, raw)
    if kind == "sibling_name" and len(named) > 1:  # another task's name in another case: x1 and X1
        k, name = data.draw(st.sampled_from(named), label="task")
        other = data.draw(st.sampled_from([n for _, n in named if n != name] or [name]), label="sibling")
        raw["tasks"][k]["name"] = other.swapcase()
        return None
    places = list(_places(raw))
    if kinds == ["number"]:
        places = [(c, k) for c, k in places if isinstance(c[k], (int, float)) and not isinstance(c[k], bool)]
    container, key = data.draw(st.sampled_from(places), label="place")
    old = container[key]
    if kind == "number" and isinstance(old, (int, float)) and not isinstance(old, bool):
        how = data.draw(st.sampled_from(["special", "scale", "near", "mild", "mild"]), label="how")
        if abs(old) > 1e308:  # an integer beyond double range: float arithmetic on it would overflow here
            how = "special"
        if how == "special":
            container[key] = data.draw(st.sampled_from(SPECIAL_NUMBERS))
        elif how == "scale":
            container[key] = old * data.draw(st.sampled_from([-1, 0, 2, 10, 1e-9, 1e9, 1e300, 1e-300]))
        elif how == "near":
            container[key] = old + data.draw(st.floats(-4, 4, allow_nan=False))
        else:  # keeps most specs valid: reaches the checks after the schema
            container[key] = old * data.draw(st.floats(0.5, 2.0)) + data.draw(st.sampled_from([0.0, 1e-3, -1e-3]))
    elif kind == "delete":
        del container[key]
    elif kind == "add_key" and isinstance(old, dict):
        old[data.draw(st.sampled_from(KEYS + NAMES), label="new key")] = data.draw(values, label="new value")
    elif kind == "list_len" and isinstance(old, list):
        n = data.draw(st.sampled_from([0, 1, 2, 3, 4, 6, 9, 10, len(old) - 1, len(old) + 1]), label="length")
        filler = old[-1] if old else 0.0
        container[key] = (old + [copy.deepcopy(filler) for _ in range(max(0, n - len(old)))])[:max(0, n)]
    elif kind == "copy_name" and isinstance(old, str):
        container[key] = data.draw(st.sampled_from(NAMES + [old.upper(), old.lower(), old + "\n"]), label="name")
    elif kind == "stringify" and not isinstance(old, (dict, list)):
        container[key] = data.draw(st.sampled_from([str(old), f"{old!r}", f"{old}e0", f" {old} "]), label="text")
    else:
        container[key] = data.draw(values, label="value")


def _mutated(data, kinds=ALL_KINDS) -> dict:
    raw = copy.deepcopy(BASES[data.draw(st.sampled_from(sorted(BASES)), label="base")])
    for _ in range(data.draw(st.sampled_from([1, 1, 1, 2, 3]), label="mutations")):
        _mutate_once(data, raw, kinds)
    return raw


# ------------------------------------------------------------------ the property


def _check_valid(spec: Spec) -> None:
    """What every accepted spec must satisfy downstream."""
    arrays = [spec.q0, spec.scenario.dq0, *spec.scenario.initial.values()]
    for t in spec.tasks:
        arrays += [t.K, t.D] + ([t.axes] if t.axes is not None else [])
        assert np.all(np.linalg.eigvalsh(t.K) > 0) and np.all(np.linalg.eigvalsh(t.D) > 0)
    for st_ in spec.scenario.steps:
        arrays += [a for a in (st_.offset, st_.value) if a is not None]
        assert 0 <= st_.t_s < spec.scenario.duration_s
    absolute = [(k, v) for k, v in spec.scenario.initial.items()]
    absolute += [(s.task, s.value) for s in spec.scenario.steps if s.value is not None]
    for k, v in absolute:  # an orientation set-point is a rotation matrix
        if spec.tasks[k].type == "orientation":
            R = np.asarray(v).reshape(3, 3)
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and abs(np.linalg.det(R) - 1) < 1e-5, R
    assert all(np.all(np.isfinite(a)) for a in arrays)
    model = robot_for(spec.robot).model  # q0 inside the joint limits (within the loader's 1e-9 tolerance)
    assert np.all(spec.q0 >= model.lowerPositionLimit - 1e-9) and np.all(spec.q0 <= model.upperPositionLimit + 1e-9)
    numbers_ = [spec.sample_time_s, spec.scenario.duration_s, spec.singular_threshold]
    if spec.tank:
        numbers_ += [spec.tank.E0, spec.tank.E_min, spec.tank.E_max, spec.tank.delta_alpha]
        assert spec.tank.E_min <= spec.tank.E0 <= spec.tank.E_max
    assert all(math.isfinite(x) for x in numbers_)
    assert spec.sample_time_s <= spec.scenario.duration_s
    for layout in (xd_layout, state_layout, diag_layout, params_layout):  # the header's macros must not collide
        macros = [c_macro(s.name) for s in layout(spec)]
        assert len(macros) == len(set(macros)), macros


def _outcome(load, record: bool = True) -> str:
    try:
        spec = load()
    except TankctlError as exc:
        text = str(exc)
        assert text and "\n" not in text and len(text) < 2000, repr(text)
        if record:
            event(f"error: {type(exc).__name__}")
        return "error"
    _check_valid(spec)
    if record:
        event("valid spec")
    return "valid"


@_settings(300)
@given(st.data())
def test_mutated_specs_parse_or_say_why(data):
    raw = _mutated(data)
    _outcome(lambda: parse_spec(raw))


@_settings(150)
@given(st.data())
def test_perturbed_numbers_parse_or_say_why(data):
    """Numbers only, mostly nearby values: most specs stay valid and reach the checks after the
    schema (limits, tank order, hierarchy at q0, scenario times) and the invariants above."""
    raw = _mutated(data, kinds=["number"])
    _outcome(lambda: parse_spec(raw))


# ------------------------------------------------------------------ YAML text


def _yaml_text(data) -> bytes:
    raw = _mutated(data) if data.draw(st.booleans(), label="mutate first") else BASES["panda_paper"]
    text = yaml.safe_dump(raw, sort_keys=False, allow_unicode=True)
    lines = text.splitlines(keepends=True)
    edit = data.draw(st.sampled_from(["duplicate line", "insert text", "exponent", "delete char", "bytes", "none"]))
    if edit == "duplicate line":  # a repeated key, or a repeated list item
        k = data.draw(st.integers(0, len(lines) - 1))
        lines.insert(k, lines[k])
    elif edit == "insert text":
        k = data.draw(st.integers(0, len(lines)))
        lines.insert(k, data.draw(st.sampled_from(["\t", "  - ", ": ", "{", "]", "&a ", "*a ", "!!binary x", "\ufeff",
                                                   "é: 中\n", "<<: {}\n", "%YAML 1.1\n", "---\n", "? [1]\n"]))
                     + data.draw(st.text(max_size=6)))
    elif edit == "exponent":
        text2 = "".join(lines)
        for a, b in (("0.001", "1e-3"), ("100", "1e2"), ("300", "3E+2"), ("1.0", "1e0"), ("8.0", "8e")):
            text2 = text2.replace(a, b)
        lines = [text2]
    elif edit == "delete char":
        text2 = "".join(lines)
        k = data.draw(st.integers(0, max(0, len(text2) - 1)))
        lines = [text2[:k] + text2[k + 1:]]
    encoded = "".join(lines).encode("utf-8")
    if edit == "bytes":
        k = data.draw(st.integers(0, len(encoded)))
        encoded = encoded[:k] + data.draw(st.binary(min_size=1, max_size=4)) + encoded[k:]
    return encoded


@_settings(120)
@given(st.data())
def test_mutated_yaml_files_load_or_say_why(data):
    encoded = _yaml_text(data)
    with tempfile.TemporaryDirectory(prefix="tankctl-fuzz-") as tmp:
        path = Path(tmp) / "spec.yaml"
        path.write_bytes(encoded)
        _outcome(lambda: load_spec(path))


# ------------------------------------------------------------------ the CLI


def _cli(argv: list[str]) -> tuple[int, list[str]]:
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code
    lines = [line for line in err.getvalue().splitlines()
             if not line.startswith(("tankctl: building", "tankctl: compiling"))]
    return code, lines


def _out_path(data, tmp: Path, flag_kind: str) -> str:
    a_file = tmp / "a_file"
    a_file.write_text("x")
    choice = data.draw(st.sampled_from(["fresh", "fresh", "fresh", "file", "under file", "long", "proc", "dir"]),
                       label=f"{flag_kind} path")
    return str({"fresh": tmp / "out" / "x", "file": a_file, "under file": a_file / "x", "long": tmp / ("n" * 300),
                "proc": Path("/proc/tankctl-fuzz"), "dir": tmp}[choice])


def _assert_cli_outcome(code, err):
    event(f"exit {code}")
    assert code in (EXIT_OK, EXIT_BAD_INPUT), (code, err)
    if code == EXIT_BAD_INPUT:
        assert len(err) == 1 and err[0].startswith("tankctl") and "Traceback" not in err[0], err


@_settings(40)
@given(st.data())
def test_cli_generate_exits_0_or_2_with_one_line(data):
    with tempfile.TemporaryDirectory(prefix="tankctl-fuzz-") as tmp:
        tmp = Path(tmp)
        raw = _mutated(data) if data.draw(st.booleans(), label="mutate") else copy.deepcopy(BASES["double_pendulum_paper"])
        spec_file = tmp / "spec.yaml"
        spec_file.write_text(yaml.safe_dump(raw, allow_unicode=True))
        spec_arg = data.draw(st.sampled_from([str(spec_file), str(spec_file), "double_pendulum_paper", "no_such",
                                              str(tmp), str(tmp / "missing.yaml"), "/dev/null"]), label="spec")
        argv = ["generate", spec_arg, "--no-compile", "-o", _out_path(data, tmp, "-o")]
        if data.draw(st.booleans(), label="method flag"):
            argv += ["--method", data.draw(st.sampled_from(["classical", "previous", "proposed", "passive", ""]))]
        if data.draw(st.integers(0, 9), label="extra flag") == 0:
            argv += [data.draw(st.sampled_from(["--bogus", "-x", "--no-compile=1", "extra"]))]
        code, err = _cli(argv)
        _assert_cli_outcome(code, err)


@_settings(12)
@given(st.data())
def test_cli_simulate_flags_exit_0_or_2_with_one_line(data):
    with tempfile.TemporaryDirectory(prefix="tankctl-fuzz-") as tmp:
        tmp = Path(tmp)
        argv = ["simulate", "double_pendulum_paper",
                "--duration", data.draw(st.sampled_from(["nan", "inf", "-1", "0", "1e-5", "abc", "", "1e400"]
                                                        + ["0.003"] * 4)),  # 3 steps: a valid run costs ~1 s (figures)
                "--method", data.draw(st.sampled_from(["proposed", "proposed", "all", "bogus"])),
                "--backend", data.draw(st.sampled_from(["numeric", "numeric", "generated", "bogus"])),
                "--out", _out_path(data, tmp, "--out")]
        if data.draw(st.booleans(), label="frame flag"):
            argv += ["--frame", data.draw(st.sampled_from(["tip", "nope"]))]
        code, err = _cli(argv)
        _assert_cli_outcome(code, err)


def test_fuzz_settings_are_reproducible():
    """The CI runs are derandomized: a failure reproduces with the same examples everywhere."""
    s = _settings(10)
    assert s.derandomize and s.database is None and s.max_examples == max(1, int(10 * SCALE))


@pytest.mark.parametrize("base", sorted(BASES))
def test_the_unmutated_bases_are_valid(base):
    assert _outcome(lambda: parse_spec(copy.deepcopy(BASES[base])), record=False) == "valid"
