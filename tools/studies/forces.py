"""Commanded forces in contact (tools/docs/control-step.md, "Commanded forces").

On a spec (default: the paper's Panda), generated controllers, the outside energy audit's
closed loop (tankctl.tools.audit.energy: RK4 on MuJoCo's model, the storage rebuilt from the
plant and the controller's state):

- the force task is the first position task with a vertical axis (|axis . z| > 0.9; the
  Panda's x2), commanding FORCE_N along -z (down); its stiffness along that axis is the
  spec's, or SOFT_K_N_M ("soft": a task that is mostly force-controlled);
- a table: a penalty half-space (k_w, d_w = 20 Ns/m) TABLE_GAP_M below the frame at q0,
  placed from the robot's own kinematics; stiff k_w = 1e4 N/m or soft 1e3 N/m;
- press: hold for PRESS_S; force on the table vs the command (the penalty force the scene
  applies, averaged over the last 0.5 s); wipe: the same while a horizontal position task's
  set-point (the first with |axis . z| < 0.1) moves WIPE_M at constant speed; lose: the table
  is removed at LOSS_S: how far the frame falls, its top speed, the tank;
- laws: classical (the same force, nothing pays it) and proposed with settled samples
  (S - S(0) - W_ext from the rebuilt storage: it must not rise);
- the same press, wipe and loss in MuJoCo's own contact solver (`tankctl simulate` with the
  spec key `scenario.scene`, tankctl.tools.sim.scene): a 1 cm probe sphere on the frame and a
  table whose stiffness is MuJoCo's solref time constant (MJ_TABLES), frictionless; the force
  is the one MuJoCo's solver applies (mj_contactForce), and with friction MJ_FRICTION once.

`python -m tankctl.tools.studies.forces [OUT_DIR] [SPEC]`.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from tankctl.errors import TankctlError
from tankctl.spec.load import load_spec, parse_spec, robot_for
from tankctl.spec.model import Spec
from tankctl.tools.audit import energy as en

from .frame import Study, progress_bar, pyplot, save

FORCE_N = 10.0
SOFT_K_N_M = 20.0
TABLE_GAP_M = 0.01
TABLES = {"stiff": 1e4, "soft": 1e3}  # k_w [N/m]
PRESS_S, LOSS_S, AFTER_S = 3.0, 2.0, 2.0
WIPE_M, WIPE_S = 0.2, 4.0
MJ_TABLES = {"stiff": 0.005, "soft": 0.05}  # MuJoCo solref time constant [s]
MJ_FRICTION = 0.3
WIPE_START_S = 1.0  # in the MuJoCo runs: the wipe starts once the probe rests on the table


def _axis_task(spec: Spec, vertical: bool) -> tuple[int, int]:
    """(task index, coordinate) of the first position task axis that is vertical (or horizontal)."""
    for i, t in enumerate(spec.tasks):
        if t.type != "position":
            continue
        for j, a in enumerate(np.asarray(t.axes, float)):
            if (abs(a[2]) > 0.9) if vertical else (abs(a[2]) < 0.1):
                return i, j
    kind = "vertical" if vertical else "horizontal"
    raise TankctlError(f"{spec.name}: the force study needs a position task with a {kind} axis")


def force_spec(base: Spec, method: str, soft: bool = False) -> Spec:
    """`base` under `method` with FORCE_N down along the force task's vertical axis (settled
    samples on the tank law); soft: that task's stiffness SOFT_K_N_M (D critical for 4 kg)."""
    i, j = _axis_task(base, vertical=True)
    raw = copy.deepcopy(base.raw)
    raw["method"] = method
    task, t = raw["tasks"][i], base.tasks[i]
    a_z = float(np.asarray(t.axes, float)[j, 2])
    force = np.zeros(t.dim)
    force[j] = -FORCE_N * np.sign(a_z)  # down
    task["force"] = force.tolist()
    if soft:
        K, D = np.array(t.K, float), np.array(t.D, float)
        K[j, j], D[j, j] = SOFT_K_N_M, 2.0 * math.sqrt(SOFT_K_N_M * 4.0)
        task["K"], task["D"] = (np.diag(K).tolist() if t.saturation is not None else K.tolist()), D.tolist()
    if method != "classical":
        raw["tank"] = {**raw["tank"], "settle": True}
    raw["name"] = f"{base.name}_force{'_soft' if soft else ''}"
    return parse_spec(raw, source=f"{base.name} ({method}, {FORCE_N:g} N down)")


