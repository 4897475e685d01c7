"""The Panda IV-B run with the Franka limits (spec `limits: {preset: franka}`) beside the
paper's run: how often each limit acted, the energy the tank accounted for them, a figure;
and the mild and the hard push of tankctl.tools.audit.limits, audited, in a second figure.

    python -m tankctl.tools.studies.limits [OUT_DIR]      (default out/limits)

Generated backend, MuJoCo RK4 at 1 ms (tankctl.tools.sim.loop), proposed law; with and
without `tank.settle` for the limited run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tankctl.spec.load import load_spec, parse_spec
from tankctl.spec.model import Spec
from tankctl.tools.audit import energy as en
from tankctl.tools.audit import limits as al
from tankctl.tools.sim.loop import run
from tankctl.tools.sim.record import Run

from .frame import Study, progress_bar, pyplot, save

RATE_NM_PER_S = 1000.0  # the preset's torque-rate bound


def with_franka(spec: Spec, settle: bool = False) -> Spec:
    raw = {**spec.raw, "limits": {"preset": "franka"}, "tank": {**spec.raw["tank"], "settle": settle}}
    return parse_spec(raw, source=f"{spec.name} (franka limits)")


# The hard-push cases of the README's second figure (tankctl.tools.audit.limits): the Franka
# preset, settled, beta = 0, plant without hard stops.
PUSHES = {"mild: 40 N + 15 Nm into walls": al.Case("wall", "franka", True, 0.0, False),
          "hard: 15 Nm twist past the 12 Nm wrist, then 100 N / 60 N": al.Case("hard_push", "franka", True, 0.0, False)}
PUSH_TANK_E_MIN_J = 1.0  # panda_paper's E_min


def runs(progress=None) -> dict:
    """{"iv_b": {"paper" | "franka" | "franka, settled": Run}, "push": {label: (trace, EnergyAudit)}}."""
    base = load_spec("panda_paper")
    specs = {"paper": base, "franka": with_franka(base), "franka, settled": with_franka(base, True)}
    todo = [("iv_b", k) for k in specs] + [("push", k) for k in PUSHES]
    out, ctrls = {"iv_b": {}, "push": {}}, {}
    for kind, k in progress_bar(todo, "limits study", progress):
        if kind == "iv_b":
            out[kind][k] = run(specs[k], "generated", progress=False)
        else:
            out[kind][k] = al.run_case(PUSHES[k], ctrls)
    return out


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
    paper, lim = rs["paper"], rs["franka"]
    fig, ax = pyplot().subplots(2, 2, figsize=(11, 6.4), constrained_layout=True)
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
    return save(fig, path)


def push_figure(pushes: dict, path: Path) -> Path:
    """The mild and the hard push on the Franka preset: tank, joint 7's torque against its
    bound, joint 7 against its limit, and the audit's S - S(0) - W_ext."""
    fig, ax = pyplot().subplots(2, 2, figsize=(11, 6.4), constrained_layout=True)
    for (label, (tr, a)), colour in zip(pushes.items(), ("tab:blue", "tab:red")):
        st = en.storage(tr)
        R = st["S"] - st["S"][0] - en.external_work(tr)
        upper = en.model_limits(tr.spec)[1][al.JOINT]
        ax[0, 0].plot(tr.t, st["E"], color=colour, lw=1.2, label=label)
        ax[0, 1].plot(tr.t, np.abs(tr.tau[:, al.JOINT]), color=colour, lw=1.0, label=label)
        ax[1, 0].plot(tr.t, tr.q[: tr.N, al.JOINT] - upper, color=colour, lw=1.2, label=label)
        ax[1, 1].plot(tr.t, R, color=colour, lw=1.2, label=f"{label} (largest rise {a.max_window_rise_J:.1e} J)")
    ax[0, 0].axhline(PUSH_TANK_E_MIN_J, color="k", lw=0.8, ls=":", label="E_min")
    ax[0, 0].set(xlabel="time [s]", ylabel="tank energy E [J]", title="tank")
    ax[0, 1].axhline(al.FRANKA_TORQUE_NM[al.JOINT], color="k", lw=0.8, label="bound 12 Nm")
    ax[0, 1].set(xlabel="time [s]", ylabel="|τ7| [Nm]", title="joint 7 torque against its bound")
    ax[1, 0].axhline(0.0, color="k", lw=0.8, label="URDF limit")
    ax[1, 0].set(xlabel="time [s]", ylabel="q7 − q7,max [rad]", title="joint 7 against its limit (plant without stops)")
    ax[1, 1].set(xlabel="time [s]", ylabel="S − S(0) − W_ext [J]", title="energy audit (S from the plant, ≤ 0: passive)")
    for x in ax.flat:
        x.grid(alpha=0.3)
        x.legend(fontsize=7)
    return save(fig, path)


def push_table(pushes: dict) -> str:
    lines = ["| push | largest rise of S − W_ext [J] | E − E_min min [J] | max T [J] | joint 7 past its limit [rad] "
             "| unaccounted [J] |", "|---|---|---|---|---|---|"]
    for label, (_, a) in pushes.items():
        lines.append(f"| {label} | {a.max_window_rise_J:.2g} | {a.min_E_minus_E_min_J:.2g} | {a.max_kinetic_J:.3g} "
                     f"| {max(a.max_past_limit_rad, 0.0):.3g} | {a.unaccounted_J:.2g} |")
    return "\n".join(lines) + "\n"


STUDY = Study("limits", runs=runs,
              tables=lambda res: {"limits_table.md": table(res["iv_b"]) + "\n",
                                  "limits_push_table.md": push_table(res["push"])},
              figures=lambda res, out_dir: [figure(res["iv_b"], Path(out_dir) / "limits_panda.png"),
                                            push_figure(res["push"], Path(out_dir) / "limits_hard_push.png")])

if __name__ == "__main__":
    raise SystemExit(STUDY.cli())
