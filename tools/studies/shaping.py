"""Set-point shaping on the Panda study (IV-B): the torque rate at the set-point step.

The paper's step moves x1 by 10 cm and x2 by 5 cm in one sample: the commanded torque then
jumps by up to 10.4 Nm (classical, proposed) and 24.6 Nm (previous, 0.1 s after the step) within 1 ms, while a
Franka accepts at most 1000 Nm/s (1 Nm per sample). With the step's shaping (rate limit
and first-order filter, runtime parameters of each task) the same scenario is run and
compared: max |tau_k+1 - tau_k| per sample, S, and the final task errors.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from tankctl.spec.load import load_spec, parse_spec, with_method
from tankctl.spec.model import METHODS, Spec
from tankctl.tools.sim.loop import run
from tankctl.tools.sim.record import Run

from .frame import Study, progress_bar, pyplot, save

# The shaping used (runtime parameters rate_limit_*, time_constant_*): on the two tasks
# whose set-point steps. 10 cm at 0.1 m/s: the new set-point is reached ~1.05 s later.
SHAPING = {"x1": {"rate_limit": 0.1, "time_constant": 0.05}, "x2": {"rate_limit": 0.1, "time_constant": 0.05}}
TORQUE_RATE_LIMIT_NM = 1.0  # libfranka's 1000 Nm/s at 1 kHz [Nm per sample]


def shaped(spec: Spec, shaping: dict = SHAPING) -> Spec:
    """The spec with `shaping` as the defaults of its tasks' shaping parameters."""
    raw = copy.deepcopy(spec.raw)
    for t in raw["tasks"]:
        if t["name"] in shaping:
            t["shaping"] = dict(shaping[t["name"]])
    return parse_spec(raw, source=f"{spec.name} (shaped)")


def torque_steps(r: Run) -> np.ndarray:
    """(N-1,) max over joints of |tau_k+1 - tau_k| [Nm]."""
    return np.abs(np.diff(r.tau, axis=0)).max(axis=1)


def runs(spec_name: str = "panda_paper", progress=None) -> dict[tuple[str, str], Run]:
    """{(method, 'paper' | 'shaped'): Run} with the generated backend."""
    base = load_spec(spec_name)
    todo = [(m, kind) for m in METHODS for kind in ("paper", "shaped")]
    out = {}
    for m, kind in progress_bar(todo, "shaping study", progress):
        spec = with_method(base, m)
        out[(m, kind)] = run(spec if kind == "paper" else shaped(spec), "generated", progress=False)
    return out


def table(all_runs: dict[tuple[str, str], Run]) -> str:
    lines = ["| method | set-point | max abs dtau per sample [Nm] (t [s]) | final errors |", "|---|---|---|---|"]
    for (m, kind), r in all_runs.items():
        d = torque_steps(r)
        k = int(np.argmax(d))
        errs = ", ".join(f"{float(r.task_error(j)[-1]):.2g}" for j in range(len(r.spec.tasks)))
        lines.append(f"| {m} | {kind} | {d[k]:.3g} ({r.t[k + 1]:.3f}) | {errs} |")
    shaping = "; ".join(f"{k}: rate limit {v['rate_limit']} m/s, filter {v['time_constant']} s" for k, v in SHAPING.items())
    return "\n".join(lines) + f"\n\nShaping: {shaping}.\n"


def figure(all_runs: dict[tuple[str, str], Run], path: Path) -> Path:
    """max |dtau| per sample and S over time, paper's step vs shaped, per method."""
    fig, (a1, a2) = pyplot().subplots(2, 1, figsize=(8, 6), sharex=True)
    for (m, kind), r in all_runs.items():
        style = "-" if kind == "shaped" else ":"
        a1.semilogy(r.t[1:], np.maximum(torque_steps(r), 1e-6), style, label=f"{m} ({kind})")
        a2.plot(r.t, r.col("storage"), style, label=f"{m} ({kind})")
    a1.axhline(TORQUE_RATE_LIMIT_NM, color="k", lw=0.8)
    a1.set_ylabel("max |tau_k+1 - tau_k| [Nm]")
    a1.set_title("Panda IV-B: the paper's set-point step vs shaped (rate limit 0.1 m/s, filter 50 ms)")
    a2.set_ylabel("S [J]")
    a2.set_xlabel("t [s]")
    a1.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    return save(fig, path, dpi=110)


STUDY = Study("shaping", runs=runs,
              tables=lambda all_runs: {"shaping.md": table(all_runs)},
              figures=lambda all_runs, out_dir: [figure(all_runs, Path(out_dir) / "shaping_torque_rate.png")])

if __name__ == "__main__":
    raise SystemExit(STUDY.cli())
