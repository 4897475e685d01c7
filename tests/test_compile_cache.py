"""The controller cache (tankctl.pipeline.compiled_controller): a controller built once is
loaded again without building the law (the index keyed by the generator, the controller
part of the spec and the robot model); a plant-only change of the spec is the same
controller; anything the C depends on is a different key."""

from __future__ import annotations

import pytest

from tankctl import pipeline
from tankctl.spec.load import load_spec, parse_spec, with_method


def _no_build(*_args, **_kw):
    raise AssertionError("the law was built again")


def test_second_load_builds_nothing(bridge, monkeypatch):
    spec = load_spec("double_pendulum_paper")
    first = pipeline.compiled_controller(spec)
    monkeypatch.setattr(pipeline, "generate_sources", _no_build)
    again = pipeline.compiled_controller(spec)
    assert again.library == first.library


def test_plant_only_change_is_the_same_controller(bridge, monkeypatch):
    spec = load_spec("panda_real_plant")
    other = parse_spec({**spec.raw, "plant": {**spec.raw["plant"], "seed": spec.raw["plant"].get("seed", 0) + 1}})
    assert other.sha256 != spec.sha256 and other.controller_sha256 == spec.controller_sha256
    assert pipeline.controller_key(other) == pipeline.controller_key(spec)
    first = pipeline.compiled_controller(spec)
    monkeypatch.setattr(pipeline, "generate_sources", _no_build)
    assert pipeline.compiled_controller(other).library == first.library


def test_scenario_only_change_is_the_same_controller():
    spec = load_spec("double_pendulum_paper")
    other = parse_spec({**spec.raw, "scenario": {**spec.raw["scenario"], "duration": 1.0}})
    assert other.sha256 != spec.sha256 and pipeline.controller_key(other) == pipeline.controller_key(spec)


@pytest.mark.parametrize("change", [{"method": "classical"}, {"sample_time": 0.002}, {"name": "dp_other"}])
def test_what_the_controller_depends_on_changes_the_key(change):
    spec = load_spec("double_pendulum_paper")
    assert pipeline.controller_key(parse_spec({**spec.raw, **change})) != pipeline.controller_key(spec)


def test_robot_model_is_in_the_key():
    spec = load_spec("double_pendulum_paper")
    raw = {**spec.raw, "robot": {**spec.raw["robot"], "armature": 0.01}} if isinstance(spec.raw["robot"], dict) \
        else {**spec.raw, "robot": {"name": spec.raw["robot"], "armature": 0.01}}
    assert pipeline.controller_key(parse_spec(raw)) != pipeline.controller_key(spec)


def test_a_stale_index_rebuilds(bridge):
    """The index points at a library that is gone: the controller is built again, not failed."""
    spec = with_method(load_spec("double_pendulum_paper"), "previous")
    first = pipeline.compiled_controller(spec)
    first.library.unlink()
    assert pipeline.compiled_controller(spec).library.is_file()


def test_concurrent_builders_compile_once(bridge, tmp_path):
    """Two processes asking one empty controller cache for the same controller at once (as
    parallel test workers do): one compiles, the other waits on the entry's lock and loads
    the same library. The bridge is shared from the real cache, only controllers are fresh."""
    import os
    import subprocess
    import sys

    from tankctl.bridge.build import bridge_path

    cache = tmp_path / "cache"
    (cache / "bridge").mkdir(parents=True)
    os.symlink(bridge_path().parent, cache / "bridge" / bridge_path().parent.name)
    code = ("import sys\nfrom tankctl.pipeline import compiled_controller\nfrom tankctl.spec.load import load_spec\n"
            "c = compiled_controller(load_spec('double_pendulum_paper'))\nprint(c.library)\n")
    env = {**os.environ, "TANKCTL_CACHE_DIR": str(cache)}
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=env) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-800:] for o in outs]
    libs = {o[0].strip() for o in outs}
    assert len(libs) == 1
    assert sum(o[1].count("tankctl: compiling double_pendulum_paper") for o in outs) == 1, [o[1] for o in outs]


def test_the_suites_O1_controllers_equal_O2_bit_for_bit(bridge, monkeypatch, rng):
    """The suite compiles its cached controllers at -O1 (conftest); users' are -O2. GCC keeps
    IEEE semantics at both (no -ffast-math, no contraction under -std=c99), so every output
    of the step is the same double: checked on the Panda with the Franka limits acting and
    settled samples (the fit, the yield and the settlement kernels), on random inputs."""
    import numpy as np

    from tests.test_limits import spent_sample, with_limits
    from tankctl.tools.reference import NumericController

    spec = with_limits(load_spec("panda_paper"), {"preset": "franka"}, settle=True)  # test_limits' franka_run
    monkeypatch.setenv("TANKCTL_CONTROLLER_OPT", "-O1")
    o1 = pipeline.compiled_controller(spec)
    monkeypatch.setenv("TANKCTL_CONTROLLER_OPT", "-O2")
    o2 = pipeline.compiled_controller(spec)
    assert o1.library != o2.library
    num = NumericController(spec)
    for _ in range(50):
        q, dq, xd, state = spent_sample(spec, o2, num, rng)
        one, two = (c.step(q, dq, xd, spec.sample_time_s, state.copy()) for c in (o1, o2))
        for a, b in zip(one, two):
            assert np.array_equal(np.asarray(a), np.asarray(b)), (a, b)
    monkeypatch.setenv("TANKCTL_CONTROLLER_OPT", "-O9")
    with pytest.raises(Exception, match="TANKCTL_CONTROLLER_OPT '-O9' is not valid"):
        pipeline.compiled_controller(spec)
