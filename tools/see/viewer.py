"""The live viewer: push the simulated robot by hand and watch the tank drain.

`LiveLoop` is the closed loop of the viewer, with or without a window: one controller call
and one MuJoCo step (RK4, zero-order hold) per `step()`, at the spec's sample time, with the
model of tankctl.tools.sim.loop plus the robot's own meshes (visual only: same dynamics).
External pushes come as body wrenches in MuJoCo's `xfrc_applied` layout (nbody x 6: force
[N] and torque [Nm], world frame, at each body's centre of mass): the viewer's mouse
perturbation, or a test's array. They are mapped to a generalized force tau_ext (mj_applyFT)
at the start of the step and held over it, as in tankctl.tools.sim.interaction, so their work
tau_ext^T (q_{k+1} - q_k) is exact and `audit()` is that module's energy audit of the run.

Set-points: the scenario's schedule values (`Schedule.xd`); `next_setpoint()` steps to the
next one (cyclically) and records the jump of S it causes, as the interaction audit does.
`set_method()` switches the law (its controller is built on first use) and, like `reset()`,
starts a new log: the storage functions of two laws are not comparable.

`view(spec, method)` opens MuJoCo's passive viewer on the loop in real time (while a frame
draws in under 50 ms; slower, never faster, when drawing is slower): drag the arm
(double-click a link, Ctrl + right/left drag), read E_t, alpha, S and the task errors in the
top-left panel and the last 4 s of E_t - E_min and alpha in the figure bottom right;
keys: N next set-point, L next law, Home reset.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from tankctl.errors import ControllerStatusError, TankctlError
from tankctl.spec.load import robot_for, with_method
from tankctl.spec.model import METHODS, Spec, diag_layout
from tankctl.tools.sim.controller import make_controller
from tankctl.tools.sim.scenario import schedule

KEY_NEXT_SETPOINT, KEY_NEXT_LAW, KEY_RESET = 78, 76, 268  # GLFW codes of N, L, Home (free in MuJoCo's viewer)


class LiveLoop:
    """The viewer's closed loop (see the module docstring)."""

    def __init__(self, spec: Spec, backend: str = "generated", meshes: bool = True):
        import mujoco

        from tankctl.tools.sim.mjmodel import mjcf_from_model

        from .render import scene_xml
        from .visuals import robot_visuals

        self.mujoco, self.base, self.backend = mujoco, spec, backend
        robot = robot_for(spec.robot)
        self.sites = sorted({t.frame for t in spec.tasks if t.frame})
        visuals = robot_visuals(robot.model, robot.source) if meshes else None
        self.mjcf = mjcf_from_model(robot.model, self.sites, spec.name, visuals)
        # with the pictures' floor, lights and sky: visual only, the dynamics are unchanged
        self.model = mujoco.MjModel.from_xml_string(scene_xml(self.mjcf))
        self.model.opt.timestep = spec.sample_time_s
        self.data = mujoco.MjData(self.model)
        self.schedule = schedule(spec)
        self.setpoints = self.schedule.xd  # the held set-points the key cycles through
        self._controllers: dict[str, object] = {}
        self.state = None
        self.set_method(spec.method)

    # ------------------------------------------------------------------ state

    @property
    def dt(self) -> float:
        return self.spec.sample_time_s

    def set_method(self, method: str) -> None:
        """Switch to law `method` (one of METHODS); the robot keeps its state, the log restarts."""
        if method not in METHODS:
            raise TankctlError(f"unknown method {method!r}; valid methods are: {', '.join(METHODS)}")
        self.spec = self.base if self.base.method == method else with_method(self.base, method)
        if method not in self._controllers:
            self._controllers[method] = make_controller(self.spec, self.backend)
        self.ctrl = self._controllers[method]
        if self.state is None:
            self.reset()
        else:  # the new law starts from where the robot is (its tank at E0)
            self.state = self.ctrl.init(self.data.qpos.copy())
            self._new_log()

    def next_method(self) -> str:
        self.set_method(METHODS[(METHODS.index(self.spec.method) + 1) % len(METHODS)])
        return self.spec.method

    def reset(self) -> None:
        """Back to q0, dq0, the first set-point and a fresh controller state."""
        self.mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:], self.data.qvel[:] = self.spec.q0, self.spec.scenario.dq0
        self.mujoco.mj_forward(self.model, self.data)
        self.state = self.ctrl.init(self.spec.q0)
        self.setpoint = 0
        self._new_log()

    def next_setpoint(self) -> int:
        """Step to the next set-point of the scenario's schedule (cyclically)."""
        self.setpoint = (self.setpoint + 1) % len(self.setpoints)
        return self.setpoint

    def key(self, code: int) -> bool:
        """Act on a viewer key (GLFW code): N next set-point, L next law, Home reset; True if
        it was one of them."""
        actions = {KEY_NEXT_SETPOINT: self.next_setpoint, KEY_NEXT_LAW: self.next_method, KEY_RESET: self.reset}
        if code not in actions:
            return False
        actions[code]()
        return True

    def _new_log(self) -> None:
        self.t0 = float(self.data.time)
        self.log: dict[str, list] = {k: [] for k in ("t", "q", "dq", "xd", "tau", "diag", "state", "status",
                                                     "tau_ext", "wrench", "s_jump")}
        self._last_xd = None

    # ------------------------------------------------------------------ the loop

    def step(self, xfrc: np.ndarray | None = None) -> np.ndarray:
        """One control step with body wrenches `xfrc` (nbody x 6, world frame, None: no push);
        returns the controller's diag of this sample."""
        mj, m, d = self.mujoco, self.model, self.data
        xd, moving = self.setpoints[self.setpoint], {}
        if self.spec.scenario.trajectories:  # the scenario's moving set-points, played in a loop
            t = d.time % self.spec.scenario.duration_s
            xd, moving = self.schedule(t), {"xd_dot": self.schedule.velocity(t)}
        q, dq, state = d.qpos.copy(), d.qvel.copy(), self.state
        try:
            tau, self.state, diag = self.ctrl.step(q, dq, xd, self.dt, state, **moving)
            jump = 0.0
            if self._last_xd is not None and np.any(xd != self._last_xd):
                jump = float(diag[0] - self.ctrl.step(q, dq, self._last_xd, self.dt, state)[2][0])
        except ControllerStatusError as exc:
            raise TankctlError(f"{self.spec.name} {self.spec.method}: controller status {exc.status} "
                               f"at t = {d.time:.4f} s") from None
        tau_ext, wrench = np.zeros(m.nv), np.zeros(6)
        if xfrc is not None and np.any(xfrc):
            xfrc = np.asarray(xfrc, dtype=float).reshape(m.nbody, 6)
            mj.mj_kinematics(m, d)
            mj.mj_comPos(m, d)
            for b in np.flatnonzero(np.any(xfrc != 0.0, axis=1)):
                mj.mj_applyFT(m, d, xfrc[b, :3], xfrc[b, 3:], d.xipos[b], int(b), tau_ext)
            wrench = xfrc.sum(axis=0)
        d.xfrc_applied[:] = 0.0  # pushes act only through tau_ext (held over the step)
        d.qfrc_applied[:] = tau + tau_ext
        for key, value in (("t", d.time - self.t0), ("q", q), ("dq", dq), ("xd", xd.copy()), ("tau", tau),
                           ("diag", diag), ("state", state), ("status", getattr(self.ctrl, "last_status", 0)),
                           ("tau_ext", tau_ext), ("wrench", wrench), ("s_jump", jump)):
            self.log[key].append(value)
        self._last_xd = xd
        mj.mj_step(m, d)
        if not np.all(np.isfinite(d.qpos)):
            raise TankctlError(f"the live simulation of {self.spec.name} became unstable at t = {d.time:.4f} s")
        return diag

    # ------------------------------------------------------------------ readouts

    def interaction_run(self):
        """The log since the last reset / law switch as a tankctl.tools.sim.interaction.InteractionRun."""
        from tankctl.tools.sim.interaction import InteractionRun, Scene
        from tankctl.tools.sim.record import Run

        L = self.log
        if not L["t"]:
            raise TankctlError("the live loop has no samples yet: call step() first")
        arr = {k: np.array(v) for k, v in L.items()}
        N = len(arr["t"])
        run = Run(self.spec, self.backend, arr["t"], arr["q"], arr["dq"], arr["xd"], arr["tau"], arr["diag"],
                  arr["status"].astype(int), np.zeros(N, dtype=bool), arr["state"])
        # wrench: the pushes summed over the bodies; p (a TCP position) is not tracked here: zeros
        return InteractionRun(run, Scene("live", "live pushes (xfrc_applied)", ()), arr["tau_ext"], arr["wrench"],
                              np.zeros((N, 3)), arr["s_jump"], float(self.state[0]))

    def audit(self):
        """tankctl.tools.sim.interaction.audit of the log (margin, max rise, tank floor)."""
        from tankctl.tools.sim.interaction import audit

        return audit(self.interaction_run())

    def traces(self, window_s: float = 4.0, points: int = 400) -> dict[str, np.ndarray]:
        """The last `window_s` [s] of t [s], E_t - E_min [J] (0 without a tank) and alpha,
        thinned to at most `points` samples: the viewer's live figure."""
        n = len(self.log["t"])
        if n == 0:
            return {"t": np.zeros(0), "tank": np.zeros(0), "alpha": np.zeros(0)}
        first = max(0, n - int(round(window_s / self.dt)))
        idx = np.unique(np.linspace(first, n - 1, min(points, n - first)).round().astype(int))
        diag = np.array([self.log["diag"][k] for k in idx])
        slots = {s.name: s.offset for s in diag_layout(self.spec)}
        e_min = self.spec.tank.E_min if self.spec.tank is not None else 0.0
        tank = diag[:, slots["tank_energy"]] - e_min if self.spec.tank is not None else np.zeros(len(idx))
        return {"t": np.array([self.log["t"][k] for k in idx]), "tank": tank, "alpha": diag[:, slots["alpha"]]}

    def hud(self) -> tuple[str, str]:
        """(labels, values) of the live readout: law, t, E_t, alpha, S, task errors, push."""
        if not self.log["diag"]:
            return "", ""
        diag = self.log["diag"][-1]
        cols = {s.name: diag[s.offset:s.offset + s.size] for s in diag_layout(self.spec)}
        labels = ["law", "set-point", "t [s]", "E_t [J]", "alpha", "S [J]"]
        values = [self.spec.method, f"{self.setpoint + 1}/{len(self.setpoints)}", f"{self.log['t'][-1]:.2f}",
                  f"{cols['tank_energy'][0]:.4g}" if self.spec.tank is not None else "no tank",
                  f"{cols['alpha'][0]:.3f}", f"{cols['storage'][0]:.4g}"]
        for t in self.spec.tasks:
            e = float(np.linalg.norm(cols[f"err_{t.name}"]))
            deg = t.type in ("orientation", "joint")
            labels.append(f"|e| {t.name} [{'deg' if deg else 'mm'}]")
            values.append(f"{np.degrees(e) if deg else 1e3 * e:.3g}")
        labels.append("push [N]")
        values.append(f"{np.linalg.norm(self.log['wrench'][-1][:3]):.3g}")
        labels.append("keys")
        values.append("N set-point, L law, Home reset")
        return "\n".join(labels), "\n".join(values)


