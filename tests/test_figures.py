"""The study figures say what they draw (tankctl.tools.see.plots): in the energy-budget mode
the error is against the set-point in use and the lag is drawn beside it; the line-style key
stays clear of the time axis; the table's removal is marked; the red bands mark the net
rises the results table reports, and appear (with their subtitle) only with the classical law.

The runs reuse controllers other tests build (the Panda budget-mode and paper controllers:
a scenario-only change is the same library), so this file compiles nothing of its own.
"""

from __future__ import annotations

import copy
from functools import lru_cache

import matplotlib.pyplot as plt
import numpy as np
import pytest

from tankctl.spec.load import load_spec, parse_spec, with_method
from tankctl.tools.see.plots import errors_figure, net_rises, storage_figure
from tankctl.tools.sim.loop import run


def test_net_rises_ignore_wiggles_below_the_threshold():
    S = np.array([1.0, 0.5, 0.52, 0.51, 1.5, 1.45, 1.6, 0.2, 0.25, 0.9])
    # 0.5 -> 1.6 is one rise (the 0.05 dip at 1.45 does not end it); 0.2 -> 0.9 another
    assert net_rises(S, 0.1) == [(1, 6), (7, 9)]
    assert net_rises(S, 2.0) == []
    assert net_rises(np.linspace(1.0, 0.0, 50), 1e-6) == []


@lru_cache(maxsize=None)
def _budget_circle():
    """The paper's Panda in the energy-budget mode circling at 0.3 m/s: the set-point in use lags."""
    raw = copy.deepcopy(load_spec("panda_paper").raw)
    raw["tank"] = {**raw["tank"], "pays_setpoints": True, "settle": True}
    raw["name"] = "panda_paper_budget_settled"  # tests/test_tracking.py's controller
    raw["scenario"] = {"duration": 3.5, "trajectories": [
        {"task": "x1", "type": "circle", "t": 0.5, "radius": 0.1, "speed": 0.3, "turns": 1,
         "max_acceleration": 2.0, "max_jerk": 20.0}]}
    return run(parse_spec(raw), "generated", progress=False)


def _lines(ax, label_part: str):
    return [ln for ln in ax.get_lines() if label_part in str(ln.get_label())]


def test_budget_mode_error_is_against_the_set_point_in_use_with_the_lag_beside_it(bridge):
    r = _budget_circle()
    fig = errors_figure({"proposed": r}, "budget")
    try:
        ax = fig.axes[0]
        assert "x − x_s" in ax.get_ylabel() and "x − x_d" not in ax.get_ylabel()
        lag = _lines(ax, "lag |x_d − x_s|")
        assert len(lag) == 1
        drawn = np.nanmax(lag[0].get_ydata())
        assert drawn == pytest.approx(100.0 * np.nanmax(r.col("setpoint_lag_x1")), rel=1e-12)  # [cm]
        assert drawn > 5.0  # the lag the table reports is visible, not the 0.5 cm error alone
        assert any("x_s: the set-point in use" in t.get_text() for t in fig.texts)
        _key_clear_of_the_axes(fig)
    finally:
        plt.close(fig)


def _key_clear_of_the_axes(fig) -> None:
    """The line-style key (figure text at the bottom) does not overlap the lowest x label."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    key = next(t for t in fig.texts if "dotted:" in t.get_text()).get_window_extent(renderer)
    lowest = min(fig.axes, key=lambda a: a.get_position().y0)
    label = lowest.xaxis.label.get_window_extent(renderer)
    assert key.y1 <= label.y0 + 0.5, (key, label)


def test_storage_without_classical_has_no_red_band_and_the_tail_spans_the_run(bridge):
    r = _budget_circle()
    fig = storage_figure({"proposed": r}, "S")
    try:
        top, tail = fig.axes[:2]
        assert "red band" not in top.get_title() and not top.patches
        assert tail.get_xlim() == pytest.approx((r.t[0], r.t[-1]))
        assert "classical law has no tank" not in tail.get_title()
        _key_clear_of_the_axes(fig)
    finally:
        plt.close(fig)


def test_table_removal_is_marked_and_bands_follow_the_net_rises(bridge):
    """panda_press (its table removed at 5 s) under the classical and proposed laws: a dash-dot
    line at the removal in every panel, and one red band per net rise of the classical S."""
    base = load_spec("tools/examples/panda_press.yaml")
    runs = {m: run(with_method(base, m), "generated", progress=False) for m in ("classical", "proposed")}
    fig = storage_figure(runs, "S")
    try:
        for ax in fig.axes[:2]:
            marks = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-." and
                     np.allclose(ln.get_xdata(), base.scenario.scene.removed_at_s)]
            assert len(marks) == 1
        from tankctl.tools.sim.metrics import storage_without_jumps

        S = storage_without_jumps(runs["classical"])
        expected = net_rises(S, 0.01 * float(np.ptp(S)))
        assert len(fig.axes[0].patches) == len(expected) >= 1
        assert "red band" in fig.axes[0].get_title()
        assert any("dash-dot: the table is removed" in t.get_text() for t in fig.texts)
    finally:
        plt.close(fig)
