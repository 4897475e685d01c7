"""The public Python API (`from tankctl import ...`) and the README's snippet, run as shown;
`params` takes the gains in the spec's forms and refuses what is not a number."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import tankctl
from tankctl.errors import TankctlError

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_readme_python_snippets_run_as_shown(bridge):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks and any("from tankctl import" in b for b in blocks)
    for code in blocks:
        namespace: dict = {}
        exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102 - the README's own code
        if "tau" in namespace:
            assert np.all(np.isfinite(namespace["tau"])) and namespace["tau"].shape == (7,)


def test_api_names():
    assert {"load_spec", "parse_spec", "compiled_controller", "generate"} <= set(tankctl.__all__) & set(dir(tankctl))
    with pytest.raises(AttributeError):
        tankctl.no_such_thing  # noqa: B018


@pytest.fixture(scope="module")
def ctrl(bridge):
    return tankctl.compiled_controller(tankctl.load_spec("panda_paper"))


def _slot(ctrl, p, name):
    off, size = ctrl.param_slots[name]
    return p[off:off + size]


def test_gain_forms_expand_like_the_spec(ctrl):
    """x1 is a saturated 2-axis position task (diagonal K), x3 an orientation task (k I)."""
    assert np.array_equal(_slot(ctrl, ctrl.params(K_x1=800), "K_x1"), [800.0, 800.0])
    assert np.array_equal(_slot(ctrl, ctrl.params(K_x1=[[800, 0], [0, 700]]), "K_x1"), [800.0, 700.0])
    assert np.array_equal(_slot(ctrl, ctrl.params(D_x1=[60, 50]), "D_x1"), [60.0, 0.0, 0.0, 50.0])
    assert np.array_equal(_slot(ctrl, ctrl.params(D_x3=40), "D_x3"), (40.0 * np.eye(3)).reshape(-1))
    assert np.array_equal(_slot(ctrl, ctrl.params(D_x3=np.eye(3) * 30), "D_x3"), (30.0 * np.eye(3)).reshape(-1))
    assert _slot(ctrl, ctrl.params(K_x3=[50, 50, 50]), "K_x3")[0] == 50.0  # isotropic, as the spec takes it
    assert _slot(ctrl, ctrl.params(K_x3=50 * np.eye(3)), "K_x3")[0] == 50.0


@pytest.mark.parametrize("values, fragments", [
    ({"K_x2": "30"}, ["K_x2 = '30' is not a number"]),
    ({"K_x2": True}, ["K_x2 = True is not a number"]),
    ({"K_x1": [[800, 1], [1, 700]]}, ["K_x1 must be diagonal"]),
    ({"K_x3": [1.0, 2.0]}, ["K_x3 takes a scalar (or 3 equal values, or k I), got 2 values"]),
    ({"K_x3": [1.0, 2.0, 2.0]}, ["K_x3 must be isotropic, k I"]),
    ({"K_x1": [[1.0], [1.0, 2.0]]}, ["K_x1 = [[1.0], [1.0, 2.0]] is not a number"]),
    ({"D_x3": [1.0, 2.0]}, ["D_x3 takes a scalar, 3 per-axis values or a 3 x 3 matrix", "got 2 values"]),
    ({"E_min": 20.0}, ["E_min = 20.0 is not below E_max", "valid: 0 < E_min < E_max"]),
])
def test_params_refuse_in_one_line_naming_the_entry_set(ctrl, values, fragments):
    with pytest.raises(TankctlError) as info:
        ctrl.params(**values)
    text = str(info.value)
    assert "\n" not in text and all(f in text for f in fragments), text  # one line
