"""What a run in a contact scene measured: the force on the probe against the command, and
after the table is removed how far and how fast the probe moved. From MuJoCo's contact
force (Run.contact, tankctl.tools.sim.scene.table.contact_log) and the probe's path
(Pinocchio's forward kinematics of the logged q)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from tankctl.spec.load import robot_for
from tankctl.tools.sim.record import Run
from tankctl.tools.sim.scene.table import removal_sample

HOLD_WINDOW_S = 0.5  # the press force is averaged over this window before the removal (or the end)


@dataclass(frozen=True)
class ContactSummary:
    method: str
    backend: str
    commanded_N: float  # the commanded downward force at the probe's frame [N] (0: none)
    press_N: float  # mean upward force of the table on the probe over the hold window [N]
    press_range_N: tuple[float, float]  # min, max over the window
    fall_m: float | None  # after the removal: the probe's largest drop below its height then [m]
    top_speed_m_s: float | None  # after the removal: the probe's top speed [m/s]
    removed_at_s: float | None
    touched: bool  # the probe touched the table before the removal (or the end)
    removed_in_run: bool  # the run lasted past removed_at
    # higher-priority task -> (|x - x_d| predicted by coupling.static_coupling, measured) at the
    # end of the hold window [m or rad]; {} without a pressing task along z
    coupling: dict[str, tuple[float, float]] = field(default_factory=dict)


def commanded_down_N(spec) -> float:
    """The commanded force's downward component on the probe's link [N]: position tasks whose
    frame is rigidly attached to the probe's (the same parent joint: a linear force is the
    same anywhere on a rigid link), A^T F_d in the world, summed; 0 if none."""
    model = robot_for(spec.robot).model
    joint = model.frames[model.getFrameId(spec.scenario.scene.frame)].parentJoint
    total = np.zeros(3)
    for t in spec.tasks:
        if t.force is not None and t.type == "position" and model.frames[model.getFrameId(t.frame)].parentJoint == joint:
            total += np.asarray(t.axes, float).T @ np.asarray(t.force, float)
    return float(-total[2]) + 0.0  # + 0.0: no "-0" in the tables


def probe_path(r: Run) -> np.ndarray:
    """(N, 3) the probe's centre (the scene's frame) in the world [m]."""
    robot = robot_for(r.spec.robot)
    data, fid = robot.model.createData(), robot.frame_id(r.spec.scenario.scene.frame)
    out = np.empty((len(r.q), 3))
    for k, q in enumerate(r.q):
        pin.framesForwardKinematics(robot.model, data, q)
        out[k] = data.oMf[fid].translation
    return out


def pressing_task(spec) -> int | None:
    """The force task that presses on the table: a one-axis position task along world z on the
    probe's link with a commanded force (None if there is none)."""
    model = robot_for(spec.robot).model
    joint = model.frames[model.getFrameId(spec.scenario.scene.frame)].parentJoint
    for k, t in enumerate(spec.tasks):
        if (t.force is not None and t.type == "position" and t.dim == 1 and
                abs(abs(float(np.asarray(t.axes, float)[0, 2])) - 1.0) < 1e-12 and
                model.frames[model.getFrameId(t.frame)].parentJoint == joint):
            return k
    return None


def _coupling(r: Run, k: int) -> dict[str, tuple[float, float]]:
    """Predicted and measured deflection of the tasks above the pressing one at sample k."""
    from tankctl.tools.sim.scene.coupling import static_coupling

    c = pressing_task(r.spec)
    if c is None or c == 0 or not r.contact[k, 2] > 0.0:
        return {}
    axis = np.asarray(r.spec.tasks[c].axes, float)
    F_c = -axis @ np.array([0.0, 0.0, r.contact[k, 2]])  # at rest the task's force balances the reaction
    pred = static_coupling(r.spec, r.q[k], c, F_c)
    return {t.name: (float(np.linalg.norm(pred[t.name])), float(np.linalg.norm(np.atleast_1d(r.col(f"err_{t.name}")[k]))))
            for t in r.spec.tasks[:c]}


