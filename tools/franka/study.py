"""`tankctl franka`: a spec's scenario per law through libfranka, on franky-sim or a real arm.

With `sim`, every law gets a fresh franky-sim server (same initial state, one client at a
time), stopped when its run ends. Writes what `simulate` writes (logs, the table, the
storage and error figures) plus the protocol trace, its table and figures.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from tankctl.errors import TankctlError
from tankctl.spec.load import load_spec, robot_for
from tankctl.tools.sim.record import Run
from tankctl.tools.studies.simulate import check_duration, methods_of, report, specs_for

from .loop import FR3_TAU_RATE_MAX_NM_S, ProtocolTrace, run_torque_loop
from .report import protocol_figures, protocol_markdown, summarize_protocol, write_trace
from .server import sim_server


def run_protocol_study(spec_name_or_path, methods, duration: float | None = None, sim: bool = True,
                       host: str | None = None, realtime: bool = False, log_dir: Path | None = None,
                       progress: bool = True, pace: float = 1.0, lockstep: bool = False,
                       max_torque_rate: float | None = None) -> dict[str, tuple[Run, ProtocolTrace]]:
    """{method: (Run, ProtocolTrace)} for spec's scenario through the torque loop."""
    base = load_spec(spec_name_or_path)
    if not sim and not host:
        raise TankctlError("a real robot needs its address: --host ROBOT_IP (or --sim for the simulator)")
    scene = base.scenario.scene
    if scene is not None and not sim:
        sys.stderr.write(f"tankctl: note: scenario.scene ({scene.type}) is for simulators; the robot's surfaces "
                         "are real: this run has none\n")
        base = dataclasses.replace(base, scenario=dataclasses.replace(base.scenario, scene=None))
    out = {}
    for m, spec in specs_for(base, methods).items():
        if sim:
            log = Path(log_dir or ".") / f"franky_sim_{spec.name}_{m}.log"
            extra, contact_log = tuple(carried_load_args(spec)), None
            if scene is not None:
                contact_log = log.with_name(f"franky_sim_{spec.name}_{m}_contact.csv")
                extra = (*extra, *franky_table(spec).args(), "--contact-log", str(contact_log.resolve()))
            with sim_server(host, log, pace, lockstep, extra) as server:
                r, trace = run_torque_loop(spec, server.host, duration, realtime, progress=progress,
                                           max_torque_rate=max_torque_rate)
            if contact_log is not None:
                from .table import read_log

                r = dataclasses.replace(r, contact=read_log(contact_log, len(r.t)))
            out[m] = (r, trace)
        else:
            out[m] = run_torque_loop(spec, host, duration, realtime, progress=progress,
                                     max_torque_rate=max_torque_rate)
    return out


def carried_load_args(spec) -> list[str]:
    """The server's arm carries the spec's payload (robot.payload) at the flange; the client
    sets the same load with set_load (tankctl.tools.franka.loop)."""
    from .load import flange_load, server_args

    load = flange_load(spec)
    return server_args(load) if load.mass_kg > 0.0 else []


def franky_table(spec):
    """The spec's table as a box in franky-sim's world (the robot's base frame), placed as
    `tankctl simulate` places it (tankctl.tools.sim.scene.table); the FR3's own hand touches it."""
    from tankctl.tools.sim.scene.table import table_box

    from .table import TableBox

    sc = spec.scenario.scene
    return TableBox(*table_box(spec), sc.timeconst_s, sc.dampratio, sc.friction, sc.removed_at_s)


