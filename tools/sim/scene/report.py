"""What a run in a contact scene measured: the force on the probe against the command, and
after the table is removed how far and how fast the probe moved. From MuJoCo's contact
force (Run.contact, tankctl.tools.sim.scene.table.contact_log) and the probe's path
(Pinocchio's forward kinematics of the logged q)."""

from __future__ import annotations

import math
from dataclasses import dataclass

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
    return ContactSummary(r.method, r.backend, commanded_down_N(r.spec), float(fz.mean()),
                          (float(fz.min()), float(fz.max())), fall, top, sc.removed_at_s, touched,
                          sc.removed_at_s is not None and end < len(r.t))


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
                         " (too far below, or the frame does not move down to it): no press, no fall")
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
    return "\n".join(lines + ([""] + notes if notes else [])) + "\n"
