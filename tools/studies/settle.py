"""Settled samples (tank.settle) against today's bookkeeping: the largest one-step rise of S
beyond the external work, per study, and a figure of the per-sample balance.

    python -m tankctl.tools.studies.settle [OUT_DIR]      (default out/settle)

Cases: the paper studies (panda_paper, double_pendulum_paper), the interaction scenes of
tankctl.tools.sim.interaction (wall, spring, pulse) and a large step on the Panda
(tools/examples/panda_large_step.yaml), for the previous and proposed laws, each with
settle off and on; generated backend, exact-model plant (MuJoCo RK4, zero-order hold).
Rise per sample: S_{k+1} - S_k - W_ext,k, set-point changes excluded (tankctl.tools.sim.metrics).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tankctl.spec.load import load_spec, parse_spec, with_method
from tankctl.spec.model import Spec
from tankctl.tools.sim import interaction as it
from tankctl.tools.sim.loop import run
from tankctl.tools.sim.metrics import setpoint_change_samples
from tankctl.tools.sim.record import Run

from .frame import Study, progress_bar, pyplot, save

LARGE_STEP = Path(__file__).parents[1] / "examples" / "panda_large_step.yaml"
STUDIES = {"panda_paper": "panda_paper", "double_pendulum_paper": "double_pendulum_paper",
           "panda_large_step": str(LARGE_STEP)}
METHODS = ("previous", "proposed")


def with_settle(spec: Spec, on: bool) -> Spec:
    raw = spec.raw
    return parse_spec({**raw, "tank": {**raw["tank"], "settle": on}}, source=f"{spec.name} (settle {on})")


def rises(r: Run, tau_ext: np.ndarray | None = None) -> np.ndarray:
    """(N-1,) S_{k+1} - S_k - W_ext,k [J], 0 across set-point changes."""
    dq = np.diff(r.q, axis=0)
    w_ext = np.zeros(len(dq)) if tau_ext is None else np.einsum("ij,ij->i", tau_ext[:-1], dq)
    inc = np.diff(r.col("storage")) - w_ext
    inc[setpoint_change_samples(r) - 1] = 0.0
    return inc


def cases(progress=None):
    """Yield (case, method, settle, Run, rises) for every case."""
    todo = [(k, m, on) for k in (*STUDIES, "wall", "spring", "pulse") for m in METHODS for on in (False, True)]
    for key, method, on in progress_bar(todo, "settle study", progress):
        if key in STUDIES:
            spec = with_settle(with_method(load_spec(STUDIES[key]), method), on)
            r = run(spec, "generated", progress=False)
            yield key, method, on, r, rises(r)
        else:
            spec = with_settle(with_method(load_spec("panda_paper"), method), on)
            ir = it.simulate(spec, it.scenes(spec)[key])
            yield key, method, on, ir.run, rises(ir.run, ir.tau_ext)


def table(results: dict) -> str:
    lines = ["| case | method | largest rise of S − W_ext in one sample, today [J] | settled [J] "
             "| unsettled (tank at E_min), total [J] |", "|---|---|---|---|---|"]
    for (key, method), (off, on, unsettled) in results.items():
        lines.append(f"| {key} | {method} | {max(off.max(), 0.0):.2g} | {max(on.max(), 0.0):.2g} | {unsettled:.2g} |")
    return "\n".join(lines)


def figure(runs: dict, path: Path) -> Path:
    """Large step: the tank energy (settled vs today) and the per-sample change of S."""
    fig, axes = pyplot().subplots(2, len(METHODS), figsize=(10, 5.8), sharex=True, constrained_layout=True)
    style = {False: ("tab:red", "--", "today's bookkeeping"), True: ("tab:blue", "-", "settled")}
    for col, method in enumerate(METHODS):
        for on, (color, ls, label) in style.items():
            r, inc = runs[(method, on)]
            axes[0, col].plot(r.t, r.col("tank_energy"), color=color, ls=ls, lw=1.2, label=label)
            axes[1, col].plot(r.t[1:], inc, color=color, ls=ls, lw=1.0, label=label)
        axes[0, col].set_title(f"{method}: 15 cm / 0.3 rad step at t = 0.2 s", fontsize=10)
        axes[0, col].set_ylabel("tank energy E [J]")
        axes[1, col].set_yscale("symlog", linthresh=1e-6)
        axes[1, col].set_ylabel("S(k+1) − S(k) [J]")
        axes[1, col].set_xlabel("time [s]")
        axes[1, col].set_xlim(0.15, 0.6)
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    return save(fig, path)


def runs(progress=None) -> tuple[dict, dict]:
    """({(case, method): [rises off, rises on, unsettled total]}, {(method, settle): (Run, rises)}
    of the large step, which the figure shows)."""
    results, large = {}, {}
    for key, method, on, r, inc in cases(progress):
        off_on = results.setdefault((key, method), [None, None, 0.0])
        off_on[int(on)] = inc
        if on:
            off_on[2] = float(r.col("unsettled").sum())
        if key == "panda_large_step":
            large[(method, on)] = (r, inc)
    return results, large


STUDY = Study("settle", runs=runs, tables=lambda res: {"settle_table.md": table(res[0]) + "\n"},
              figures=lambda res, out_dir: [figure(res[1], Path(out_dir) / "settle_large_step.png")])

if __name__ == "__main__":
    raise SystemExit(STUDY.cli())
