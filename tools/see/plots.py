"""Figures of a study: the three methods in one figure each (matplotlib, Agg, PNG).

Double pendulum (IV-A): Fig. 4 error of x1, Fig. 5 error of x2, Fig. 6 storage S.
Panda (IV-B): Fig. 8 storage S, Fig. 9 errors of all four tasks (orientation in degrees).
Other specs: storage.png and errors.png. Dashed verticals mark when each method's tank
empties, a dotted one the set-point step; the red band marks where the classical S rises.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tankctl.tools.sim.metrics import storage_without_jumps, tank_empty_time  # noqa: E402
from tankctl.tools.sim.record import Run  # noqa: E402

COLORS = {"classical": "tab:red", "previous": "tab:blue", "proposed": "tab:green"}
STYLES = {"classical": "-", "previous": "--", "proposed": "-"}
LABELS = {"classical": "classical", "previous": "previous [11]", "proposed": "proposed"}


def _removal_time(runs: dict[str, Run]) -> float | None:
    """When the scenario's table is removed [s] (None: no table, or it stays)."""
    scene = next(iter(runs.values())).spec.scenario.scene
    return None if scene is None else scene.removed_at_s


def _markers(ax, runs: dict[str, Run]) -> None:
    first = next(iter(runs.values()))
    for t_s in first.setpoint_times:
        ax.axvline(t_s, color="k", ls=":", lw=0.8)
    if (t_off := _removal_time(runs)) is not None:
        ax.axvline(t_off, color="0.4", ls="-.", lw=0.9)
    for m, r in runs.items():
        te = tank_empty_time(r)
        if te is not None:
            ax.axvline(te, color=COLORS.get(m, "gray"), ls="--", lw=0.8, alpha=0.7)


def net_rises(S: np.ndarray, threshold: float) -> list[tuple[int, int]]:
    """(low, peak) sample pairs of every rise of S by more than `threshold` from a low to the
    peak after it, where a fall by more than `threshold` ends a rise (a zigzag filter: wiggles
    smaller than the threshold neither start nor end one)."""
    out, low, peak, rising = [], 0, 0, False
    for k in range(1, len(S)):
        if rising:
            if S[k] > S[peak]:
                peak = k
            elif S[peak] - S[k] > threshold:
                out.append((low, peak))
                rising, low = False, k
        else:
            if S[k] < S[low]:
                low = k
            elif S[k] - S[low] > threshold:
                rising, peak = True, k
    if rising:
        out.append((low, peak))
    return out


def _rising_bands(ax, r: Run, min_share: float = 0.01) -> None:
    """Shade each net rise of S of `r` by more than min_share of its range, from its low to its
    peak: the rises the results table measures (largest rise of S), not every upward step of
    a wiggling S. Set-point jumps are removed first, as in the table."""
    S = storage_without_jumps(r)
    span = float(np.nanmax(S) - np.nanmin(S)) or 1.0
    for low, peak in net_rises(S, min_share * span):
        ax.axvspan(r.t[low], r.t[peak], color="tab:red", alpha=0.15, lw=0)


def _transient_window(runs: dict[str, Run]) -> tuple[float, float]:
    """From just before the last set-point step to 1.5x the time all S are within 5 % of
    their final value (relative to their range after the step)."""
    first = next(iter(runs.values()))
    if first.spec.scenario.trajectories:  # the set-points move over the run: all of it
        return float(first.t[0]), float(first.t[-1])
    t_step = first.setpoint_times[-1] if first.setpoint_times else 0.0
    k0 = min(int(np.searchsorted(first.t, t_step)), len(first.t) - 1)  # a step after the run's end
    t_in = t_step
    for r in runs.values():
        S = r.col("storage")[k0:]
        far = np.abs(S - S[-1]) > 0.05 * max(float(np.ptp(S)), 1e-12)
        if far.any():
            t_in = max(t_in, float(r.t[k0 + np.nonzero(far)[0][-1]]))
    end = min(float(first.t[-1]), t_step + 1.5 * (t_in - t_step) + 10 * first.spec.sample_time_s)
    return t_step - 0.05 * (end - t_step), end