def display_available() -> str | None:
    """None if a window can be opened, else why not (one line)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return ("no display (neither DISPLAY nor WAYLAND_DISPLAY is set): the live viewer needs a desktop "
                "session; `tankctl view --still FILE.png` renders the viewer scene offscreen instead")
    return None


def view(spec: Spec, backend: str = "generated") -> int:
    """MuJoCo's interactive viewer with the controller in the loop, in real time (module docstring)."""
    why = display_available()
    if why is not None:
        raise TankctlError(why)
    import mujoco
    import mujoco.viewer

    loop = LiveLoop(spec, backend)
    keys = []
    # side panels off (Tab / Shift+Tab bring them back): the readout sits top left
    handle = mujoco.viewer.launch_passive(loop.model, loop.data, key_callback=keys.append, show_left_ui=False,
                                          show_right_ui=False)
    from .render import frame_camera

    with handle.lock():
        handle.cam.azimuth, handle.cam.elevation = 100.0, -12.0
        frame_camera(mujoco, loop.model, loop.data, handle.cam)
    print(f"tankctl view: {spec.name}, law {loop.spec.method}; drag with Ctrl + right mouse after a double-click "
          "on a link; N next set-point, L next law, Home reset; close the window to quit")
    figure = mujoco.MjvFigure()
    figure.title, figure.xlabel = "E_t - E_min [J] and alpha", "t [s]"
    figure.flg_extend = 1
    for line, (name, rgb) in enumerate((("E_t - E_min", (0.2, 0.8, 0.3)), ("alpha", (0.3, 0.5, 1.0)))):
        figure.linename[line], figure.linergb[line] = name, rgb
    wall0, sim0 = time.perf_counter(), loop.data.time
    with handle:
        while handle.is_running():
            with handle.lock():
                for key in keys:
                    if loop.key(key):
                        wall0, sim0 = time.perf_counter(), loop.data.time
                keys.clear()
                # catch up with the wall clock (at most 50 ms of steps per frame)
                for _ in range(int(0.05 / loop.dt)):
                    if loop.data.time - sim0 >= time.perf_counter() - wall0:
                        break
                    loop.data.xfrc_applied[:] = 0.0
                    mujoco.mjv_applyPerturbForce(loop.model, loop.data, handle.perturb)
                    loop.step(loop.data.xfrc_applied.copy())
                hud, traces = loop.hud(), loop.traces()
            # these take the viewer's lock themselves
            handle.set_texts((None, mujoco.mjtGridPos.mjGRID_TOPLEFT, *hud))
            viewport = handle.viewport
            if viewport is not None:
                _fill_figure(figure, traces)
                w, h = viewport.width // 3, viewport.height // 4
                handle.set_figures((mujoco.MjrRect(viewport.width - w, 0, w, h), figure))
            handle.sync()
            time.sleep(max(0.0, (loop.data.time - sim0) - (time.perf_counter() - wall0)))
    return 0


