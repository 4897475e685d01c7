"""A payload picked up at runtime (tools/docs/control-step.md, "A payload").

On the paper's Panda (payload at panda_hand_tcp) and a UR5 (tools/examples/ur5_payload.yaml,
at tool0), proposed law with settled samples, the arm at rest on its set-points at q0: the plant
picks up MASSES_KG at PICK_S (tankctl.tools.sim.loop.run's payload_events; a centre of mass
COM_Z_M out along the frame's z, a small solid's inertia), and the controller is

- told: its payload parameters change at the same sample;
- untold: they stay 0 (the weight is an unmodelled force);
- late: told LATE_S after the pick-up.

Reported per run: the position tasks' steady error at the end (|x - x_d| of each position
task, the largest), the largest error during the run, the tank at the end, the least
hierarchy valve sigma and tank valve alpha (the hierarchy is kept while both are 1).

`python -m tankctl.tools.studies.payload [OUT_DIR]`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, parse_spec
from tankctl.tools.sim.loop import run
from tankctl.tools.sim.plant.payload import payload_vector

from .frame import Study, progress_bar, pyplot, save

ARMS = {"panda_paper": ("panda_paper", "panda_hand_tcp"),
        "ur5": (str(Path(__file__).resolve().parents[1] / "examples" / "ur5_payload.yaml"), "tool0")}
MASSES_KG = (0.5, 1.0, 2.0)
COM_Z_M = 0.04
PICK_S, LATE_S, DURATION_S = 0.5, 0.5, 4.0
MODES = ("told", "untold", "late")


def payload_spec(arm: str):
    """The arm's spec carrying no payload at start (settled samples), at rest at q0."""
    path, frame = ARMS[arm]
    base = load_spec(path)
    raw = {**base.raw, "robot": {**base.raw["robot"], "payload": {"frame": frame, "mass": 0.0}},
           "tank": {**base.raw["tank"], "settle": True}, "scenario": {"duration": DURATION_S}}
    return parse_spec(raw, source=f"{base.name} with a payload")


def solid(mass: float) -> np.ndarray:
    """A 1 kg/dm^3 cube of `mass` with its centre of mass COM_Z_M out (parameter layout)."""
    a = (mass / 1000.0) ** (1.0 / 3.0)  # the side [m]
    i = mass * a * a / 6.0
    return payload_vector(mass, (0.0, 0.0, COM_Z_M), (i, 0.0, 0.0, i, 0.0, i))


def one(arm: str, mass: float, mode: str):
    spec = payload_spec(arm)
    ctrl = compiled_controller(spec)
    p = solid(mass)
    none = ctrl.params()
    held = ctrl.params(payload_mass=p[0], payload_com=p[1:4], payload_inertia=p[4:])
    tell_at = {"told": PICK_S, "late": PICK_S + LATE_S, "untold": np.inf}[mode] - 1e-9
    return run(spec, "generated", progress=False, controller=ctrl, params=lambda t: held if t >= tell_at else none,
               payload_events=[(PICK_S, p)])


def runs(progress=None) -> dict:
    todo = [(arm, m, mode) for arm in ARMS for m in MASSES_KG for mode in MODES]
    return {key: one(*key) for key in progress_bar(todo, "payload study", progress)}


def _position_error(r) -> np.ndarray:
    """(N,) the largest |x - x_d| over the position tasks [m]."""
    k = [i for i, t in enumerate(r.spec.tasks) if t.type == "position"]
    return np.max(np.stack([r.task_error(i) for i in k]), axis=0)


def table(results: dict) -> str:
    lines = [f"Pick-up at {PICK_S:g} s at rest (a solid cube, centre of mass {COM_Z_M * 100:g} cm out), settled, "
             f"{DURATION_S:g} s; late: told {LATE_S:g} s after.", "",
             "| arm | payload [kg] | controller | steady error [mm] | largest error [mm] | tank at the end [J] | "
             "least sigma | least alpha |", "|---|---|---|---|---|---|---|---|"]
    for (arm, m, mode), r in results.items():
        e = _position_error(r)
        lines.append(f"| {arm} | {m:g} | {mode} | {1e3 * e[-1]:.3g} | {1e3 * e.max():.3g} | "
                     f"{r.col('tank_energy')[-1]:.4f} | {r.col('hierarchy_valve').min():.3f} | "
                     f"{r.col('alpha').min():.3f} |")
    return "\n".join(lines) + "\n"


def figure(results: dict, path: Path) -> Path:
    """Per arm: the largest position error and the tank for 1 kg, told / untold / late."""
    fig, axes = pyplot().subplots(2, len(ARMS), figsize=(10, 5.8), sharex=True, constrained_layout=True)
    style = {"told": ("tab:blue", "-"), "untold": ("tab:red", "--"), "late": ("tab:orange", "-.")}
    for col, arm in enumerate(ARMS):
        for mode, (color, ls) in style.items():
            r = results[(arm, 1.0, mode)]
            axes[0, col].plot(r.t, 1e3 * _position_error(r), color=color, ls=ls, lw=1.2, label=mode)
            axes[1, col].plot(r.t, r.col("tank_energy"), color=color, ls=ls, lw=1.2, label=mode)
        axes[0, col].set_title(f"{arm}: 1 kg picked up at {PICK_S:g} s", fontsize=10)
        axes[0, col].set_ylabel("largest position error [mm]")
        axes[1, col].set_ylabel("tank energy E [J]")
        axes[1, col].set_xlabel("time [s]")
        for ax in axes[:, col]:
            ax.axvline(PICK_S, color="0.6", lw=0.8)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    return save(fig, path)


STUDY = Study("payload", runs=runs, tables=lambda res: {"payload_table.md": table(res)},
              figures=lambda res, out_dir: [figure(res, Path(out_dir) / "payload_pick_up.png")])

if __name__ == "__main__":
    raise SystemExit(STUDY.cli())