def table_scene(spec: Spec, k_w: float, lose: bool, wipe: bool) -> en.Scene:
    i, _ = _axis_task(spec, vertical=True)
    frame = spec.tasks[i].frame
    robot = robot_for(spec.robot)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, spec.q0)
    p0 = data.oMf[robot.frame_id(frame)].translation.copy()
    until = LOSS_S if lose else math.inf
    table = en.Wall(point=tuple(p0 - np.array([0.0, 0.0, TABLE_GAP_M])), normal=(0.0, 0.0, 1.0), k_N_m=k_w,
                    until_s=until)
    moves, until_move = {}, 0.0
    if wipe:
        w, j = _axis_task(spec, vertical=False)
        v = np.zeros(spec.tasks[w].dim)
        v[j] = WIPE_M / WIPE_S
        moves, until_move = {w: tuple(v)}, WIPE_S
    duration = LOSS_S + AFTER_S if lose else (WIPE_S + 1.0 if wipe else PRESS_S)
    return en.Scene("table", duration, (table,), xd_velocity=moves, move_until_s=until_move, frame=frame)


def table_force(tr: en.Trace) -> np.ndarray:
    """(N,) the table's normal force on the frame [N], as the scene applied it."""
    table = tr.scene.elements[0]
    p = tr.site_p[tr.scene.frame]
    v = np.vstack([np.diff(p, axis=0) / tr.dt_s, np.zeros((1, 3))])
    return np.array([table.wrench(t, pk, None, vk, None)[0][2] for t, pk, vk in zip(tr.t, p, v)])


def drop(tr: en.Trace) -> tuple[float, float]:
    """(how far the frame fell below its height at the loss [m], its top speed after it [m/s])."""
    k = int(round(LOSS_S / tr.dt_s))
    z = tr.site_p[tr.scene.frame][:, 2]
    speed = np.linalg.norm(np.diff(tr.site_p[tr.scene.frame][k:], axis=0), axis=1) / tr.dt_s
    return float(z[k] - z[k:].min()), float(speed.max())


def runs(spec_name: str = "panda_paper", progress=None) -> dict:
    base = load_spec(spec_name)
    todo = [(m, soft, surface, kind) for m in ("classical", "proposed") for soft in (False, True)
            for surface in TABLES for kind in ("press", "wipe", "lose")
            if not (kind == "wipe" and surface == "soft")]
    out = {}
    for m, soft, surface, kind in progress_bar(todo, "force study", progress):
        spec = force_spec(base, m, soft)
        out[(m, soft, surface, kind)] = en.simulate(spec, table_scene(spec, TABLES[surface], kind == "lose",
                                                                    kind == "wipe"))
    return out


