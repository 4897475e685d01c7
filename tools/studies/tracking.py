"""Tracking moving set-points (tools/docs/control-step.md, "Moving set-points").

Two experiments on a spec (default: the paper's Panda), generated controllers in MuJoCo:

- circle: the first position task with >= 2 axes follows a circle of radius CIRCLE_RADIUS_M
  in its task coordinates (`scenario.trajectories`, type circle, jerk-limited ramps) at 0.1
  and 0.3 m/s, every law, with the set-point velocity given to the step (NAME_track) and
  without it (the moving xd alone, as before it existed). Reported: the largest tracking
  error |x - x_d| [mm] while the set-point moves.
- wall: the same task's set-point runs along its first axis into a wall WALL_DEPTH_M ahead of
  the frame and keeps pushing, WALL_SPEED_M_S for WALL_S seconds (it ends WALL_PAST_M inside
  the wall), with settled samples. The tank laws in the default mode, and the proposed law in the
  energy-budget mode (`tank.pays_setpoints`). Reported over time: the energy delivered to the
  wall -W_ext(t), and the storage rebuilt from the plant minus the environment's work,
  S(t) - S(0) - W_ext(t) (tankctl.tools.audit.energy: in the default mode it grows by the
  command's energy, in the budget mode it never rises).
- push: the 0.1 m/s circle with tankctl.tools.sim.interaction's pulse scene, one push while the
  set-point moves (and one before, one after), every law: the largest error and the audit's
  margin S - S(0) - W_ext without the set-point jumps (the velocity's damping work stays in it).

`python -m tankctl.tools.studies.tracking [OUT_DIR] [SPEC]` (default out/tracking, panda_paper).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from tankctl.errors import TankctlError
from tankctl.spec.load import load_spec, parse_spec, robot_for
from tankctl.spec.model import METHODS, Spec, diag_layout
from tankctl.tools.audit import energy as en
from tankctl.tools.sim import interaction as it
from tankctl.tools.sim.loop import run
from tankctl.tools.sim.metrics import tracking_errors

from .frame import Study, progress_bar, pyplot, save

CIRCLE_RADIUS_M = 0.1
CIRCLE_SPEEDS_M_S = (0.1, 0.3)
CIRCLE_START_S, CIRCLE_SETTLE_S = 0.5, 1.5  # before the circle, and after its end [s]
WALL_DEPTH_M, WALL_PAST_M, WALL_S = 0.03, 0.25, 10.0
WALL_SPEED_M_S = (WALL_DEPTH_M + WALL_PAST_M) / WALL_S


def _task(spec: Spec):
    for t in spec.tasks:
        if t.type == "position" and t.dim >= 2:
            return t
    raise TankctlError(f"{spec.name}: the tracking study needs a position task with >= 2 axes")


def circle_spec(base: Spec, speed: float, method: str) -> Spec:
    """`base` under `method` with one circle of the first position task (>= 2 axes)."""
    task = _task(base)
    raw = copy.deepcopy(base.raw)
    motion = 2 * math.pi * CIRCLE_RADIUS_M / speed
    raw["scenario"] = {"duration": round(CIRCLE_START_S + 1.2 * motion + CIRCLE_SETTLE_S, 3), "trajectories": [
        {"task": task.name, "type": "circle", "t": CIRCLE_START_S, "radius": CIRCLE_RADIUS_M, "speed": speed,
         "turns": 1, "max_acceleration": 2.0, "max_jerk": 20.0}]}
    raw["method"] = method  # the name is kept: only the scenario differs, so it is the same controller
    return parse_spec(raw, source=f"{base.name} (circle at {speed} m/s)")


def tracking_error(r) -> float:
    """max |x - x_d| [m] of the circling task against the commanded x_d, over the samples where
    its set-point moves."""
    return tracking_errors(r)[_task(r.spec).name]


def wall_spec(base: Spec, method: str, budget: bool) -> Spec:
    raw = copy.deepcopy(base.raw)
    raw["method"] = method
    if method != "classical":
        raw["tank"] = {**raw["tank"], "settle": True, "pays_setpoints": budget}
    raw["name"] = f"{base.name}_wall{'_budget' if budget else ''}"
    return parse_spec(raw, source=f"{base.name} ({method}{', budget' if budget else ''})")


def wall_scene(spec: Spec, speed: float = WALL_SPEED_M_S, duration: float = WALL_S) -> en.Scene:
    """The circling task's set-point runs at `speed` [m/s] along its first axis into a wall
    WALL_DEPTH_M ahead of its frame at q0, for the whole `duration` [s]."""
    task = _task(spec)
    robot = robot_for(spec.robot)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, spec.q0)
    p0 = data.oMf[robot.frame_id(task.frame)].translation.copy()
    a = np.asarray(task.axes[0], float)
    v = np.zeros(task.dim)
    v[0] = -speed
    return en.Scene("wall_push", duration, (en.Wall(point=tuple(p0 - WALL_DEPTH_M * a), normal=tuple(a)),),
                    xd_velocity={spec.tasks.index(task): tuple(v)}, move_until_s=duration, frame=task.frame)


def runs(spec_name: str = "panda_paper", progress=None) -> dict:
    base = load_spec(spec_name)
    todo = [("circle", s, m, ff) for s in CIRCLE_SPEEDS_M_S for m in METHODS for ff in (True, False)]
    # the wall with the tank laws (the audit rebuilds S from a tank law's state; the classical
    # law's passivity has no tank to lose)
    todo += [("wall", None, m, False) for m in ("previous", "proposed")] + [("wall", None, "proposed", True)]
    todo += [("push", CIRCLE_SPEEDS_M_S[0], m, True) for m in METHODS]
    out = {}
    for kind, speed, m, flag in progress_bar(todo, "tracking study", progress):
        if kind == "circle":
            out[(kind, speed, m, flag)] = run(circle_spec(base, speed, m), "generated", progress=False, feedforward=flag)
        elif kind == "push":
            spec = circle_spec(base, speed, m)
            out[(kind, speed, m, flag)] = it.simulate(spec, it.scenes(spec)["pulse"])
        else:
            spec = wall_spec(base, m, flag)
            out[(kind, None, m, flag)] = en.simulate(spec, wall_scene(spec))
    return out


def table(all_runs: dict) -> str:
    lines = ["| speed [m/s] | method | max error with xd_dot [mm] | without [mm] |", "|---|---|---|---|"]
    for s in CIRCLE_SPEEDS_M_S:
        for m in METHODS:
            a, b = (tracking_error(all_runs[("circle", s, m, ff)]) * 1e3 for ff in (True, False))
            lines.append(f"| {s} | {m} | {a:.2f} | {b:.2f} |")
    lines += ["", "| wall push | energy delivered to the wall [J] | max S - S(0) - W_ext [J] | command's work W_cmd "
              "[J] | largest rise of S - W_ext - W_cmd [J] | tank at the end [J] |", "|---|---|---|---|---|---|"]
    for (kind, _, m, budget), tr in all_runs.items():
        if kind != "wall":
            continue
        R, W_cmd = en.residual(tr), en.command_work(tr)  # W_cmd = 0 in the budget mode: the tank paid it
        lines.append(f"| {m}{' (budget mode)' if budget else ''} | {-en.external_work(tr)[-1]:.3g} | "
                     f"{(R + W_cmd).max():.3g} | {W_cmd[-1]:.3g} | {en.max_rise(R):.3g} | {tr.state_out[-1, 0]:.3g} |")
    lines += ["", "| push during the circle | pushes at [s] | max error [mm] | max margin [J] | largest rise of "
              "the margin [J] |", "|---|---|---|---|---|"]
    for (kind, _, m, _), ir in all_runs.items():
        if kind != "push":
            continue
        a = it.audit(ir)
        times = ", ".join(f"{t:.2f}" for t in it.pulse_times(ir.run.spec))
        err = ir.run.task_error(ir.run.spec.tasks.index(_task(ir.run.spec))).max() * 1e3
        lines.append(f"| {m} | {times} | {err:.1f} | {a.max_margin:.3g} | {a.max_rise:.3g} |")
    return "\n".join(lines) + "\n"


def figure_circle(all_runs: dict, path: Path) -> Path:
    fig, axes = pyplot().subplots(1, len(CIRCLE_SPEEDS_M_S), figsize=(9, 4))
    for ax, s in zip(np.atleast_1d(axes), CIRCLE_SPEEDS_M_S):
        r = all_runs[("circle", s, "proposed", True)]
        task = _task(r.spec)
        off = {sl.name: sl.offset for sl in diag_layout(r.spec)}
        xd = r.xd[:, :task.dim] if r.spec.tasks[0] is task else None
        for m, style in zip(METHODS, (":", "--", "-")):
            for ff in (True, False):
                run_ = all_runs[("circle", s, m, ff)]
                err = run_.diag[:, off[f"err_{task.name}"]:off[f"err_{task.name}"] + 2]
                sp = run_.diag[:, off[f"setpoint_{task.name}"]:off[f"setpoint_{task.name}"] + 2]
                x = sp + err
                if m == "proposed" or not ff:
                    ax.plot(x[:, 0], x[:, 1], style, lw=1.0 if ff else 0.8,
                            label=f"{m}, {'with' if ff else 'without'} xd_dot")
        if xd is not None:
            ax.plot(xd[:, 0], xd[:, 1], "k", lw=0.6, label="set-point")
        ax.set_aspect("equal")
        ax.set_title(f"{s} m/s")
        ax.set_xlabel(f"{task.name}[0] [m]")
        ax.set_ylabel(f"{task.name}[1] [m]")
    np.atleast_1d(axes)[0].legend(fontsize=6)
    fig.suptitle(f"{r.spec.name}: a {CIRCLE_RADIUS_M * 100:.0f} cm circle, with and without the "
                 "set-point velocity")
    fig.tight_layout()
    return save(fig, path, dpi=110)


def figure_wall(all_runs: dict, path: Path) -> Path:
    fig, (a1, a2) = pyplot().subplots(2, 1, figsize=(8, 6), sharex=True)
    for (kind, _, m, budget), tr in all_runs.items():
        if kind != "wall":
            continue
        label = f"{m}{' (budget mode)' if budget else ''}"
        style = "-" if budget else "--"
        a1.plot(tr.t, -en.external_work(tr), style, label=label)
        a2.plot(tr.t, en.residual(tr) + en.command_work(tr), style, label=label)  # the command's energy shown
    a1.set_ylabel("energy delivered to the wall [J]")
    a1.set_title(f"The set-point pushes {WALL_PAST_M * 100:.0f} cm into a wall over {WALL_S:g} s")
    a2.set_ylabel("S - S(0) - W_ext [J]")
    a2.set_xlabel("t [s]")
    a1.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, path, dpi=110)


def _runs(progress=None, spec_name: str = "panda_paper"):
    return runs(spec_name, progress)


STUDY = Study("tracking", runs=_runs,
              tables=lambda all_runs: {"tracking.md": table(all_runs)},
              figures=lambda all_runs, out_dir: [figure_circle(all_runs, Path(out_dir) / "tracking_circle.png"),
                                                 figure_wall(all_runs, Path(out_dir) / "tracking_wall.png")])

if __name__ == "__main__":
    import sys
    from functools import partial

    args = sys.argv[1:]
    if len(args) > 1:  # another spec: OUT_DIR SPEC
        from dataclasses import replace

        raise SystemExit(replace(STUDY, runs=partial(_runs, spec_name=args[1])).cli(args[:1]))
    raise SystemExit(STUDY.cli())
