"""Figures of runs on a plant: tank energy and valve per method, torques against limits.

`plant_tank.png`: E_t [J] and the valve alpha over time, one line per method (the
classical law has no tank). `plant_torques_<method>.png`: per joint, the commanded and
the applied torque [Nm] and the torque limits (dashed), so clipping shows where it acts.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from tankctl.tools.sim.record import Run  # noqa: E402

from .plots import COLORS, LABELS, STYLES  # noqa: E402


def plot_tank(runs: dict[str, Run], path: Path) -> Path:
    fig, (ax_e, ax_a) = plt.subplots(2, 1, figsize=(7.0, 5.0), sharex=True)
    for m, r in runs.items():
        if r.spec.tank is None:
            continue
        kw = dict(color=COLORS.get(m, "gray"), ls=STYLES.get(m, "-"), label=LABELS.get(m, m), lw=1.2)
        ax_e.plot(r.t, r.col("tank_energy"), **kw)
        ax_a.plot(r.t, r.col("alpha"), **kw)
        ax_e.axhline(r.spec.tank.E_min, color="k", lw=0.6, ls=":")
    first = next(iter(runs.values()))
    ax_e.set_ylabel("tank energy E_t [J]")
    ax_a.set_ylabel("valve alpha [1]")
    ax_a.set_xlabel("t [s]")
    ax_e.set_title(f"{first.spec.name} on the plant: {first.plant.source}", fontsize=9)
    ax_e.legend(fontsize=8)
    for ax in (ax_e, ax_a):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_torques(r: Run, path: Path) -> Path:
    log, n = r.plant, r.spec.n
    cols = 2 if n > 3 else 1
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(7.5, 1.5 * rows + 0.8), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j % rows, j // rows]
        ax.plot(r.t, log.tau_cmd[:, j], color="0.6", lw=0.8, label="commanded")
        ax.plot(r.t, log.tau_applied[:, j], color=COLORS.get(r.method, "k"), lw=1.0, label="applied")
        if log.torque_limit is not None:
            for s in (-1, 1):
                ax.axhline(s * log.torque_limit[j], color="k", ls="--", lw=0.6)
        ax.set_ylabel(f"tau {j + 1} [Nm]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for j in range(n, rows * cols):
        axes[j % rows, j // rows].axis("off")
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    clipped = int(log.torque_clipped.sum()), int(log.rate_clipped.sum())
    fig.suptitle(f"{r.spec.name} {LABELS.get(r.method, r.method)}: torque-clipped samples {clipped[0]}, "
                 f"rate-clipped {clipped[1]}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plant_figures(runs: dict[str, Run], out_dir: Path) -> list[Path]:
    """The plant figures of `runs` (method -> Run on a plant) into out_dir."""
    if not runs:
        return []
    out_dir = Path(out_dir)
    files = [plot_tank(runs, out_dir / "plant_tank.png")]
    files += [plot_torques(r, out_dir / f"plant_torques_{m}.png") for m, r in runs.items()]
    return files
