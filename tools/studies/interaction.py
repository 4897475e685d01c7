"""`tankctl simulate --interaction`: every scene of tankctl.tools.sim.interaction x the three
methods, the audit table (`interaction.md`) and one margin figure per scene."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from tankctl.errors import TankctlError
from tankctl.spec.load import load_spec
from tankctl.spec.model import METHODS, Spec
from tankctl.tools.studies.simulate import QUIET, specs_for
from tankctl.tools.sim.interaction import (FREE_RISE_FACTOR, PASSIVE_TOL_J, Audit, InteractionRun, audit,
                                          audit_tolerance, interaction_frame, margin, scenes, simulate)


def _fmt_errors(spec: Spec, errors) -> str:
    return ", ".join(f"{np.degrees(e):.3g} deg" if t.type in ("orientation", "joint") else f"{1e3 * e:.3g} mm"
                     for t, e in zip(spec.tasks, errors))


def table(spec: Spec, audits: list[Audit]) -> str:
    cols = ("scene", "method", "S(T)-S(0) [J]", "set-point jump [J]", "W_ext [J]", "W_cmd [J]", "S(T)-S(0)-W_ext-W_cmd [J]",
            "max_t margin [J] (t [s])", "max rise of margin [J]", "min E_t-E_min [J]", "min sigma",
            f"final errors ({', '.join(t.name for t in spec.tasks)})")
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for a in audits:
        tank = "-" if a.min_tank is None else f"{a.min_tank:.3g}"
        lines.append(f"| {a.scene} | {a.method} | {a.dS:.4g} | {a.jump:.4g} | {a.W_ext:.4g} | {a.W_cmd:.4g} | {a.margin_T:.4g} "
                     f"| {a.max_margin:.3g} ({a.t_max_margin:.3f}) | {a.max_rise:.3g} | {tank} | {a.min_sigma:.3g} "
                     f"| {_fmt_errors(spec, a.errors)} |")
    return "\n".join(lines) + "\n"


def figure(runs: dict[str, InteractionRun], path: Path) -> Path:
    from tankctl.tools.see.plots import COLORS, LABELS, STYLES, plt  # matplotlib with the Agg backend

    first = next(iter(runs.values()))
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for m, ir in runs.items():
        ax.plot(ir.run.t, margin(ir), STYLES.get(m, "-"), color=COLORS.get(m), label=LABELS.get(m, m), lw=1.2)
    for t_s in first.run.setpoint_times:
        ax.axvline(t_s, color="k", ls=":", lw=0.8)
    for a, b in first.scene.marks:
        ax.axvspan(a, b, color="tab:orange", alpha=0.15, lw=0)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set(xlabel="t [s]", ylabel="S(t) - S(0) - W_ext(t) [J]")
    ax.set_title(f"{first.run.spec.name}, {first.scene.title}\nenergy margin (passive: <= 0)", fontsize=10)
    ax.grid(alpha=0.3), ax.legend(), fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def scene_note(spec: Spec) -> str:
    """interaction.md's paragraph when the spec has its own scene (a table), which these runs leave out."""
    if spec.scenario.scene is None:
        return ""
    return (f"\nThe spec's scenario.scene ({spec.scenario.scene.type}) is not part of these runs: --interaction runs "
            "its own scenes on the exact model; `tankctl simulate` without --interaction runs the spec's table.\n")


def main_interaction(out_dir: Path, spec_name: str = "panda_paper", stream=None, frame: str | None = None,
                     push=None) -> int:
    """Free space and every scene x the three methods (generated backend): `interaction.md`
    (printed too) and `interaction_<scene>.png` in out_dir. Exit code 3 if a passive law's
    margin rises by more than audit_tolerance (PASSIVE_TOL_J plus twice the law's own rise in
    free space) or its tank goes below E_min."""
    stream = sys.stdout if stream is None else stream  # bound at call time: sys streams may be replaced
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    base = load_spec(spec_name)
    if push is not None and push.duration_s >= base.scenario.duration_s:
        raise TankctlError(f"--push-duration {push.duration_s!r} is not valid; expected a duration shorter than "
                           f"the scenario ({base.scenario.duration_s:g} s)")
    audits, files, bad, untouched, free_rise = [], [], [], [], {}
    for scene in scenes(base, free=True, frame=frame, push=push).values():  # "free" first: the yardstick
        runs = {}
        for method, spec in specs_for(base, METHODS, sys.stderr if scene.name == "free" else QUIET).items():
            runs[method] = simulate(spec, scene)
            audits.append(a := audit(runs[method]))
            if scene.name == "free":
                free_rise[method] = a.max_rise
            tol = audit_tolerance(method, free_rise[method]) if method in PASSIVE_TOL_J else None
            if tol is not None and (a.max_rise > tol or a.min_tank < 0.0):
                why = (f"the margin S - S(0) - W_ext - W_cmd rose by {a.max_rise:.3g} J > {tol:.3g} J allowed"
                       if a.max_rise > tol else f"the tank went below 0 ({a.min_tank:.3g} J)")
                bad.append(f"{scene.name} {method}: the energy audit failed: {why}")
        if scene.elements and all(not np.any(ir.wrench) for ir in runs.values()):
            untouched.append(scene.name)  # its rows are the free rows: say so rather than let them pass for contact
        files.append(figure(runs, out_dir / f"interaction_{scene.name}.png"))
    notes = scene_note(base) + "".join(f"\nScene {name}: the environment never acted on {frame or interaction_frame(base)} (no force "
                    "over the whole run, every law): its rows are free-space rows.\n" for name in untouched)
    text = (f"# Energy audit in contact: {base.name}, generated backend, dt = {base.sample_time_s} s\n\n"
            "margin(t) = S(t) - S(0) - W_ext(t) - W_cmd(t), set-point steps' jumps of S removed and W_cmd the "
            "moving set-points' work (the springs' share as S's jumps, the dampers' share diag command_damper_power "
            "held over each sample; none in the energy-budget mode, where the tank pays it); passive: margin never rises "
            "by more than " + ", ".join(f"{audit_tolerance(m, free_rise[m]):.3g} J ({m})" for m in PASSIVE_TOL_J
                                        if m in free_rise)
            + f" (discretisation: {', '.join(f'{v:g}' for v in PASSIVE_TOL_J.values())} J plus {FREE_RISE_FACTOR:g}x "
            "the law's rise in free space)\n\n" + table(base, audits) + notes)
    (out_dir / "interaction.md").write_text(text)
    stream.write(text)
    stream.write(f"wrote to {out_dir}: interaction.md, {', '.join(p.name for p in files)}\n")
    for name in untouched:
        stream.write(f"tankctl: note: scene {name} never touched the arm (no force over the run)\n")
    if scene_note(base):
        stream.write("tankctl: note: the spec's table (scenario.scene) is not one of --interaction's scenes; "
                     "plain `tankctl simulate` runs it\n")
    for b in bad:
        stream.write(f"tankctl: {b}\n")
    stream.flush()
    return 3 if bad else 0
