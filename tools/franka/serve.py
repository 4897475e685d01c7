"""`python -m tankctl.tools.franka.serve --hostname H [--pace P] [--lockstep]`: franky-sim's
MuJoCo FR3 server (the scene `franky-sim --simulator mujoco` builds) with two timing modes.

Free-running (default): the simulator steps every P ms of wall time (P = 1: real time)
whether or not a command arrived, like a real arm; a client that misses a tick sees a
skipped state and a longer latency.

Lockstep: during a motion, after sending a state the simulator waits (up to a timeout)
for the client's command before it steps again, so a client on a loaded machine never
misses a state: simulated time waits for it. A real arm never waits; this mode is for
repeatable tests of the protocol path, not for its timing.

`--payload M CX CY CZ I1 .. I9`: a body the arm carries, fixed at the flange (mass [kg],
centre of mass in the flange frame [m], inertia about it, column-major, as libfranka's
`set_load` takes it), merged into the MuJoCo arm's fr3_link7. The server's gravity model is
what the client sets with `set_load`; this is the physical object it compensates.

`--table CX CY CZ HX HY HZ` (with `--table-solref`, `--table-friction`, `--table-removed-at`,
`--contact-log PATH`): a box in the scene that the FR3 can press on, its force logged per
tick of the torque motion, removed at a time (tankctl.tools.franka.table).
"""

from __future__ import annotations

import argparse
import select
import time

READY_MARK = "franky-sim (MuJoCo) listening on"  # printed once the server has bound its ports


def _udp_socket(robot_server):
    """The server's UDP socket to the client, or None before a client connected.
    franky-sim 1.0.4 (pinned) keeps it private."""
    return getattr(robot_server, "_FrankaServer__udp_socket", None)


def run_lockstep(server, pace: float, timeout_s: float, after_tick=None) -> None:
    """Step, send the state, and during a motion wait for the client's reply before the next step."""
    while True:
        t0 = time.monotonic()
        server.run_once(realtime=False)
        if after_tick is not None:
            after_tick()
        socks = [s for s in map(_udp_socket, server.robot_servers) if s is not None]
        if socks and any(rs.current_motion_id for rs in server.robot_servers):
            select.select(socks, [], [], timeout_s)
        else:
            time.sleep(max(0.0, 0.001 * pace - (time.monotonic() - t0)))


def run_paced(server, pace: float, after_tick) -> None:
    """Free-running at `pace`, with `after_tick()` after every tick."""
    while True:
        t0 = time.monotonic()
        server.run_once(realtime=False)
        after_tick()
        time.sleep(max(0.0, 0.001 * pace - (time.monotonic() - t0)))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hostname", required=True, help="loopback address to listen on (TCP 1337, 1338)")
    ap.add_argument("--pace", type=float, default=1.0, help="wall ms per simulated ms (default 1: real time)")
    ap.add_argument("--lockstep", action="store_true", help="during a motion, wait for each command")
    ap.add_argument("--lockstep-timeout", type=float, default=0.5, metavar="S",
                    help="longest wait for a command in lockstep [s] (default 0.5)")
    ap.add_argument("--table", type=float, nargs=6, metavar=("CX", "CY", "CZ", "HX", "HY", "HZ"),
                    help="a box to press on: centre and half sizes [m], world frame")
    ap.add_argument("--table-solref", type=float, nargs=2, default=(0.02, 1.0), metavar=("TIMECONST", "DAMPRATIO"))
    ap.add_argument("--table-friction", type=float, default=0.0)
    ap.add_argument("--table-removed-at", type=float, default=None, metavar="S",
                    help="remove the table this long after the torque motion's first tick [s]")
    ap.add_argument("--payload", type=float, nargs=13, metavar="X",
                    help="a carried body at the flange: mass, com [3], inertia [9] (see the module docstring)")
    ap.add_argument("--contact-log", default="contact.csv", help="the table's force per torque tick (CSV)")
    args = ap.parse_args(argv)
    if not args.pace > 0:
        ap.error(f"--pace must be > 0, got {args.pace}")
    if args.payload is not None and not args.payload[0] >= 0:
        ap.error(f"--payload mass must be >= 0 kg, got {args.payload[0]}")

    import franky_sim
    from franky_sim.mujoco_simulator import MujocoSimulator

    from .table import TableBox, TableTap, add_table

    box = None
    if args.table is not None:
        box = TableBox(tuple(args.table[:3]), tuple(args.table[3:]), *args.table_solref, args.table_friction,
                       args.table_removed_at)
    with MujocoSimulator(enable_visualization=False) as sim:
        robot = sim.add_robot()
        if args.payload is not None:
            from .load import merge_into_link7

            p = args.payload
            merge_into_link7(sim.worldbody, "robot0_fr3_link7", p[0], p[1:4], p[4:13])
        if box is not None:
            add_table(sim, box)
        with franky_sim.SimulationServer(sim, hostname_candidates=[args.hostname]) as server:
            tap = TableTap(sim, server, box, args.contact_log) if box is not None else None
            mode = "lockstep" if args.lockstep else f"free-running, pace {args.pace:g}"
            print(f"{READY_MARK} {robot.hostname}, {mode}" + (", with a table" if box else ""), flush=True)
            try:
                if args.lockstep:
                    run_lockstep(server, args.pace, args.lockstep_timeout, tap.after_tick if tap else None)
                elif tap is not None:
                    run_paced(server, args.pace, tap.after_tick)
                else:
                    server.run_forever(realtime=args.pace)
            except KeyboardInterrupt:
                pass
            finally:
                if tap is not None:
                    tap.close()


if __name__ == "__main__":
    main()