def _fill_figure(figure, traces: dict[str, np.ndarray]) -> None:
    for line, key in enumerate(("tank", "alpha")):
        n = len(traces["t"])
        figure.linepnt[line] = n
        figure.linedata[line, 0:2 * n:2] = traces["t"]
        figure.linedata[line, 1:2 * n:2] = traces[key]


def tcp_push(loop: LiveLoop, force_n, site: str | None = None) -> np.ndarray:
    """xfrc_applied (nbody x 6) equal to the world force `force_n` [N] at `site` (default:
    the first task frame): the force at its body's centre of mass plus the moment (p - c) x F."""
    mj, m, d = loop.mujoco, loop.model, loop.data
    site = site or loop.sites[0]
    sid = mj.mj_name2id(m, mj.mjtObj.mjOBJ_SITE, site)
    if sid < 0:
        raise TankctlError(f"the live model has no site {site!r}; valid sites are: {', '.join(loop.sites)}")
    mj.mj_kinematics(m, d)
    force = np.asarray(force_n, dtype=float)
    xfrc = np.zeros((m.nbody, 6))
    b = m.site_bodyid[sid]
    xfrc[b, :3], xfrc[b, 3:] = force, np.cross(d.site_xpos[sid] - d.xipos[b], force)
    return xfrc


