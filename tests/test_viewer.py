"""The live viewer's loop (tankctl.tools.see.viewer.LiveLoop) run headless: pushes applied by
the test through xfrc_applied, the interaction energy audit holding for the passive laws,
the same trajectory as the interaction module's pulse scene, and the `view` command's
one-line message where no display is available."""

from __future__ import annotations

import numpy as np
import pytest

from tankctl.cli import main
from tankctl.spec.load import load_spec, with_method
from tankctl.tools.see.viewer import KEY_NEXT_LAW, KEY_NEXT_SETPOINT, KEY_RESET, LiveLoop, still, tcp_push
from tankctl.tools.sim import interaction as it

PUSH_N, T0, T1 = 20.0, 0.2, 0.5  # 20 N down at the TCP for 0.3 s from t = 0.2 s
STEPS = 700  # 0.7 s at 1 ms: the push and 0.2 s after it


def _tcp_push(loop: LiveLoop, k: int) -> np.ndarray | None:
    """While T0 <= t < T1: xfrc_applied equal to PUSH_N down at the TCP site (tcp_push: the
    force at the hand's centre of mass plus the moment (p_tcp - c) x F)."""
    return tcp_push(loop, (0.0, 0.0, -PUSH_N), it.SITE) if T0 <= k * loop.dt + 1e-9 < T1 else None


@pytest.fixture(scope="module")
def pushed():
    """{method: LiveLoop after STEPS steps of panda_paper with the TCP push}."""
    out = {}
    for method in ("classical", "previous", "proposed"):
        loop = LiveLoop(with_method(load_spec("panda_paper"), method))
        for k in range(STEPS):
            loop.step(_tcp_push(loop, k))
        out[method] = loop
    return out


@pytest.mark.parametrize("method", ["previous", "proposed"])
def test_pushed_arm_audit_holds(pushed, method):
    """The push does work on the arm (W_ext != 0) and the passive laws' margin never rises
    by more than the interaction module's discretisation allowance; the tank stays above
    E_min. Measured max_rise: previous 2.4e-11 J, proposed 6.3e-9 J (the first step of the push
    from rest, as in the pulse scene of tests/test_interaction.py)."""
    a = pushed[method].audit()
    assert abs(a.W_ext) > 0.5  # measured: 2.26 J (previous), 2.09 J (proposed)
    assert a.max_rise <= it.PASSIVE_TOL_J[method], a
    assert a.min_tank >= 0.0


def test_classical_law_fails_the_same_audit(pushed):
    """The audit can fail: the classical law's margin rises after the push (its null-space
    projections inject energy), by far more than the passive tolerances (measured 1.0 J)."""
    assert pushed["classical"].audit().max_rise > 100 * it.PASSIVE_TOL_J["previous"]


def test_same_run_as_the_interaction_pulse_scene(pushed):
    """The push through xfrc_applied (mj_applyFT at the CoM with the moment) and the
    interaction module's site force (J_site^T F) are one generalized force: the proposed
    law's trajectories agree to round-off (measured 2.2e-16 rad and 7.1e-15 Nm over 700 steps;
    bounds 1e-10 / 1e-9 leave room for other BLAS orderings)."""
    spec = load_spec("panda_paper")
    scene = it.Scene("pulse", "test", (it.Pulse(np.array([0.0, 0.0, -PUSH_N]), it._Z, T0, T1 - T0),))
    ir = it.simulate(spec, scene, duration=STEPS * spec.sample_time_s)
    q = np.array(pushed["proposed"].log["q"])
    assert np.abs(q - ir.run.q).max() < 1e-10
    assert np.abs(np.array(pushed["proposed"].log["tau_ext"]) - ir.tau_ext).max() < 1e-9


def test_keys_step_the_setpoint_switch_the_law_and_reset():
    """N: the next set-point, and the jump of S it causes is logged; L: the next law, with
    a new log; Home: back to q0 and the first set-point; other keys: ignored."""
    loop = LiveLoop(load_spec("panda_paper"))
    for _ in range(5):
        loop.step()
    assert not loop.key(ord("Q"))
    assert loop.key(KEY_NEXT_SETPOINT) and loop.setpoint == 1
    for _ in range(50):
        loop.step()
    assert loop.log["s_jump"][5] > 0.0  # the new set-point is away from the arm: S jumps up
    assert loop.audit().max_rise <= it.PASSIVE_TOL_J["proposed"]  # the jump is removed from the margin
    assert loop.key(KEY_NEXT_LAW) and loop.spec.method == "classical" and not loop.log["t"]
    moved = loop.data.qpos.copy()
    assert np.abs(moved - loop.spec.q0).max() > 1e-4  # the step moved the arm
    loop.step()
    labels, values = (s.splitlines() for s in loop.hud())
    assert labels[0] == "law" and values[0] == "classical" and len(labels) == len(values)
    assert loop.key(KEY_RESET) and loop.setpoint == 0 and np.array_equal(loop.data.qpos, loop.spec.q0)


def test_view_without_display_is_one_line(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tankctl: error: no display") and "\n" not in err


def test_still_renders_the_pushed_scene(tmp_path):
    """`tankctl view --still`: a PNG of the viewer scene (640 x 480 render + 300 px readout)
    after the headless push, whose audit holds."""
    from PIL import Image

    path, audit = still(load_spec("panda_paper"), tmp_path / "view.png")
    with Image.open(path) as img:
        assert img.size == (940, 480)
        rgb = np.asarray(img.convert("RGB")).astype(int)
    assert np.sum((rgb[..., 0] > 180) & (rgb[..., 1] < 80) & (rgb[..., 2] < 80)) > 50  # the red push arrow
    assert audit.max_rise <= it.PASSIVE_TOL_J["proposed"] and audit.W_ext > 0.5


def test_live_figure_traces(pushed):
    """The viewer's figure data: the last 4 s (here the whole 0.7 s run), at most 400 points,
    E_t - E_min from 0.8 J (E0 = 1.8 J, E_min = 1 J) down to what the push left."""
    loop = pushed["proposed"]
    tr = loop.traces(window_s=4.0, points=400)
    assert len(tr["t"]) == 400 and tr["t"][0] == 0.0 and tr["t"][-1] == pytest.approx((STEPS - 1) * loop.dt)
    assert tr["tank"][0] == pytest.approx(0.8) and tr["tank"].min() >= 0.0 and tr["tank"][-1] < 0.1
    assert np.all((0.0 <= tr["alpha"]) & (tr["alpha"] <= 1.0))
    assert len(loop.traces(window_s=0.1)["t"]) == 100  # 0.1 s at 1 ms


def test_still_of_a_spec_with_a_table_says_the_table_is_not_in_it(tmp_path, capsys):
    """The still pushes the arm in free space: a spec's table is neither simulated nor drawn
    there, and `view --still` says so instead of dropping it silently."""
    from tankctl.cli import main

    assert main(["view", "tools/examples/panda_press.yaml", "--still", str(tmp_path / "v.png")]) == 0
    err = capsys.readouterr().err
    assert "the spec's scenario.scene (table) is neither simulated nor drawn in the still" in err
