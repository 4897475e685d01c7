"""`tankctl replay BAG SPEC`: a recorded log's joint states run open loop through the spec's
controller, answering "what would this controller have commanded here?".

At every recorded sample k the step gets the recorded (q_k, dq_k), the scenario's set-point at
the recorded time (the spec's steps and trajectories, from its q0 as in `simulate`), its own
state from the sample before (the tank, the shaped set-points, x̂, the last command) and dt =
t_{k+1} - t_k (the last sample repeats the interval before it). What replay cannot know: how
the robot would have moved under the torque it computes — the states are the recording's, so a
torque that differs from the recorded effort changes nothing after it, and the tank books the
recorded motion, not the one this torque would have made.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec, diag_layout
from tankctl.tools.sim.controller import control_step, make_controller
from tankctl.tools.sim.scenario import schedule, setpoint_tables

from .read import Recording


@dataclass(frozen=True)
class Replay:
    spec: Spec
    rec: Recording
    tau: np.ndarray  # (N, n) the controller's torque [Nm or N]
    diag: np.ndarray  # (N, ndiag)
    status: np.ndarray  # (N,)
    failed: np.ndarray  # (N,) bool
    wall_s: float

    def col(self, name: str) -> np.ndarray:
        s = next(s for s in diag_layout(self.spec) if s.name == name)
        return self.diag[:, s.offset] if s.size == 1 else self.diag[:, s.offset:s.offset + s.size]


def replay(spec: Spec, rec: Recording, backend: str = "generated") -> Replay:
    ctrl = make_controller(spec, backend)
    t = rec.t
    xd, xd_dot = setpoint_tables(schedule(spec), spec, t, ctrl.nxd)
    dts = rec.dt if len(t) > 1 else np.array([spec.sample_time_s])
    N, n = len(t), spec.n
    tau, diag = np.empty((N, n)), np.full((N, ctrl.ndiag), np.nan)
    status, failed = np.zeros(N, dtype=int), np.zeros(N, dtype=bool)
    state = ctrl.init(rec.q[0])
    wall0 = time.perf_counter()
    for k in range(N):
        tau[k], state, diag[k], status[k], failed[k] = control_step(
            ctrl, rec.q[k], rec.dq[k], xd[k], float(dts[k]), state, None, None if xd_dot is None else xd_dot[k])
    return Replay(spec, rec, tau, diag, status, failed, time.perf_counter() - wall0)


def write_replay(rp: Replay, out_dir: Path) -> tuple[str, list[Path]]:
    """replay.csv (t, the torque, the recorded effort, status, diag), replay.md and the figure."""
    from tankctl.tools.see.replay_figure import replay_figure

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = list(robot_for(rp.spec.robot).joint_names)
    cols = ["t"] + [f"tau_{j}" for j in names]
    blocks = [rp.rec.t[:, None], rp.tau]
    if rp.rec.effort is not None:
        cols += [f"effort_{j}" for j in names]
        blocks.append(rp.rec.effort)
    cols.append("status")
    blocks.append(rp.status[:, None])
    for s in diag_layout(rp.spec):
        cols += [s.name] if s.size == 1 else [f"{s.name}[{i}]" for i in range(s.size)]
    blocks.append(rp.diag)
    csv = out_dir / "replay.csv"
    np.savetxt(csv, np.hstack(blocks), delimiter=",", header=",".join(cols), comments="")
    text = replay_markdown(rp)
    (out_dir / "replay.md").write_text(text)
    fig = replay_figure(rp, names, out_dir / "replay.png")
    return text, [csv, out_dir / "replay.md", fig]


def replay_markdown(rp: Replay) -> str:
    names = list(robot_for(rp.spec.robot).joint_names)
    N = len(rp.rec.t)
    lines = [f"## replay: {rp.spec.name} ({rp.spec.method}) on {rp.rec.topic}, {N} samples, "
             f"{rp.rec.t[-1]:.3f} s", "",
             f"The controller ran open loop on the recorded states: {N / max(rp.wall_s, 1e-9):,.0f} samples/s. "
             "It cannot know how the robot would have moved under its torque (the states are the recording's).", ""]
    if rp.rec.skipped:
        lines += [f"{rp.rec.skipped} messages on {rp.rec.topic} without all the spec's joints (another publisher's) "
                  "were left out.", ""]
    if rp.rec.unused:
        lines += [f"Bag joints no spec joint took (ignored): {', '.join(rp.rec.unused)}.", ""]
    if rp.rec.effort is not None:
        diff = np.abs(rp.tau - rp.rec.effort)
        k, j = np.unravel_index(int(np.nanargmax(diff)), diff.shape)
        lines += ["| joint | largest abs(tau - recorded effort) [Nm] | at t [s] |", "|---|---|---|"]
        for jj, name in enumerate(names):
            kk = int(np.nanargmax(diff[:, jj]))
            lines.append(f"| {name} | {diff[kk, jj]:.3g} | {rp.rec.t[kk]:.4f} |")
        lines += ["", f"Largest difference: {diff[k, j]:.3g} Nm on {names[j]} at t = {rp.rec.t[k]:.4f} s.", ""]
    else:
        lines += ["The bag has no effort: no recorded torque to compare with.", ""]
    from tankctl.codegen.emit import STATUS

    codes, counts = np.unique(rp.status[rp.status != 0], return_counts=True)
    if len(codes):
        lines += ["Statuses other than OK: " + "; ".join(
            f"{c} ({STATUS[c][0] if 0 <= c < len(STATUS) else 'unknown'}: {STATUS[c][1] if 0 <= c < len(STATUS) else ''})"
            f" in {m} samples, first at t = {rp.rec.t[np.argmax(rp.status == c)]:.4f} s" for c, m in zip(codes, counts)),
            ""]
    else:
        lines += ["Every step returned OK.", ""]
    if rp.spec.tank is not None:
        E = rp.col("tank_energy")
        lines += [f"Tank: E_t from {E[0]:.4g} J to {E[-1]:.4g} J (lowest {np.nanmin(E):.4g} J, E_min = "
                  f"{rp.spec.tank.E_min:g} J).", ""]
    return "\n".join(lines)