def _compare(runs, spec_name_or_path, duration, out_dir: Path) -> Path:
    """Each law in `tankctl simulate` on franky-sim's MJCF; the table appended to results.md."""
    from .plant import compare, comparison_markdown, simulate_on_franky_plant, write_franky_plant

    from .load import flange_load

    spec = next(iter(runs.values()))[0].spec
    mjcf = write_franky_plant(out_dir / "franky_fr3_plant.xml", flange_load(spec),  # with the arm's payload,
                              list(robot_for(spec.robot).joint_names))  # and the spec's joint names
    rows = {m: compare(r, simulate_on_franky_plant(r.spec, mjcf, duration, progress=True))
            for m, (r, _) in runs.items()}
    command = f"tankctl simulate {spec_name_or_path or 'panda_paper'} --plant-mjcf {mjcf}"
    table = comparison_markdown(spec, rows, command)
    with (out_dir / "results.md").open("a") as fh:
        fh.write("\n" + table)
    sys.stdout.write("\n" + table)
    return mjcf


def _confirm_real_robot(host: str, spec_name: str) -> None:
    sys.stderr.write(
        f"tankctl: about to run {spec_name} in torque control on the robot at {host}.\n"
        "  Reduced gains first, the external stop button in reach, the workspace clear.\n"
        "  Type 'yes' to start: ")
    sys.stderr.flush()
    if sys.stdin.readline().strip() != "yes":
        raise TankctlError("not confirmed; nothing was sent to the robot")


def main_franka(spec_name_or_path, method: str, duration: float | None, sim: bool, host: str | None,
                out_dir: Path, realtime: bool | None = None, yes: bool = False, pace: float = 1.0,
                lockstep: bool = False, compare: bool = False, max_torque_rate: float | None = None,
                bag: bool = False) -> int:
    """Run, log, plot and tabulate; exit code 1 if any controller step failed. `compare`: also
    `simulate` each law on franky-sim's MJCF without the protocol and tabulate the difference.
    `max_torque_rate` [Nm/s]: default off with `sim`, libfranka's 1000 on a real arm."""
    methods = methods_of(method)
    check_duration(load_spec(spec_name_or_path), duration)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not sim:
        if not host:
            raise TankctlError("a real robot needs its address: --host ROBOT_IP (or --sim for the simulator)")
        if not yes:
            _confirm_real_robot(host, str(spec_name_or_path or "panda_paper"))
    realtime = (not sim) if realtime is None else realtime
    if max_torque_rate is None and not sim:
        max_torque_rate = FR3_TAU_RATE_MAX_NM_S
    runs = run_protocol_study(spec_name_or_path, methods, duration, sim, host, realtime, out_dir, pace=pace,
                              lockstep=lockstep, max_torque_rate=max_torque_rate)
    report({(m, "libfranka"): r for m, (r, _) in runs.items()}, out_dir)
    if bag:  # the protocol runs as rosbag2 folders, stamped in the run's own time (tools/bag)
        from tankctl.tools.bag.main import write_bags

        write_bags([r for r, _ in runs.values()], out_dir)
    spec = next(iter(runs.values()))[0].spec
    hosts = ", ".join(sorted({tr.host for _, tr in runs.values()}))
    where = (f"franky-sim on {hosts}, " + ("lockstep" if lockstep else f"free-running at pace {pace:g}")) \
        if sim else hosts
    table = protocol_markdown(spec, [summarize_protocol(r, tr) for r, tr in runs.values()], where)
    with (out_dir / "results.md").open("a") as fh:
        fh.write("\n" + table)
    sys.stdout.write("\n" + table)
    files = [write_trace(r, tr, out_dir) for r, tr in runs.values()] + protocol_figures(runs, out_dir)
    if compare and spec.scenario.scene is not None:
        sys.stderr.write("tankctl: note: --compare skipped: the plant comparison runs in free space, this spec "
                         "has a scene\n")
    elif compare:
        files.append(_compare(runs, spec_name_or_path, duration, out_dir))
    sys.stdout.write(f"wrote to {out_dir}: {', '.join(p.name for p in files)}\n")
    failed = {m: int(r.failed.sum()) for m, (r, _) in runs.items() if not r.ok}
    for m, n in failed.items():
        sys.stderr.write(f"tankctl: {m}: {n} controller steps failed (fallback: the arm floats under the "
                         "robot's gravity compensation)\n")
    return 1 if failed else 0