def _caption(fig, runs: dict[str, Run]) -> None:
    """The line-style key under the axes, in a strip the layout keeps free for it."""
    text = "dotted: set-point step (or a trajectory's start and end); dashed: the tank empties (colour of the method)"
    if _removal_time(runs) is not None:
        text += "; dash-dot: the table is removed"
    if _lagging(runs):
        text += "\nx_s: the set-point in use (the energy-budget mode lags it behind x_d while the tank cannot pay)"
    strip = (0.05 + 0.13 * (1 + text.count("\n"))) / fig.get_figheight()  # 7 pt lines [inch] -> figure fraction
    fig.get_layout_engine().set(rect=(0.0, strip, 1.0, 1.0 - strip))
    fig.text(0.01, 0.004, text, fontsize=7, color="0.3", va="bottom")


def _lagging(runs: dict[str, Run]) -> bool:
    """Runs in the energy-budget mode: their diag errors are against the set-point in use."""
    return any(c.startswith("setpoint_lag_") for r in runs.values() for c in r.diag_columns)


def _error_scale(task, values: np.ndarray) -> tuple[float, str]:
    if task.type in ("orientation", "joint"):
        return 180.0 / math.pi, "deg"
    return (1.0, "m") if np.nanmax(np.abs(values)) >= 0.2 else (100.0, "cm")


def _component_labels(task) -> list[str]:
    """Legend text per error component: the world-frame axis of a multi-axis position task."""
    if task.type != "position" or task.dim == 1:
        return [""]
    return [f"[{j}] along ({', '.join(f'{v:.2g}' for v in row)})" for j, row in enumerate(task.axes)]


COMPONENT_STYLES = ("-", ":", "-.")


def _plot_task(ax, runs: dict[str, Run], k: int) -> None:
    first = next(iter(runs.values()))
    task = first.spec.tasks[k]
    err_all = np.concatenate([np.ravel(r.col(f"err_{task.name}")) for r in runs.values()])
    scale, unit = _error_scale(task, err_all)
    components = _component_labels(task)
    for m, r in runs.items():
        e = r.col(f"err_{task.name}")
        e = e[:, None] if e.ndim == 1 else e
        for j in range(e.shape[1]):
            ls = STYLES.get(m, "-") if e.shape[1] == 1 else COMPONENT_STYLES[j % 3]
            ax.plot(r.t, scale * e[:, j], color=COLORS.get(m), ls=ls, lw=1.3,
                    label=LABELS.get(m, m) if j == 0 else None)
    if len(components) > 1:  # explain the line styles once, in black
        for j, text in enumerate(components):
            ax.plot([], [], color="k", ls=COMPONENT_STYLES[j % 3], lw=1.0, label=text)
    lag = f"setpoint_lag_{task.name}"
    for m, r in runs.items():  # how far the set-point in use trails x_d (a wide pale line: not a component's style)
        if lag in r.diag_columns and np.nanmax(r.col(lag)) > 0.0:
            ax.plot(r.t, scale * r.col(lag), color=COLORS.get(m), ls="-", lw=3.0, alpha=0.3,
                    label=f"lag |x_d − x_s| ({LABELS.get(m, m)})")
    _markers(ax, runs)
    t_step = first.setpoint_times[-1] if first.setpoint_times else 0.0
    if first.spec.scenario.trajectories:  # the set-points move over the run: all of it
        t_step = float(first.t[0])
    ax.set_xlim(max(float(first.t[0]), t_step - 0.5), float(first.t[-1]))
    ax.axhline(0.0, color="gray", lw=0.5)
    target = "x_s" if any(lag in r.diag_columns for r in runs.values()) else "x_d"
    what = f"angle of R R_{target[-1]}ᵀ" if task.type == "orientation" else f"x − {target}"
    ax.set_ylabel(f"{task.name}: {what} [{unit}]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")


def plot_task_error(runs: dict[str, Run], k: int, path: Path, title: str) -> Path:
    fig, ax = plt.subplots(figsize=(7.5, 4.0), constrained_layout=True)
    _plot_task(ax, runs, k)
    ax.set_xlabel("time [s]")
    ax.set_title(title)
    _caption(fig, runs)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return Path(path)


