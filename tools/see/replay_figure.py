"""The replay's figure: per joint the controller's torque over the recorded effort, then the
tank and the valves (alpha, sigma) of the replayed steps."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def replay_figure(rp, names: list[str], path: Path) -> Path:
    n = len(names)
    tank = rp.spec.tank is not None
    fig, axes = plt.subplots(n + (2 if tank else 0), 1, figsize=(8.0, 1.6 * n + (3.2 if tank else 0) + 0.8),
                             sharex=True, constrained_layout=True)
    t = rp.rec.t
    for j, ax in enumerate(axes[:n]):
        if rp.rec.effort is not None:
            ax.plot(t, rp.rec.effort[:, j], color="0.6", lw=2.2, label="recorded effort")
        ax.plot(t, rp.tau[:, j], color="tab:green", lw=1.0, label=f"{rp.spec.method} (replayed)")
        ax.set_ylabel(f"{names[j]}\n[Nm]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    if tank:
        axes[n].plot(t, rp.col("tank_energy"), color="tab:green", lw=1.2)
        axes[n].axhline(rp.spec.tank.E_min, color="k", ls=":", lw=0.8)
        axes[n].set_ylabel("E_t [J]")
        axes[n].grid(alpha=0.3)
        axes[n + 1].plot(t, rp.col("alpha"), color="tab:green", lw=1.2, label="alpha")
        axes[n + 1].plot(t, rp.col("hierarchy_valve"), color="tab:purple", lw=1.0, ls="--", label="sigma")
        axes[n + 1].set_ylabel("valves [1]")
        axes[n + 1].set_ylim(-0.05, 1.05)
        axes[n + 1].legend(fontsize=8, loc="best")
        axes[n + 1].grid(alpha=0.3)
    axes[-1].set_xlabel("time since the first recorded sample [s]")
    fig.suptitle(f"replay of {rp.rec.topic} through {rp.spec.name} ({rp.spec.method})")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