def summarize_contact(r: Run) -> ContactSummary:
    sc, dt = r.spec.scenario.scene, r.spec.sample_time_s
    k_off = removal_sample(r.spec)
    end = len(r.t) if k_off is None else min(len(r.t), k_off)
    k0 = max(0, end - int(round(HOLD_WINDOW_S / dt)))
    fz = r.contact[k0:end, 2] if end > k0 else np.array([math.nan])
    touched = bool(np.any(r.contact[:end, 2] > 0.0))
    fall = top = None
    if sc.removed_at_s is not None and end < len(r.t) and touched:
        p = probe_path(r)
        fall = float(p[end, 2] - p[end:, 2].min())
        top = float((np.linalg.norm(np.diff(p[end:], axis=0), axis=1) / dt).max(initial=0.0))
    coupling = _coupling(r, end - 1) if touched and r.method != "classical" and end > k0 else {}
    return ContactSummary(r.method, r.backend, commanded_down_N(r.spec), float(fz.mean()),
                          (float(fz.min()), float(fz.max())), fall, top, sc.removed_at_s, touched,
                          sc.removed_at_s is not None and end < len(r.t), coupling)


def contact_markdown(spec, summaries: list[ContactSummary]) -> str:
    sc = spec.scenario.scene
    lines = ["", f"## {spec.name}: contact ({sc.type} {sc.gap_m * 100:g} cm below the probe at q0, MuJoCo solref "
             f"timeconst {sc.timeconst_s:g} s, friction {sc.friction:g})", "",
             f"Press = the table's upward force on the probe (MuJoCo's contact solver), mean over the last "
             f"{HOLD_WINDOW_S:g} s " + ("before the removal" if sc.removed_at_s is not None else "of the run") +
             "; commanded = the downward component of the force tasks on the probe's link." +
             (f" After the table is removed at {sc.removed_at_s:g} s: the probe's largest drop below its height "
              "then and its top speed." if sc.removed_at_s is not None else ""), "",
             "| method | backend | commanded [N] | press [N] (min..max) | error [N] |" +
             (" fall after removal [cm] | top speed after removal [m/s] |" if sc.removed_at_s is not None else ""),
             "|---|---|---|---|---|" + ("---|---|" if sc.removed_at_s is not None else "")]
    notes = []
    for s in summaries:
        if not s.touched:
            notes.append(f"- {s.method} ({s.backend}): the probe never touched the table" +
                         (f" before its removal at {s.removed_at_s:g} s" if s.removed_at_s is not None else "") +
                         (" (the commanded force points up, away from it: a press needs a force task whose force "
                          "points down, e.g. force: [-10] on a z axis)" if s.commanded_N < 0.0 else
                          " (too far below, or the frame does not move down to it)") + ": no press, no fall")
        elif s.removed_at_s is not None and not s.removed_in_run:
            notes.append(f"- {s.method} ({s.backend}): the run ended before the table's removal at "
                         f"{s.removed_at_s:g} s (a --duration shorter than scenario.duration)")
        if s.commanded_N == 0.0:
            notes.append(f"- {s.method} ({s.backend}): no force task acts on the probe's link "
                         f"({sc.frame}): commanded 0, the error is the whole press")
        row = (f"| {s.method} | {s.backend} | {s.commanded_N:.3g} | {s.press_N:.3f} "
               f"({s.press_range_N[0]:.3f}..{s.press_range_N[1]:.3f}) | {s.press_N - s.commanded_N:+.3f} |")
        if sc.removed_at_s is not None:
            row += (" — | — |" if s.fall_m is None else f" {s.fall_m * 100:.2f} | {s.top_speed_m_s:.3f} |")
        lines.append(row)
    coupled = [s for s in summaries if s.coupling]
    if coupled:
        lines += ["", "Static coupling: the table's reaction is not projected into the hierarchy's null spaces, so "
                  "at rest the press moves the higher-priority tasks by a fixed amount whatever the pressing task's "
                  "gains (tools/docs/control-step.md, \"Commanded forces\"). Predicted from the model at the end of "
                  "the hold, against the run:", "",
                  "| method | backend | task | predicted norm of x - x_d | measured |", "|---|---|---|---|---|"]
        for s in coupled:
            for name, (pred, meas) in s.coupling.items():
                task = next(t for t in spec.tasks if t.name == name)
                unit, scale = (("mm", 1e3) if task.type == "position" else ("°", 180.0 / math.pi))
                lines.append(f"| {s.method} | {s.backend} | {name} | {pred * scale:.3g} {unit} | "
                             f"{meas * scale:.3g} {unit} |")
    return "\n".join(lines + ([""] + notes if notes else [])) + "\n"
