"""The compiled closed loop (tankctl.tools.sim.native) is the Python loop, bit for bit: the
same Run (every array, exact equality) for each law, with substeps, a runtime gain schedule
that also sends invalid parameters (error statuses: fallback torque, NaN diag, state kept),
limits whose command is fitted, and a divergence (the same partial run and message)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, parse_spec, with_method
from tankctl.spec.model import default_params, params_layout
from tankctl.tools.check.stability import without_damping_limit
from tankctl.tools.sim.loop import run
from tankctl.tools.sim.record import SimulationDiverged

FIELDS = ("t", "q", "dq", "xd", "tau", "diag", "status", "failed", "state", "setpoint_times")
SPECS = Path(__file__).parent / "specs"


def _short(spec, duration):
    return parse_spec({**spec.raw, "scenario": {**spec.raw["scenario"], "duration": duration}}, source=spec.name)


def _same(a, b):
    for f in FIELDS:
        x, y = np.asarray(getattr(a, f)), np.asarray(getattr(b, f))
        assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), f


@pytest.mark.parametrize("method", ["classical", "previous", "proposed"])
def test_native_is_the_python_loop(method, bridge):
    spec = _short(with_method(load_spec("panda_paper"), method), 2.6)  # the set-point step at 2 s
    ctrl = compiled_controller(spec)
    _same(run(spec, controller=ctrl, progress=False, native=False),
          run(spec, controller=ctrl, progress=False, native=True))


def test_native_with_substeps_and_a_schedule_with_bad_parameters(bridge):
    """Every 97th sample's parameter vector has a negative stiffness: the step refuses it
    (ERR_BAD_PARAMS), writes its fallback torque and keeps the state; both loops log that."""
    spec = _short(load_spec("double_pendulum_paper"), 1.5)
    ctrl = compiled_controller(spec)
    base = default_params(spec)
    k_slot = next(s for s in params_layout(spec) if s.name.startswith("K_"))
    rng = np.random.default_rng(5)
    table = []
    for _ in range(1500):  # the first stiffness varied by +-20 % every sample
        p = base.copy()
        p[k_slot.offset:k_slot.offset + k_slot.size] *= rng.uniform(0.8, 1.2, k_slot.size)
        table.append(p)
    for k in range(0, 1500, 97):
        table[k] = table[k].copy()
        table[k][k_slot.offset] = -1.0

    def schedule(t_s):
        return table[int(round(t_s / spec.sample_time_s))]

    a = run(spec, controller=ctrl, progress=False, native=False, substeps=2, params=schedule)
    b = run(spec, controller=ctrl, progress=False, native=True, substeps=2, params=schedule)
    _same(a, b)
    assert b.failed.sum() == len(range(0, 1500, 97)) and np.isnan(b.diag[b.failed]).all()


def test_native_with_limits_and_fitted_commands(bridge):
    from tests.test_limits import ACTING, paper, with_limits

    spec = _short(with_limits(paper(), ACTING, "proposed", settle=True), 2.5)
    ctrl = compiled_controller(spec)
    a = run(spec, controller=ctrl, progress=False, native=False)
    b = run(spec, controller=ctrl, progress=False, native=True)
    _same(a, b)
    assert b.col("rate_limited").sum() > 0


def test_native_divergence_is_the_python_one(bridge):
    spec = without_damping_limit(load_spec(str(SPECS / "ur10_light_wrist.yaml")))
    ctrl = compiled_controller(spec)
    errors = []
    for native in (False, True):
        with pytest.raises(SimulationDiverged) as exc:
            run(spec, controller=ctrl, progress=False, native=native)
        errors.append(exc.value)
    _same(errors[0].run, errors[1].run)
    assert str(errors[0]) == str(errors[1])


def test_native_refuses_what_it_cannot_run(bridge):
    from tankctl.errors import TankctlError
    from tankctl.tools.reference import NumericController

    spec = _short(load_spec("double_pendulum_paper"), 0.01)
    with pytest.raises(TankctlError, match="native=True"):
        run(spec, controller=NumericController(spec), progress=False, native=True)


PLANT_FIELDS = ("q_plant", "dq_plant", "tau_cmd", "tau_applied", "rate_clipped", "torque_clipped", "work_clip",
                "energy", "limit_active")


@pytest.mark.parametrize("extra", [{}, {"noise": {"q": 1e-5, "dq": 1e-3}, "quantisation": {"q": 1e-6, "dq": 1e-4},
                                        "delay": 2, "torque_rate_limit": 1000, "perturbation": 10, "seed": 3}])
def test_native_plant_loop_is_the_python_one(extra, bridge):
    """The plant that is not the model (friction, armature, damping, joint limits, torque limit;
    then noise, quantisation, delay, a rate limit and perturbed inertias on top): the same Run
    and the same PlantLog, every work of every force included, exactly."""
    from tankctl.spec.plant import plant_of
    from tankctl.tools.sim.plant.loop import run_on_plant

    base = load_spec("panda_real_plant")
    spec = _short(parse_spec({**base.raw, "plant": {**base.raw["plant"], **extra}}), 2.5)
    ctrl, plant = compiled_controller(spec), plant_of(spec)
    a = run_on_plant(spec, plant, controller=ctrl, progress=False, native=False)
    b = run_on_plant(spec, plant, controller=ctrl, progress=False, native=True)
    _same(a, b)
    for f in PLANT_FIELDS:
        assert np.array_equal(getattr(a.plant, f), getattr(b.plant, f)), f
    assert a.plant.work.keys() == b.plant.work.keys()
    for name in a.plant.work:
        assert np.array_equal(a.plant.work[name], b.plant.work[name]), name
    assert b.plant.work["coulomb"].any() and b.plant.work["damping"].any()  # the plant's forces act
    if extra:
        assert b.plant.rate_clipped.any() and not np.array_equal(b.q, b.plant.q_plant)  # and the sensor


def test_a_diverging_plant_keeps_its_partial_run_in_both_loops(bridge, tmp_path, capsys):
    """A 200 Nm/s torque-rate limit on the pendulum's step at t = 0 makes the plant diverge
    (at 0.268 s): both loops raise with the same run up to that sample, plant log included,
    and `tankctl simulate` writes that log for a post-mortem (exit 3)."""
    from tankctl.cli import main
    from tankctl.spec.plant import plant_of
    from tankctl.tools.sim.plant.loop import PlantDivergedError, run_on_plant

    raw = load_spec("double_pendulum_paper").raw
    spec = _short(parse_spec({**raw, "plant": {"torque_rate_limit": 200.0}}), 0.5)
    ctrl, plant = compiled_controller(spec), plant_of(spec)
    partial = []
    for native in (False, True):
        with pytest.raises(PlantDivergedError) as exc:
            run_on_plant(spec, plant, controller=ctrl, progress=False, native=native)
        partial.append(exc.value.run)
        assert exc.value.run.t[-1] == exc.value.t_s and 0.1 < exc.value.t_s < 0.5
    _same(*partial)
    for f in PLANT_FIELDS:
        assert np.array_equal(getattr(partial[0].plant, f), getattr(partial[1].plant, f), equal_nan=True), f
    k = len(partial[0].t)
    assert partial[0].plant.q_plant.shape == (k, spec.n) and partial[0].plant.energy.shape == (k + 1,)
    path = tmp_path / "dp.yaml"
    import yaml

    path.write_text(yaml.safe_dump(spec.raw))
    assert main(["simulate", str(path), "--method", "proposed", "--backend", "generated", "--out", str(tmp_path)]) == 3
    err = capsys.readouterr().err
    assert "diverged" in err and "wrote the log up to the divergence" in err
    rows = [ln for ln in (tmp_path / f"{spec.name}_proposed_generated.csv").read_text().splitlines() if not ln.startswith("#")]
    assert len(rows) == 1 + k  # the column names, then one row per sample up to the divergence
