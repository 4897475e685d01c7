"""`tankctl audit SPEC`: search for the disturbance that makes the spec's controller create
energy, then judge the worst one found (tools/docs/audit.md).

Verdict. With settled samples (tank.settle) the contract is exact on the model's own plant:
the worst rise of S - W_ext must stay <= `tol` (default 1e-6 J). Without them it promises the
explicit estimate's error only: a worst rise above `tol` passes only if it is that error, i.e.
if the same disturbance with settled samples (which settle each sample's exact work) creates
no more than `tol`. The classical law has no tank to settle with: its worst rise passes only
if it shrinks when the same disturbance runs at dt/2 and dt/4 (by SHRINK per halving, or to
within `tol`); a rise that does not shrink is energy the law creates. A step that returns an
error status fails.

Writes OUT/worst.json (the program: replay it with --replay), OUT/audit.md (the verdict, the
table of the worst runs, the dt check) and OUT/worst.png (S - W_ext, E and |tau| against the
bounds over the worst run).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tankctl.errors import TankctlError
from tankctl.spec.model import Spec, settles

from . import program as pg
from . import search

TOL_J = 1e-6
SHRINK = 1.5  # an O(dt^2)-per-sample error over events of fixed length shrinks about x2 per halving of dt
DEFAULT_DURATION_S = 2.0
TOP = 8  # runs in the report's table


@dataclass(frozen=True)
class Verdict:
    passed: bool
    line: str  # the one line printed
    refined: list  # (dt [s], rise [J]) of the worst program's runs at smaller dt (classical law), else []
    settled_J: float | None = None  # the worst program's rise with settled samples (unsettled tank laws)


def judge(spec: Spec, worst: search.Outcome, tol_J: float, controller=None, outcomes=()) -> Verdict:
    """The verdict of the module docstring on the worst outcome (and, for error statuses, on
    every outcome of the search)."""
    p = pg.Program.from_json(worst.program)
    failed = max((o for o in (worst, *outcomes) if o.failures), key=lambda o: o.failures, default=None)
    if failed is not None:
        return Verdict(False, f"{failed.failures} controller steps returned an error status under: "
                              f"{pg.describe(pg.Program.from_json(failed.program))}", [])
    if worst.rise_J <= tol_J:
        return Verdict(True, f"no disturbance found that creates more than {tol_J:.3g} J "
                             f"(worst rise {worst.rise_J:.3g} J)", [])
    if settles(spec):
        return Verdict(False, f"a disturbance creates {worst.rise_J:.3g} J (> {tol_J:.3g} J, settled samples): "
                              f"{pg.describe(p)}", [])
    if spec.method != "classical":  # is it the explicit estimate? settled samples make exactly that exact
        settled = settled_variant(spec)
        again = _rerun(settled, p)
        if again.ran_s < worst.ran_s - 1e-9:  # ended sooner: it says nothing about the rest
            return Verdict(False, f"inconclusive: a disturbance creates {worst.rise_J:.3g} J not settled, and the "
                                  f"settled re-run ended at {again.ran_s:.3g} s ({again.diverged}): {pg.describe(p)}",
                           [(p.dt_s, worst.rise_J)], again.rise_J)
        if again.rise_J <= tol_J and not again.failures:
            return Verdict(True, f"no disturbance found that creates energy beyond the sampled loop's explicit "
                                 f"estimate (not settled: worst rise {worst.rise_J:.3g} J; the same disturbance with "
                                 f"tank.settle: true {again.rise_J:.3g} J)", [(p.dt_s, worst.rise_J)],
                           again.rise_J)
        return Verdict(False, f"a disturbance creates {worst.rise_J:.3g} J, and {again.rise_J:.3g} J with settled "
                              f"samples too: {pg.describe(p)}", [(p.dt_s, worst.rise_J)], again.rise_J)
    refined, short = [(p.dt_s, worst.rise_J)], False
    for f in (0.5, 0.25):
        q = pg.Program.from_json({**worst.program, "dt_s": p.dt_s * f})
        o = _rerun(spec, q, controller)
        refined.append((q.dt_s, o.rise_J))
        short = short or o.ran_s < worst.ran_s - 1e-9
    if short:
        return Verdict(False, f"inconclusive: a disturbance creates {worst.rise_J:.3g} J and a re-run at a smaller dt "
                              f"ended sooner: {pg.describe(p)}", refined)
    # each halving shrinks the rise by SHRINK, or leaves it within the tolerance
    shrinks = all(b <= a / SHRINK or b <= tol_J for (_, a), (_, b) in zip(refined, refined[1:]))
    rises = ", ".join(f"{r:.3g} J at {d * 1e3:.3g} ms" for d, r in refined)
    if shrinks:
        return Verdict(True, f"no disturbance found that creates energy beyond the sampled loop's error (worst rise "
                             f"{rises}, shrinking with dt)", refined)
    return Verdict(False, f"a disturbance creates {worst.rise_J:.3g} J that does not shrink with dt ({rises}): "
                          f"{pg.describe(p)}", refined)


def settled_variant(spec: Spec) -> Spec:
    """`spec` with tank.settle: true (the step that settles each sample's exact work)."""
    from tankctl.spec.load import parse_spec

    return parse_spec({**spec.raw, "tank": {**spec.raw["tank"], "settle": True}}, source=f"{spec.name} (settled)")


def _rerun(spec: Spec, p: pg.Program, controller=None) -> search.Outcome:
    import time

    t0 = time.perf_counter()
    return search.outcome(trace_of(spec, p, controller), p, time.perf_counter() - t0)


def trace_of(spec: Spec, p: pg.Program, controller=None):
    from tankctl.pipeline import compiled_controller

    return search.trace(spec, p, controller if controller is not None else compiled_controller(spec))


def figure(spec: Spec, tr, path: Path) -> Path:
    """S - W_ext (net of the plant's error), the tank and |tau_j| / bound over one run."""
    from tankctl.tools.audit import energy as en
    from tankctl.tools.studies.frame import pyplot, save

    plt = pyplot()
    R = en.residual(tr, net_of_plant=True)
    fig, ax = plt.subplots(3, 1, figsize=(8.0, 7.0), sharex=True, constrained_layout=True)
    ax[0].plot(tr.t, R, lw=0.9)
    j, k = en.rise_window(R)
    ax[0].axvspan(tr.t[j], tr.t[k], color="tab:red", alpha=0.15, lw=0)  # the largest rise's window
    ax[0].set_ylabel("S − S(0) − W_ext [J]")
    ended = f"; ended: {tr.diverged}" if tr.diverged else ""
    ax[0].set_title(f"{spec.name} ({spec.method}): the worst disturbance found\n"
                    f"largest rise {en.max_rise(R):.3g} J (shaded){ended}", fontsize=9)
    if spec.method != "classical":
        ax[1].plot(tr.t, tr.state_probe[:, 0], lw=0.9, label="E")
        ax[1].axhline(spec.tank.E_min, color="k", ls="--", lw=0.6, label="E_min")
        ax[1].legend(loc="upper right", fontsize=8)
    ax[1].set_ylabel("tank E [J]")
    lim = spec.limits
    if lim is not None and lim.torque is not None and np.all(np.isfinite(lim.torque)):
        for jj in range(spec.n):
            ax[2].plot(tr.t, np.abs(tr.tau[:, jj]) / lim.torque[jj], lw=0.7, label=f"joint {jj + 1}")
        ax[2].legend(loc="upper left", fontsize=7, ncol=spec.n)
        ax[2].axhline(1.0, color="k", ls="--", lw=0.6)
        ax[2].set_ylabel("|τ_j| / bound")
    else:
        ax[2].plot(tr.t, np.abs(tr.tau), lw=0.7)
        ax[2].set_ylabel("|τ_j| [Nm]")
    ax[2].set_xlabel("t [s]")
    save(fig, path)
    return path


def report(spec: Spec, result: search.Result, verdict: Verdict, tol_J: float) -> str:
    runs = sorted(result.outcomes, key=lambda o: -o.score)[:TOP]
    lines = [f"# tankctl audit: {spec.name} ({spec.method})", "",
             f"{len(result.outcomes)} disturbance programs in {result.wall_s:.0f} s ({result.method}); "
             f"settled samples: {'on' if settles(spec) else 'off'}; tolerance {tol_J:.3g} J.", "",
             f"**{'PASS' if verdict.passed else 'FAIL'}**: {verdict.line}", "",
             "| rise of S − W_ext [J] | unaccounted [J] | rate yielded (samples) | disturbance |", "|---|---|---|---|"]
    for o in runs:
        lines.append(f"| {o.rise_J:.3g} | {o.unaccounted_J:.3g} | {o.yielded_samples} | "
                     f"{pg.describe(pg.Program.from_json(o.program))}{f' (ended: {o.diverged})' if o.diverged else ''} |")
    if verdict.settled_J is not None:
        lines += ["", f"The worst program with `tank.settle: true`: rise {verdict.settled_J:.3g} J (settled samples "
                      "settle each sample's exact work: what remains is what the law itself creates)."]
    elif len(verdict.refined) > 1:
        lines += ["", "The worst program at smaller sample times (a sampled loop's error shrinks with dt):", "",
                  "| dt [ms] | rise [J] |", "|---|---|"] + [f"| {d * 1e3:.3g} | {r:.3g} |" for d, r in verdict.refined]
    return "\n".join(lines) + "\n"


def main_audit(spec: Spec, budget_s: float, method: str, seed: int, out: Path, tol_J: float,
               duration_s: float = DEFAULT_DURATION_S, workers: int | None = None, replay: Path | None = None,
               max_evals: int | None = None, progress: bool = True) -> int:
    """The command; returns the exit status (0 pass, 3 a disturbance that creates energy)."""
    from tankctl.outputs import output_dir

    if method not in search.METHODS:
        raise TankctlError(f"--method: {method!r} is not a search method; expected one of {', '.join(search.METHODS)}")
    if not (budget_s > 0 and math.isfinite(budget_s)):
        raise TankctlError(f"--budget: {budget_s} is not valid; expected a time budget > 0 [s]")
    if workers is not None and workers < 1:
        raise TankctlError(f"--workers: {workers} is not valid; expected a number of processes >= 1")
    if seed < 0:
        raise TankctlError(f"--seed: {seed} is not valid; expected a seed >= 0")
    if max_evals is not None and max_evals < 1:
        raise TankctlError(f"--max-runs: {max_evals} is not valid; expected a number of runs >= 1")
    if not (tol_J > 0 and math.isfinite(tol_J)):
        raise TankctlError(f"--tol: {tol_J} is not valid; expected an energy > 0 [J]")
    if not (0.1 <= duration_s <= 60.0):
        raise TankctlError(f"--duration: {duration_s} is not valid; expected 0.1 to 60 s per run")
    out = output_dir(out, "--out", ("worst.json", "audit.md", "worst.png"))
    if replay is not None:
        return _replay(spec, replay, out, tol_J)
    from tankctl.pipeline import compiled_controller
    from tankctl.tools.sweep.main import executor_for

    ctrl = compiled_controller(spec)  # built once here, so that the workers only load it
    import os

    workers = workers or os.cpu_count() or 1
    with executor_for(None, workers) as pool:
        result = search.run(spec, duration_s, method, budget_s, seed, pool, workers, max_evals, progress)
    verdict = judge(spec, result.worst, tol_J, ctrl, result.outcomes)
    worst = pg.Program.from_json(result.worst.program)
    (out / "worst.json").write_text(json.dumps({"spec": spec.name, **worst.to_json()}, indent=1))
    (out / "audit.md").write_text(report(spec, result, verdict, tol_J))
    figure(spec, trace_of(spec, worst, ctrl), out / "worst.png")
    print(f"tankctl audit {spec.name}: {'PASS' if verdict.passed else 'FAIL'}: {verdict.line}")
    print(f"  {len(result.outcomes)} runs in {result.wall_s:.0f} s; wrote {out / 'audit.md'}, {out / 'worst.json'} "
          f"(replay: tankctl audit SPEC --replay {out / 'worst.json'}), {out / 'worst.png'}")
    sys.stdout.flush()
    return 0 if verdict.passed else 3


def _replay(spec: Spec, path: Path, out: Path, tol_J: float) -> int:
    try:
        raw = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise TankctlError(f"--replay: {path} is not a worst.json written by tankctl audit ({exc})") from None
    if not isinstance(raw, dict):
        raise TankctlError(f"--replay: {path} is not a worst.json written by tankctl audit (not a JSON object)")
    written_for = raw.pop("spec", None)
    try:
        p = pg.Program.from_json(raw)
        pg.check(p)
    except (TypeError, ValueError) as exc:
        raise TankctlError(f"--replay: {path} is not a worst.json written by tankctl audit ({exc})") from None
    if written_for is not None and written_for != spec.name:
        print(f"tankctl audit: note: {path} was written for spec {written_for!r}; replaying it on {spec.name!r}")
    if len(p.q0) != spec.n or p.frame not in pg.space(spec, p.duration_s).frames:
        raise TankctlError(f"--replay: {path} was written for another robot (frame {p.frame!r}, {len(p.q0)} joints); "
                           f"this spec has {spec.n} joints")
    tr = trace_of(spec, p)
    o = search.outcome(tr, p, tr.wall_s)
    figure(spec, tr, out / "worst.png")
    verdict = judge(spec, o, tol_J)
    print(f"tankctl audit {spec.name} --replay: {'PASS' if verdict.passed else 'FAIL'}: rise {o.rise_J:.3g} J; "
          f"{verdict.line}; wrote {out / 'worst.png'}")
    return 0 if verdict.passed else 3