def table(all_runs: dict) -> str:
    lines = [f"Commanded force {FORCE_N:g} N down; table {TABLE_GAP_M * 100:g} cm below the frame at q0.", "",
             "| law | force axis K | table | press: force on the table [N] (error) | wipe: force min..max [N] | "
             "lose: fall [cm] / top speed [m/s] | max S - S(0) - W_ext, press and lose [J] | tank at the end [J] |",
             "|---|---|---|---|---|---|---|---|"]
    for m in ("classical", "proposed"):
        for soft in (False, True):
            for surface in TABLES:
                press = all_runs[(m, soft, surface, "press")]
                f = table_force(press)
                hold = f[int(round((PRESS_S - 0.5) / press.dt_s)):].mean()
                wipe = all_runs.get((m, soft, surface, "wipe"))
                wf = "—" if wipe is None else (lambda x: f"{x.min():.2f}..{x.max():.2f}")(
                    table_force(wipe)[int(round(1.0 / wipe.dt_s)):int(round(WIPE_S / wipe.dt_s))])
                lose = all_runs[(m, soft, surface, "lose")]
                fall, top = drop(lose)
                if m == "classical":
                    R, E = "(no tank)", "—"
                else:
                    # press and lose: the wipe's moving set-point puts the command's energy in (unpaid by default)
                    R = f"{max(en.residual(r).max() for r in (press, lose)):.2g}"
                    E = f"{lose.state_out[-1, 0]:.3g}"
                K = f"{SOFT_K_N_M:g} N/m" if soft else "spec's"
                lines.append(f"| {m} | {K} | {surface} | {hold:.2f} ({hold - FORCE_N:+.2f}) | {wf} | "
                             f"{fall * 100:.1f} / {top:.3f} | {R} | {E} |")
    return "\n".join(lines) + "\n"


def figure(all_runs: dict, path: Path) -> Path:
    fig, (a1, a2, a3) = pyplot().subplots(3, 1, figsize=(8, 8), sharex=True)
    colors = {("classical", False): "tab:red", ("classical", True): "tab:orange",
              ("proposed", False): "tab:green", ("proposed", True): "tab:blue"}
    for m, style in (("classical", "--"), ("proposed", "-")):
        for soft in (False, True):
            tr = all_runs[(m, soft, "stiff", "lose")]
            label = f"{m}, force axis K {f'{SOFT_K_N_M:g} N/m' if soft else 'of the spec'}"
            z = tr.site_p[tr.scene.frame][:, 2]
            c = colors[(m, soft)]
            a1.plot(tr.t, table_force(tr), style, color=c, label=label)
            a2.plot(tr.t, (z - z[0]) * 100, style, color=c, label=label)
            if m == "proposed":
                a3.plot(tr.t, tr.state_out[:, 0], style, color=c, label=label)
    for a in (a1, a2, a3):
        a.axvline(LOSS_S, color="k", lw=0.8, ls=":")
        a.grid(alpha=0.3)
    a1.set_ylabel("force on the table [N]")
    a1.set_title(f"Press {FORCE_N:g} N, the table removed at {LOSS_S:g} s")
    a2.set_ylabel("height change [cm]")
    a3.set_ylabel("tank E [J]")
    a3.set_xlabel("t [s]")
    a1.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, path, dpi=110)


def mujoco_spec(base: Spec, method: str, soft: bool, timeconst_s: float, kind: str, friction: float = 0.0) -> Spec:
    """force_spec with a MuJoCo table scene: press (PRESS_S), wipe (WIPE_M along the horizontal
    task axis from WIPE_START_S, a jerk-limited line at WIPE_M / WIPE_S) or lose (removed at LOSS_S)."""
    spec = force_spec(base, method, soft)
    raw = copy.deepcopy(spec.raw)
    scene = {"type": "table", "frame": spec.tasks[_axis_task(spec, vertical=True)[0]].frame,
             "gap": TABLE_GAP_M, "timeconst": timeconst_s, "friction": friction}
    scenario = {"duration": PRESS_S, "scene": scene}
    if kind == "lose":
        scenario["duration"], scene["removed_at"] = LOSS_S + AFTER_S, LOSS_S
    elif kind == "wipe":
        w, j = _axis_task(spec, vertical=False)
        offset = [0.0] * spec.tasks[w].dim
        offset[j] = WIPE_M
        scenario["duration"] = WIPE_START_S + WIPE_S + 1.5
        scenario["trajectories"] = [{"task": spec.tasks[w].name, "type": "line", "t": WIPE_START_S,
                                     "offset": offset, "max_velocity": WIPE_M / WIPE_S}]
    raw["scenario"] = scenario
    return parse_spec(raw, source=f"{spec.name} in a MuJoCo table scene ({kind})")