def errors_figure(runs: dict[str, Run], title: str):
    """Every task's error, one panel each (the figure, for plot_errors and tests)."""
    first = next(iter(runs.values()))
    r_ = len(first.spec.tasks)
    fig, axes = plt.subplots(r_, 1, figsize=(8.0, 2.4 * r_ + 0.6), sharex=True, constrained_layout=True)
    for k, ax in enumerate(np.atleast_1d(axes)):
        _plot_task(ax, runs, k)
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    _caption(fig, runs)
    return fig


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return Path(path)


def plot_errors(runs: dict[str, Run], path: Path, title: str) -> Path:
    return _save(errors_figure(runs, title), path)


def plot_storage(runs: dict[str, Run], path: Path, title: str) -> Path:
    return _save(storage_figure(runs, title), path)


def storage_figure(runs: dict[str, Run], title: str):
    """S (26) of each method: the transient (top) and the whole run, zoomed on the tails."""
    fig, (ax, tail) = plt.subplots(2, 1, figsize=(7.5, 6.4), constrained_layout=True,
                                   gridspec_kw={"height_ratios": [3, 2]})
    for a in (ax, tail):
        if "classical" in runs:
            _rising_bands(a, runs["classical"])
        for m, r in runs.items():
            a.plot(r.t, r.col("storage"), color=COLORS.get(m), ls=STYLES.get(m, "-"), lw=1.3,
                   label=LABELS.get(m, m))
        _markers(a, runs)
        a.grid(alpha=0.3)
        a.set_ylabel("S [J]")
        a.set_xlabel("time [s]")
    ax.set_xlim(*_transient_window(runs))
    first = next(iter(runs.values()))
    tail.set_xlim(float(first.t[0]), float(first.t[-1]))  # the whole run, edge to edge (no autoscale margin)
    ax.set_title(title + ("\n(red band: a net rise of the classical S, from its low to its peak)" if "classical" in runs
                          else ""), fontsize=11)
    ax.legend(fontsize=8, loc="best")
    E_min = next((r.spec.tank.E_min for r in runs.values() if r.spec.tank is not None), 1.0)
    hi = max(float(np.nanmax(r.col("storage")[-len(r.t) // 2:])) for r in runs.values())
    hi = max(4.0 * E_min, 1.3 * hi)
    lo = min(float(np.nanmin(r.col("storage"))) for r in runs.values())
    tail.set_ylim(lo - 0.05 * (hi - lo), hi)
    tanks = any(r.spec.tank is not None for r in runs.values())
    tail.set_title("whole run, S axis zoomed" + (f" (the tanks stay >= E_min = {E_min:g} J" if tanks else "") +
                   ("; the classical law has no tank)" if tanks and "classical" in runs else ")" if tanks else ""),
                   fontsize=9)
    _caption(fig, runs)
    return fig


def study_figures(runs: dict[str, Run], out_dir: Path) -> list[Path]:
    """The paper's figures for the shipped studies, generic ones for other specs."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    spec = next(iter(runs.values())).spec
    name = spec.name
    if name == "double_pendulum_paper":
        return [
            plot_task_error(runs, 0, out_dir / "fig4_error_x1.png",
                            "Fig. 4: error of the top task x1 (double pendulum)"),
            plot_task_error(runs, 1, out_dir / "fig5_error_x2.png",
                            "Fig. 5: error of the null-space task x2 (double pendulum)"),
            plot_storage(runs, out_dir / "fig6_storage.png", "Fig. 6: storage function S (26), double pendulum"),
        ]
    if name == "panda_paper":
        return [
            plot_storage(runs, out_dir / "fig8_storage.png", "Fig. 8: storage function S (26), Panda"),
            plot_errors(runs, out_dir / "fig9_errors.png", "Fig. 9: errors of all tasks, Panda"),
        ]
    return [
        plot_storage(runs, out_dir / f"{name}_storage.png", f"storage function S (26), {name}"),
        plot_errors(runs, out_dir / f"{name}_errors.png", f"task errors, {name}"),
    ]
