"""`tankctl generate --method all`: the three laws as NAME_METHOD in their own folders,
compiled side by side; each is the controller of `--method METHOD`, bit for bit."""

from __future__ import annotations

import numpy as np

from tankctl.cli import main
from tankctl.pipeline import compiled_controller
from tankctl.runtime.controller import CompiledController
from tankctl.spec.load import load_spec, parse_spec, with_method
from tankctl.spec.model import METHODS


def test_all_three_laws_in_one_go(tmp_path, bridge, capsys):
    assert main(["generate", "double_pendulum_paper", "--method", "all", "-o", str(tmp_path)]) == 0
    base = load_spec("double_pendulum_paper")
    rng = np.random.default_rng(0)
    for m in METHODS:
        name = f"double_pendulum_paper_{m}"
        spec = parse_spec({**base.raw, "method": m, "name": name})
        lib = tmp_path / name / f"lib{name}.so"
        assert lib.is_file() and (tmp_path / name / f"{name}.h").is_file()
        ours, theirs = CompiledController.from_spec(lib, spec), compiled_controller(with_method(base, m))
        q, dq = base.q0 + rng.normal(0, 0.1, 2), rng.normal(0, 0.5, 2)
        xd, state = theirs.task_values(base.q0), theirs.init(base.q0)
        for a, b in zip(ours.step(q, dq, xd, 1e-3, state), theirs.step(q, dq, xd, 1e-3, state)):
            assert np.array_equal(a, b)
    assert "side by side" in capsys.readouterr().err


def test_all_refuses_a_name_too_long_for_the_suffix(tmp_path, capsys):
    raw = {**load_spec("double_pendulum_paper").raw, "name": "d" * 60}
    path = tmp_path / "long.yaml"
    import yaml

    path.write_text(yaml.safe_dump(raw))
    assert main(["generate", str(path), "--method", "all", "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--method all" in err and "too long" in err and len(err.strip().splitlines()) == 1