def mujoco_runs(spec_name: str = "panda_paper", progress=None) -> dict:
    """(law, soft K, surface, kind) -> tankctl.tools.sim.loop Run in MuJoCo's contact solver;
    surface "friction" is the stiff table with MJ_FRICTION (wipe only)."""
    from tankctl.tools.sim.loop import run

    base = load_spec(spec_name)
    todo = [(m, soft, surface, kind) for m in ("classical", "proposed") for soft in (False, True)
            for surface in MJ_TABLES for kind in ("press", "wipe", "lose")]
    todo += [(m, soft, "friction", "wipe") for m in ("classical", "proposed") for soft in (False, True)]
    out = {}
    for m, soft, surface, kind in progress_bar(todo, "force study in MuJoCo contact", progress):
        tc = MJ_TABLES.get(surface, MJ_TABLES["stiff"])
        spec = mujoco_spec(base, m, soft, tc, kind, MJ_FRICTION if surface == "friction" else 0.0)
        out[(m, soft, surface, kind)] = run(spec, progress=False)
    return out


def mujoco_table(mj: dict) -> str:
    from tankctl.tools.sim.scene.report import summarize_contact

    lines = [f"In MuJoCo's contact solver (scenario.scene: a 1 cm probe sphere, the table {TABLE_GAP_M * 100:g} cm "
             f"below it at q0; stiff/soft = solref time constant {MJ_TABLES['stiff']:g} / {MJ_TABLES['soft']:g} s; "
             "the force is MuJoCo's; wipe: mean over the motion and the range of its 0.1 s means).", "",
             "| law | force axis K | table | press [N] (error) | wipe: mean [N] (0.1 s means) | "
             f"wipe with friction {MJ_FRICTION:g}: mean [N] (0.1 s means) | lose: fall [cm] / top speed [m/s] |",
             "|---|---|---|---|---|---|---|"]

    def wipe_cell(r) -> str:
        if r is None:
            return "—"
        dt = r.spec.sample_time_s
        traj = r.spec.scenario.trajectories[0]
        k0, k1 = int(round(traj.t_s / dt)), int(round(traj.t_end_s / dt))
        f = r.contact[k0:k1, 2]
        n = int(round(0.1 / dt))
        means = f[:len(f) // n * n].reshape(-1, n).mean(axis=1)
        return f"{f.mean():.2f} ({means.min():.2f}..{means.max():.2f})"

    for m in ("classical", "proposed"):
        for soft in (False, True):
            for surface in MJ_TABLES:
                press = summarize_contact(mj[(m, soft, surface, "press")])
                lose = summarize_contact(mj[(m, soft, surface, "lose")])
                fr = wipe_cell(mj.get((m, soft, "friction", "wipe"))) if surface == "stiff" else "—"
                K = f"{SOFT_K_N_M:g} N/m" if soft else "spec's"
                lines.append(f"| {m} | {K} | {surface} | {press.press_N:.2f} ({press.press_N - press.commanded_N:+.2f}) "
                             f"| {wipe_cell(mj[(m, soft, surface, 'wipe')])} | {fr} | "
                             f"{lose.fall_m * 100:.1f} / {lose.top_speed_m_s:.3f} |")
    return "\n".join(lines) + "\n"


def _runs(progress=None, spec_name: str = "panda_paper"):
    return {"audit": runs(spec_name, progress), "mujoco": mujoco_runs(spec_name, progress)}


def _tables(r: dict) -> dict:
    return {"forces.md": table(r["audit"]) + "\n" + mujoco_table(r["mujoco"])}


STUDY = Study("forces", runs=_runs, tables=_tables,
              figures=lambda r, out_dir: [figure(r["audit"], Path(out_dir) / "forces_contact_loss.png")])

if __name__ == "__main__":
    import sys
    from dataclasses import replace
    from functools import partial

    args = sys.argv[1:]
    if len(args) > 1:  # OUT_DIR SPEC
        raise SystemExit(replace(STUDY, runs=partial(_runs, spec_name=args[1])).cli(args[:1]))
    raise SystemExit(STUDY.cli())
