"""The contact figure of a run in a scene: the table's force on the probe (MuJoCo's contact
solver) and the probe's height over time, one line per law (tankctl.tools.sim.scene.report)."""

from __future__ import annotations

from pathlib import Path

from tankctl.tools.sim.record import Run
from tankctl.tools.sim.scene.report import commanded_down_N, probe_path

from .plots import COLORS, LABELS, STYLES, plt


def contact_figure(runs: dict[str, Run], path: Path) -> Path:
    """The table's force on the probe and the probe's height over time, one line per method."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    spec = next(iter(runs.values())).spec
    sc = spec.scenario.scene
    for m, r in runs.items():
        p = probe_path(r)
        kw = dict(color=COLORS.get(m, "gray"), ls=STYLES.get(m, "-"), label=LABELS.get(m, m))
        a1.plot(r.t, r.contact[:, 2], **kw)
        a2.plot(r.t, (p[:, 2] - p[0, 2]) * 100, **kw)
    command = commanded_down_N(spec)
    a1.axhline(command, color="k", lw=0.8, ls="--", label="commanded")
    peak = max(float(r.contact[:, 2].max()) for r in runs.values())
    top = 2.0 * max(abs(command), 1.0)
    if peak > top:  # an impact's one-sample peak would flatten the press: clip it and say how high
        a1.set_ylim(-0.1 * top, top)
        a1.text(0.01, 0.95, f"impact peak {peak:.0f} N (clipped)", transform=a1.transAxes, fontsize=8, va="top")
    for a in (a1, a2):
        if sc.removed_at_s is not None:
            a.axvline(sc.removed_at_s, color="k", lw=0.8, ls=":")
        a.grid(alpha=0.3)
    a1.set_ylabel("table force on the probe, up [N]")
    a2.set_ylabel("probe height change [cm]")
    a2.set_xlabel("t [s]")
    a1.set_title(f"{spec.name}: contact with the {sc.type} (MuJoCo)" +
                 (f", removed at {sc.removed_at_s:g} s" if sc.removed_at_s is not None else ""))
    a1.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
