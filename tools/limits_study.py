"""The Panda IV-B run with the Franka limits (spec `limits: {preset: franka}`) beside the
paper's run: how often each limit acted, the energy the tank accounted for them, a figure.

    python -m tankctl.tools.limits_study [OUT_DIR]      (default out/limits)

Generated backend, MuJoCo RK4 at 1 ms (tankctl.tools.simulate), proposed law; with and
without `tank.settle` for the limited run.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from tankctl.spec.load import load_spec, parse_spec
from tankctl.spec.model import Spec

from .simulate import Run, run

RATE_NM_PER_S = 1000.0  # the preset's torque-rate bound


def with_franka(spec: Spec, settle: bool = False) -> Spec:
    raw = {**spec.raw, "limits": {"preset": "franka"}, "tank": {**spec.raw["tank"], "settle": settle}}
    return parse_spec(raw, source=f"{spec.name} (franka limits)")


def runs(progress=None) -> dict[str, Run]:
    from tqdm import tqdm

    base = load_spec("panda_paper")
    specs = {"paper": base, "franka": with_franka(base), "franka, settled": with_franka(base, True)}
    return {k: run(s, "generated", progress=False)
            for k, s in tqdm(specs.items(), desc="limits study", unit="run", file=progress or sys.stderr)}


def summary(r: Run) -> dict:
    """Samples in which each limit acted, energies accounted [J], final errors."""
    out = {"samples": len(r.t)}
    for name in ("saturated", "rate_limited", "barrier_joints"):
        out[name] = int((r.col(name) > 0).sum())
    out["joint_clips"] = int(r.col("rate_limited").sum() + r.col("saturated").sum())
    out["clip_energy"] = float(r.col("clip_energy").sum())
    out["unaccounted"] = float(r.col("unaccounted").sum())
    out["max_dtau"] = float(np.abs(np.diff(r.tau, axis=0)).max())
    out["E_end"] = float(r.col("tank_energy")[-1])
    out["err_x1"], out["err_x2"] = float(r.task_error(0)[-1]), float(r.task_error(1)[-1])
    return out


def table(rs: dict[str, Run]) -> str:
    paper = rs["paper"]
    lines = ["| run | samples rate-limited (joint clips) | samples saturated | barrier active | clip energy drawn [J] "
             "| unaccounted [J] | max abs dtau per sample [Nm] | E(8 s) [J] | final error x1 / x2 [m] |",
             "|---|---|---|---|---|---|---|---|---|"]
    p = paper
    lines.append(f"| paper | – | – | – | – | – | {np.abs(np.diff(p.tau, axis=0)).max():.3g} | "
                 f"{p.col('tank_energy')[-1]:.4g} | {p.task_error(0)[-1]:.2g} / {p.task_error(1)[-1]:.2g} |")
    for key in ("franka", "franka, settled"):
        s = summary(rs[key])
        lines.append(f"| {key} | {s['rate_limited']} ({s['joint_clips']}) | {s['saturated']} | {s['barrier_joints']} | "
                     f"{s['clip_energy']:.3g} | {s['unaccounted']:.2g} | {s['max_dtau']:.3g} | {s['E_end']:.4g} | "
                     f"{s['err_x1']:.2g} / {s['err_x2']:.2g} |")
    return "\n".join(lines)


def figure(rs: dict[str, Run], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paper, lim = rs["paper"], rs["franka"]
    fig, ax = plt.subplots(2, 2, figsize=(11, 6.4), constrained_layout=True)
    win = (1.995, 2.06)
    for j, c in ((1, "tab:blue"), (3, "tab:orange"), (5, "tab:green")):
        ax[0, 0].plot(paper.t, paper.tau[:, j], color=c, ls="--", lw=1.0, label=f"τ{j + 1} paper")
        ax[0, 0].plot(lim.t, lim.tau[:, j], color=c, lw=1.3, label=f"τ{j + 1} Franka limits")
    ax[0, 0].set(xlim=win, xlabel="time [s]", ylabel="joint torque [Nm]", title="torque at the set-point step (t = 2 s)")
    for r, ls, label in ((paper, "--", "paper"), (lim, "-", "Franka limits")):
        ax[0, 1].plot(r.t[1:], np.abs(np.diff(r.tau, axis=0)).max(axis=1), ls=ls, lw=1.2, label=label)
    ax[0, 1].axhline(RATE_NM_PER_S * lim.spec.sample_time_s, color="k", lw=0.8, label="bound 1 Nm / sample")
    ax[0, 1].set(xlim=win, yscale="log", xlabel="time [s]", ylabel="max_j |τ_j(k) − τ_j(k−1)| [Nm]",
                 title="torque change per sample")
    for r, ls, label in ((paper, "--", "paper"), (lim, "-", "Franka limits")):
        ax[1, 0].plot(r.t, r.col("tank_energy"), ls=ls, lw=1.2, label=label)
    ax[1, 0].set(xlim=(1.9, 3.0), xlabel="time [s]", ylabel="tank energy E [J]",
                 title="tank (pays the clipping's work)")
    for r, ls, label in ((paper, "--", "paper"), (lim, "-", "Franka limits")):
        ax[1, 1].plot(r.t, r.task_error(0), ls=ls, lw=1.2, label=f"|e_x1| {label}")
        ax[1, 1].plot(r.t, r.task_error(1), ls=ls, lw=1.0, label=f"|e_x2| {label}")
    ax[1, 1].set(yscale="log", xlabel="time [s]", ylabel="task error [m]", title="task errors (Fig. 4/5)")
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return Path(path)


def main(out_dir: Path = Path("out/limits")) -> int:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rs = runs()
    text = table(rs)
    (out_dir / "limits_table.md").write_text(text + "\n")
    print(text)
    print(f"wrote {figure(rs, out_dir / 'limits_panda.png')}")
    from .audit.limits import study_figure

    path, rows = study_figure(out_dir / "limits_hard_push.png")
    lines = ["| push | largest rise of S − W_ext [J] | E − E_min min [J] | max T [J] | joint 7 past its limit [rad] "
             "| unaccounted [J] |", "|---|---|---|---|---|---|"]
    for label, a in rows:
        lines.append(f"| {label} | {a.max_window_rise_J:.2g} | {a.min_E_minus_E_min_J:.2g} | {a.max_kinetic_J:.3g} "
                     f"| {max(a.max_past_limit_rad, 0.0):.3g} | {a.unaccounted_J:.2g} |")
    (out_dir / "limits_push_table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(*(Path(a) for a in sys.argv[1:2])))