def still(spec: Spec, path, push_n=(0.0, 0.0, -20.0), push_s: float = 0.3, backend: str = "generated",
          width: int = 640, height: int = 480):
    """A PNG of the viewer scene, offscreen: the arm pushed at the TCP by `push_n` [N] for
    `push_s` [s] in the headless loop, the push drawn as an arrow, the live readout beside.
    Returns (path, the loop's audit)."""
    from pathlib import Path

    from PIL import Image, ImageDraw

    from .render import Offscreen
    from .video import font

    loop = LiveLoop(spec, backend)
    steps = int(round(push_s / loop.dt))
    for _ in range(steps):
        xfrc = tcp_push(loop, push_n)
        loop.step(xfrc)
    mj, d = loop.mujoco, loop.data
    sid = mj.mj_name2id(loop.model, mj.mjtObj.mjOBJ_SITE, loop.sites[0])
    force = np.asarray(push_n, dtype=float)

    def arrow(scene):  # the push, 2 cm per N, from the TCP along the force
        if scene.ngeom >= scene.maxgeom or not np.any(force):
            return
        g = scene.geoms[scene.ngeom]
        mj.mjv_initGeom(g, mj.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.zeros(9),
                        np.array([0.9, 0.15, 0.1, 1.0], dtype=np.float32))
        tip = d.site_xpos[sid].copy()
        mj.mjv_connector(g, mj.mjtGeom.mjGEOM_ARROW, 0.012, tip, tip + 0.02 * force)
        g.category = mj.mjtCatBit.mjCAT_DECOR  # an uncategorised geom is not drawn
        scene.ngeom += 1

    view = Offscreen(loop.mjcf, width, height)
    mj.mj_forward(loop.model, d)
    img = view.image(d.qpos.copy(), decorate=arrow)
    view.close()
    labels, values = loop.hud()
    panel = Image.new("RGB", (300, height), (250, 250, 250))
    draw, f14 = ImageDraw.Draw(panel), font(14)
    draw.text((12, 12), f"tankctl view {spec.name}", fill=(0, 0, 0), font=f14)
    draw.multiline_text((12, 44), labels, fill=(60, 60, 60), font=f14, spacing=6)
    draw.multiline_text((170, 44), values.replace("N set-point, L law, Home reset", "N, L, Home"),
                        fill=(0, 0, 0), font=f14, spacing=6)
    out = Image.new("RGB", (width + panel.width, height))
    out.paste(Image.fromarray(img), (0, 0))
    out.paste(panel, (width, 0))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out.save(path)
    return path, loop.audit()
