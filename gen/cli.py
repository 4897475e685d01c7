"""`tankctl`: generate, compile, simulate and benchmark passive hierarchical controllers."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__
from .errors import CompileError, RunFailedError, TankctlError
from .outputs import output_dir, output_file

EPILOG = """examples:
  tankctl demo                              the paper's Panda study, both backends
  tankctl generate                          C for the built-in default spec (panda_paper)
  tankctl generate my_robot.yaml -o out/    C for your spec
  tankctl simulate double_pendulum_paper --method all --backend both
  tankctl simulate --interaction            wall, spring and push: the energy audit
  tankctl simulate --method proposed --video  an MP4 of the run with the tank overlay
  tankctl view --method proposed            push the arm with the mouse, watch the tank
  tankctl sweep --plants 50 --perturb 10    50 perturbed plants x 3 laws, in parallel
  tankctl franka fr3_paper --sim            the FR3 through libfranka's protocol (franky-sim)
  tankctl bench --json bench.json           step and build times, C vs Python vs C++ peer
  tankctl robot kinova                      joints, limits and frames of a robot, by spec name
  tankctl example-spec > my_robot.yaml      a commented spec to start from

exit status:
  0  success
  1  internal error (a bug in tankctl: the message asks for a report)
  2  bad input: a spec, a path or a flag (one line on stderr naming it and what is valid),
     or a file operation that failed
  3  the controller failed a check: an unstable sampled loop or a torque bound below
     gravity, controller steps that returned an error status, a run whose limits created
     energy the tank could not pay, a failed energy audit, or a closed loop that diverged
  130  interrupted (Ctrl-C)
"""

# Exit codes (documented in the epilog above and in the README).
EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_CHECK_FAILED = 0, 1, 2, 3


def _method_override(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method", choices=("classical", "previous", "proposed"), help="override the spec's method")


def _spec_arg(p: argparse.ArgumentParser) -> None:
    from .spec.load import shipped_specs

    names = ", ".join(sorted(shipped_specs()))
    p.add_argument(
        "spec", nargs="?", default=None,
        help=f"a shipped spec name ({names}) or a YAML file; default: panda_paper",
    )


def cmd_build_bridge(args) -> int:
    from .bridge.build import build_bridge

    path = build_bridge(force=args.force)
    print(f"bridge: {path}")
    return 0


def cmd_generate(args) -> int:
    from .pipeline import generate_all
    from .spec.load import load_spec, parse_spec, with_method
    from .spec.model import METHODS
    from .spec.schema import NAME_MAX_LEN

    spec = load_spec(args.spec)
    if args.method == "all":  # one controller per law, NAME_METHOD, compiled side by side
        root = Path(args.output) if args.output else Path("generated")
        specs = []
        for m in METHODS:
            name = f"{spec.name}_{m}"
            if len(name) > NAME_MAX_LEN:
                raise TankctlError(f"--method all: the controllers are named NAME_METHOD; {spec.name!r} is too long "
                                   f"for that (at most {NAME_MAX_LEN - len('_classical')} characters)")
            specs.append(parse_spec({**spec.raw, "method": m, "name": name}, source=f"{spec.name} ({m})"))
    else:
        specs = [with_method(spec, args.method) if args.method else spec]
        root = None
    jobs = []
    for s in specs:
        out = (root / s.name) if root is not None else (Path(args.output) if args.output else Path("generated") / s.name)
        names = [f"{s.name}.c", f"{s.name}.h", f"{s.name}.pc", "CMakeLists.txt", f"lib{s.name}.so"]
        output_dir(out, "-o/--output" if args.output else "the default output folder", names)
        jobs.append((s, out))
    results = generate_all(jobs, compile=not args.no_compile)
    for res in results:
        s = res.spec
        for f in res.files + ((res.library,) if res.library else ()):
            print(f"wrote {f}")
        print(f"method: {s.method}, n = {s.n}, tasks: {', '.join(t.name for t in s.tasks)}")
        print(f"instructions: {res.instructions}")
        compiled = f", compile {res.compile_s:.2f} s" if res.library else " (not compiled: --no-compile)"
        print(f"build time: symbolic {res.symbolic_s:.2f} s, C emission {res.codegen_s:.2f} s{compiled}")
        if res.library:
            from tankctl.runtime.controller import CompiledController
            from tankctl.tools.check.stability import damping_note, quick_warning

            ctrl = CompiledController.from_spec(res.library, s)
            for line in (quick_warning(s, ctrl), damping_note(s, ctrl)):
                if line:
                    print(f"tankctl: {line}", file=sys.stderr)
    return 0


def cmd_check(args) -> int:
    import json

    from tankctl.tools.check.stability import check

    from .spec.load import load_spec, with_method

    spec = load_spec(args.spec)
    if args.method:
        spec = with_method(spec, args.method)
    if args.sample_time is not None:
        if not args.sample_time > 0:
            raise TankctlError(f"--sample-time: {args.sample_time!r} is not valid; expected a sample time > 0 [s]")
        from .spec.load import parse_spec

        spec = parse_spec({**spec.raw, "sample_time": args.sample_time}, source=spec.name)
    json_path = output_file(args.json, "--json") if args.json else None
    if args.payload_mass is not None:
        from tankctl.tools.check.payload import payload_specs

        specs = payload_specs(spec, args.payload_mass)
    else:
        specs = [(None, spec)]
    reports = []
    for mass, s in specs:
        if mass is not None:
            print(f"== payload {mass:g} kg in {s.payload.frame}")
        report = check(s, backend=args.backend, along_scenario=not args.q0_only)
        print(report.summary())
        print(f"check time: {report.wall_s:.1f} s")
        reports.append((mass, report))
    if len(reports) > 1:
        bad = [f"{m:g} kg" for m, r in reports if not r.passed]
        print(f"payload range {', '.join(f'{m:g}' for m, _ in reports)} kg: "
              + ("stable at every mass" if not bad else f"NOT stable at {', '.join(bad)}"))
    if json_path:
        body = reports[0][1].to_json() if args.payload_mass is None else \
            [{"payload_mass_kg": m, **r.to_json()} for m, r in reports]
        json_path.write_text(json.dumps(body, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0 if all(r.passed for _, r in reports) else 3


def _push_options(args):
    """The pulse scene's push from --push-force/--push-direction/--push-duration (None: defaults)."""
    given = {k: v for k, v in (("--push-force", args.push_force), ("--push-direction", args.push_direction),
                               ("--push-duration", args.push_duration)) if v is not None}
    if not given:
        return None
    if not args.interaction:
        raise TankctlError(f"{next(iter(given))} applies only with --interaction")
    from tankctl.tools.sim.interaction import PULSE_S, PushOptions

    direction = (0.0, 0.0, -1.0)
    if args.push_direction is not None:
        try:
            direction = tuple(float(v) for v in args.push_direction.split(","))
        except ValueError:
            direction = args.push_direction
    return PushOptions(args.push_force, direction,
                       PULSE_S if args.push_duration is None else args.push_duration)


def cmd_simulate(args) -> int:
    if args.frame and not args.interaction:
        raise TankctlError(f"--frame {args.frame!r} applies only with --interaction")
    push = _push_options(args)
    output_dir(args.out, "--out")
    if args.interaction:
        if args.method != "all" or args.duration is not None:
            raise TankctlError("--interaction runs its fixed scenes (free, wall, spring, pulse) for all three laws; "
                               "--method and --duration do not apply to it")
        if _plant_overrides(args):
            raise TankctlError("--interaction runs the scenes on the exact model; the plant flags are not valid with it")
        from tankctl.tools.studies.interaction import main_interaction

        return main_interaction(Path(args.out), spec_name=args.spec or "panda_paper", frame=args.frame, push=push)
    from tankctl.tools.studies.simulate import main_simulate

    if args.bag and args.interaction:
        raise TankctlError("--bag applies to the scenario's runs, not to --interaction")
    return main_simulate(args.spec, args.method, args.backend, args.duration, Path(args.out), _plant_overrides(args),
                         args.video, args.fps, args.video_speed, bag=args.bag)


def _plant_overrides(args) -> dict:
    """The `plant:` keys that the simulate/sweep flags set (None: keep the spec's)."""
    friction = {k: v for k, v in (("coulomb", args.coulomb), ("viscous", args.viscous)) if v is not None}
    noise = {k: v for k, v in (("q", args.noise_q), ("dq", args.noise_dq)) if v is not None}
    limit = args.torque_limit
    if limit is not None and limit != "urdf":
        try:
            limit = float(limit)
        except ValueError:
            raise TankctlError(f"--torque-limit: {limit!r} is not valid; expected 'urdf' or a limit [Nm]") from None
    # A path given on the command line is relative to the working directory (a spec's own
    # plant.mjcf is relative to the spec file).
    out = {"mjcf": str(Path(args.plant_mjcf).absolute()) if args.plant_mjcf else None, "perturbation": getattr(args, "perturb_one", None), "seed": args.plant_seed,
           "delay": args.delay, "torque_limit": limit, "torque_rate_limit": args.torque_rate_limit,
           "armature": args.armature, "friction": friction or None, "noise": noise or None,
           "joint_limits": True if args.joint_limits else None}
    if getattr(args, "allow_plant_mismatch", False):
        out["allow_mismatch"] = True
    if args.exact_plant:
        given = [flag for flag, v in (("--plant-mjcf", args.plant_mjcf), ("--perturb", getattr(args, "perturb_one", None)),
                                      ("--delay", args.delay), ("--armature", args.armature),
                                      ("--torque-limit", args.torque_limit)) if v is not None]
        if given:
            raise TankctlError(f"--exact-plant runs on the model itself; it contradicts {', '.join(given)}")
        out["exact"] = True
    return {k: v for k, v in out.items() if v is not None}


def _plant_args(p: argparse.ArgumentParser, perturb: bool = True) -> None:
    g = p.add_argument_group("plant (override the spec's plant: section; see tankctl spec-reference)")
    g.add_argument("--plant-mjcf", metavar="PATH", help="an independently written MJCF of the robot as the plant "
                   "(refused if measurably another robot)")
    g.add_argument("--allow-plant-mismatch", action="store_true",
                   help="accept a --plant-mjcf that is measurably another robot (a deliberate mismatch)")
    if perturb:
        g.add_argument("--perturb", dest="perturb_one", type=float, metavar="PERCENT",
                       help="scale each link's mass, CoM and inertia by seeded factors within +-PERCENT %%")
    g.add_argument("--plant-seed", type=int, metavar="N", help="seed of the perturbation and the noise")
    g.add_argument("--coulomb", type=float, metavar="NM", help="Coulomb friction on every joint [Nm]")
    g.add_argument("--viscous", type=float, metavar="NMS", help="viscous friction on every joint [Nms/rad]")
    g.add_argument("--armature", type=float, metavar="KGM2", help="plant-only armature on every joint [kg m^2]")
    g.add_argument("--joint-limits", action="store_true", help="the URDF's joint limits as MuJoCo limit constraints")
    g.add_argument("--torque-limit", metavar="urdf|NM", help="clip the applied torque: the URDF's effort or a value [Nm]")
    g.add_argument("--torque-rate-limit", type=float, metavar="NM_S", help="clip the torque rate [Nm/s] (libfranka: 1000)")
    g.add_argument("--noise-q", type=float, metavar="RAD", help="std of the noise on q [rad]")
    g.add_argument("--noise-dq", type=float, metavar="RAD_S", help="std of the noise on dq [rad/s]")
    g.add_argument("--delay", type=int, metavar="SAMPLES", help="samples between measurement and torque")
    g.add_argument("--exact-plant", action="store_true", help="ignore the spec's plant: section (the model itself)")


def cmd_sweep(args) -> int:
    from tankctl.tools.sweep.main import main_sweep

    return main_sweep(args.spec, args.plants, args.perturb, args.method, args.seed, Path(args.out),
                      args.workers, args.scheduler, args.duration, _plant_overrides(args), bag=args.bag)


def cmd_audit(args) -> int:
    from tankctl.tools.falsify.main import main_audit

    from .spec.load import load_spec, parse_spec

    spec = load_spec(args.spec)
    if args.method_override:
        spec = parse_spec({**spec.raw, "method": args.method_override}, source=f"{spec.name} (--law {args.method_override})")
    return main_audit(spec, args.budget, args.method, args.seed, Path(args.out or f"out/audit/{spec.name}"), args.tol,
                      args.duration, args.workers, Path(args.replay) if args.replay else None, args.max_runs)


def cmd_replay(args) -> int:
    from tankctl.tools.bag.main import main_replay

    from .spec.load import load_spec, with_method

    spec = load_spec(args.spec)
    if args.method:
        spec = with_method(spec, args.method)
    return main_replay(Path(args.bag), spec, args.topic, args.joint_map, args.backend, Path(args.out))


def cmd_franka(args) -> int:
    from tankctl.tools.franka.study import main_franka

    realtime = {"auto": None, "enforce": True, "ignore": False}[args.realtime]
    return main_franka(args.spec, args.method, args.duration, args.sim, args.host, Path(args.out), realtime,
                       args.yes, args.sim_pace, args.sim_lockstep, args.compare,
                       args.max_torque_rate, bag=args.bag)


def cmd_demo(args) -> int:
    from tankctl.tools.studies.demo import main_demo

    output_dir(args.out, "--out")
    return main_demo(Path(args.out), video=not args.no_video)


def cmd_view(args) -> int:
    from .spec.load import load_spec, with_method

    spec = load_spec(args.spec)
    if args.method:
        spec = with_method(spec, args.method)
    if args.still:
        from tankctl.tools.see.viewer import still

        path, audit = still(spec, Path(args.still), backend=args.backend)
        print(f"rendered {path}: {spec.method}, TCP pushed 20 N down for 0.3 s; W_ext = {audit.W_ext:.4g} J, "
              f"max rise of the energy margin {audit.max_rise:.3g} J")
        if spec.scenario.scene is not None:
            print(f"tankctl: note: the spec's scenario.scene ({spec.scenario.scene.type}) is neither simulated nor "
                  "drawn in the still (free space); `tankctl simulate --video` shows the run with it", file=sys.stderr)
        return 0
    # the interactive viewer needs GLFW, not the offscreen EGL default of main()
    if "mujoco" not in sys.modules:
        import os

        os.environ["MUJOCO_GL"] = "glfw"
    from tankctl.tools.see.viewer import view

    return view(spec, args.backend)


def cmd_bench(args) -> int:
    from tankctl.tools.bench.main import main_bench

    if args.scale and (args.spec or args.method):
        raise TankctlError("--scale benchmarks its own built-in specs (2-15 DoF, 2-7 tasks); "
                           "drop SPEC and --method, or drop --scale to benchmark your spec")
    if args.json:
        output_file(args.json, "--json")
    return main_bench(args.spec, args.method, Path(args.json) if args.json else None, args.calls, not args.no_peer,
                      scale=args.scale)


def cmd_robot(args) -> int:
    from .robot_info import main_robot

    return main_robot(args.robot, args.json)


def cmd_example_spec(args) -> int:
    from importlib import resources

    sys.stdout.write((resources.files("tankctl") / "data" / "example_spec.yaml").read_text())
    return 0


def cmd_spec_reference(args) -> int:
    from .spec.reference import render_markdown

    sys.stdout.write(render_markdown())
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (exit 2) that points to --help."""

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="tankctl",
        description="Generate passive, strictly prioritised multi-task compliance controllers "
        "(energy tanks) as embeddable C, and check them against an independent numeric reference.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--version", action="version", version=f"tankctl {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=_Parser)

    p = sub.add_parser("build-bridge", help="compile the Pinocchio/CasADi bridge now (once per environment)",
                       description="Compile the C++ bridge that exports Pinocchio's algorithms as CasADi "
                       "functions. It is cached under the user cache directory; other commands build it on first use.")
    p.add_argument("--force", action="store_true", help="rebuild even if a cached build exists")
    p.set_defaults(func=cmd_build_bridge)

    p = sub.add_parser("generate", help="write and compile the C controller for a spec",
                       description="Build the control law symbolically, write NAME.c, NAME.h, NAME.pc and "
                       "CMakeLists.txt into the output folder, and compile libNAME.so there.")
    _spec_arg(p)
    p.add_argument("-o", "--output", metavar="DIR",
                   help="output folder (default: generated/NAME; with --method all: DIR/NAME_METHOD per law)")
    p.add_argument("--method", choices=("classical", "previous", "proposed", "all"),
                   help="override the spec's method; all: the three laws as NAME_classical, NAME_previous and "
                   "NAME_proposed (one program can link all three), compiled side by side")
    p.add_argument("--no-compile", action="store_true", help="write the C files only")
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("check", help="discrete-time stability of the sampled loop (exit 3 if unstable or a torque bound is below gravity)",
                       description="Linearise the sampled closed loop (the control step, a zero-order hold, the "
                       "model's own dynamics in MuJoCo) at holds at q0 and along the scenario, per tank mode. Prints "
                       "the spectral radius, the dominant mode (task, joints), the largest stable sample time and "
                       "per task the D and K scales that stay stable, and any joint whose limits.torque is below its gravity "
                       "torque there. Exit 0 stable, 3 unstable or below gravity, 2 bad input.")
    _spec_arg(p)
    _method_override(p)
    p.add_argument("--sample-time", type=float, default=None, metavar="SECONDS", help="override the spec's sample time")
    p.add_argument("--backend", choices=("generated", "numeric"), default="generated",
                   help="controller in the loop, gain scales included (default: generated)")
    p.add_argument("--q0-only", action="store_true", help="linearise at q0 only, not along the scenario")
    p.add_argument("--payload-mass", default=None, metavar="KG[,KG...]",
                   help="check with these payload masses in the plant and the controller (a spec with "
                   "robot.payload; its com, and its inertia scaled with the mass): one report per mass")
    p.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("simulate", help="closed-loop MuJoCo runs of a spec's scenario",
                       description="Run the spec's scenario in MuJoCo (RK4 at the spec's sample_time, one controller "
                       "call per step, zero-order hold) and write logs, figures and a results table. Exit 3 if "
                       "a controller step returned an error status, a run diverged, a tank law's torque or rate "
                       "bounds created energy the tank could not pay (results.md, unaccounted), or, with "
                       "--interaction, an energy audit failed.")
    _spec_arg(p)
    p.add_argument("--method", default="all", help="classical | previous | proposed | all (default: all)")
    p.add_argument("--backend", default="generated", help="generated | numeric | both (default: generated)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS", help="override the scenario duration")
    p.add_argument("--out", default="out", metavar="DIR", help="output folder (default: out)")
    p.add_argument("--video", action="store_true",
                   help="also write SPEC_video.mp4: the methods side by side with E_t, alpha and the task errors")
    p.add_argument("--bag", action="store_true",
                   help="also write each run as a rosbag2 folder (MCAP): /joint_states, /tankctl/diag, "
                   "/tankctl/contact, stamped in simulation time (tools/docs/bags.md)")
    p.add_argument("--fps", type=float, default=25.0, help="video frames per second (default 25)")
    p.add_argument("--video-speed", type=float, default=1.0, metavar="X",
                   help="simulated seconds per video second (default 1: real time; 0.25: 4x slower)")
    p.add_argument("--interaction", action="store_true",
                   help="instead: the end effector meets a wall, a spring-damper and a push; energy audit per law")
    p.add_argument("--frame", metavar="FRAME", default=None,
                   help="with --interaction: the frame the environment acts on (default: the frame of the "
                   "highest-priority position task)")
    p.add_argument("--push-force", type=float, metavar="N", default=None,
                   help="with --interaction: the pulse scene's force [N] (default 20 N, less on a light arm)")
    p.add_argument("--push-direction", metavar="X,Y,Z", default=None,
                   help="with --interaction: the pulse's direction in the world frame (default 0,0,-1: down; a "
                   "leading minus needs the = form, --push-direction=-1,0,0)")
    p.add_argument("--push-duration", type=float, metavar="S", default=None,
                   help="with --interaction: how long each push lasts [s] (default 0.3)")
    _plant_args(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("sweep", help="Monte-Carlo: the scenario on N seeded perturbed plants, per method",
                       description="Run the spec's scenario on N plants whose link inertias are perturbed by seeded "
                       "factors within +-P % (plus the spec's plant section), in a process pool or on a Dask cluster; "
                       "tabulate per method (fraction stable, final errors, rise of S net of the accounted flows, "
                       "minimum tank energy, clipping) and write sweep.md, sweep.json and sweep.png.")
    _spec_arg(p)
    p.add_argument("--plants", type=int, default=50, metavar="N", help="number of perturbed plants (default 50)")
    p.add_argument("--perturb", type=float, default=10.0, metavar="PERCENT", help="inertia perturbation (default 10)")
    p.add_argument("--method", default="all", help="classical | previous | proposed | all (default: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the plants (default 0)")
    p.add_argument("--workers", type=int, default=None, help="processes of the local pool (default: CPU count)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on a Dask cluster, e.g. tcp://host:8786")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS", help="override the scenario duration")
    p.add_argument("--out", default="out/sweep", metavar="DIR", help="output folder (default: out/sweep)")
    p.add_argument("--bag", action="store_true", help="also write every run as a rosbag2 folder in OUT/bags "
                   "(written by the worker that ran it: on a Dask cluster, that worker's filesystem)")
    _plant_args(p, perturb=False)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("replay", help="run a recorded rosbag2's joint states open loop through a spec's controller",
                       description="Read sensor_msgs/JointState messages from a rosbag2 folder (sqlite3 or MCAP), map "
                       "their joints onto the spec's robot by name, and run the controller on the recorded (q, dq) at "
                       "the recorded stamps: writes replay.csv (torque, recorded effort, status, diag), replay.md (the "
                       "largest difference per joint, statuses other than OK, the tank) and replay.png. The states "
                       "are the recording's: replay cannot know how the robot would have moved under this torque.")
    p.add_argument("bag", metavar="BAG", help="a rosbag2 folder (with metadata.yaml)")
    _spec_arg(p)
    _method_override(p)
    p.add_argument("--topic", default="/joint_states", help="the JointState topic (default /joint_states)")
    p.add_argument("--joint-map", metavar="BAG=SPEC,...", default=None,
                   help="bag joint names to the spec's, e.g. joint1=fr3_joint1,... (default: the same names)")
    p.add_argument("--backend", default="generated", choices=("generated", "numeric"),
                   help="the compiled controller (default) or the numeric reference")
    p.add_argument("--out", default="out/replay", metavar="DIR", help="output folder (default: out/replay)")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("audit", help="search for the disturbance that makes the controller create energy (exit 3 if found)",
                       description="A falsifier: CMA-ES (or random search) over disturbance programs -- wrench pulses "
                       "and oscillations at the task frames and the flange up to several times what the torque bounds "
                       "resist, start poses near joint limits, tank levels from E_min to E0, beta, the sample time, "
                       "set-point motions -- each run in MuJoCo and audited from outside (S rebuilt from the plant, "
                       "W_ext by quadrature), maximising the largest window rise of S - W_ext. Prints the verdict, "
                       "writes audit.md, worst.json (replayable) and worst.png; exit 3 above the tolerance.")
    _spec_arg(p)
    p.add_argument("--budget", type=float, default=300.0, metavar="SECONDS", help="wall-clock time of the search (default 300)")
    p.add_argument("--method", default="cma", help="search method: cma | random (default cma)")
    p.add_argument("--law", dest="method_override", choices=("classical", "previous", "proposed"),
                   help="audit this law instead of the spec's method")
    p.add_argument("--seed", type=int, default=0, help="seed of the search (default 0)")
    p.add_argument("--tol", type=float, default=1e-6, metavar="J", help="largest allowed rise of S - W_ext (default 1e-6 J)")
    p.add_argument("--duration", type=float, default=2.0, metavar="SECONDS", help="length of each run (default 2 s)")
    p.add_argument("--workers", type=int, default=None, help="processes of the pool (default: CPU count)")
    p.add_argument("--max-runs", type=int, default=None, metavar="N", help="stop after N runs (default: the budget decides)")
    p.add_argument("--replay", metavar="WORST_JSON", help="run one program written by an earlier audit instead of searching")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: out/audit/SPEC_NAME)")
    p.set_defaults(func=cmd_audit)

    p = sub.add_parser("franka", help="run a spec's scenario through libfranka (pylibfranka), simulated or real",
                       description="Connect with pylibfranka, move to the spec's q0, run the scenario with the "
                       "generated controller in libfranka's torque loop (sending tau - g: the robot adds gravity "
                       "compensation) and write the logs, table and figures of `simulate` plus the protocol "
                       "side: latency, skipped states, commanded vs measured torque. --sim starts a franky-sim "
                       "server on a free loopback address (pip install 'tankctl[franka]') and stops it after "
                       "each law; without --sim, --host is a real arm (see the README's safety steps).")
    _spec_arg(p)
    p.add_argument("--sim", action="store_true", help="start a franky-sim server (MuJoCo FR3) for each law")
    p.add_argument("--host", metavar="ADDRESS",
                   help="the robot's address (with --sim: a loopback address for the server; default: a free one)")
    p.add_argument("--method", default="all", help="classical | previous | proposed | all (default: all)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="robot time to run (default: the scenario's duration)")
    p.add_argument("--out", default="out/franka", metavar="DIR", help="output folder (default: out/franka)")
    p.add_argument("--realtime", choices=("auto", "enforce", "ignore"), default="auto",
                   help="libfranka's realtime check: enforce (a real-time kernel required) or ignore; "
                   "auto: enforce on a real arm, ignore with --sim")
    p.add_argument("--sim-pace", type=float, default=1.0, metavar="P",
                   help="--sim: wall seconds per simulated second (default 1, real time; > 1 on a loaded machine)")
    p.add_argument("--sim-lockstep", action="store_true",
                   help="--sim: the simulator waits for each command (repeatable; a real arm never waits)")
    p.add_argument("--bag", action="store_true", help="also write each protocol run as a rosbag2 folder (MCAP; "
                   "tools/docs/bags.md)")
    p.add_argument("--max-torque-rate", type=float, default=None, metavar="NM_S",
                   help="limit the command's change per cycle [Nm/s] as libfranka's limitRate (default: off "
                   "with --sim, 1000 on a real arm)")
    p.add_argument("--compare", action="store_true",
                   help="also run each law in `simulate` on the simulator's MJCF (no protocol) and tabulate the difference")
    p.add_argument("--yes", action="store_true", help="real arm: do not ask for confirmation before moving")
    p.set_defaults(func=cmd_franka)

    p = sub.add_parser("demo", help="the main job: the paper's Panda study (IV-B) with both backends",
                       description="Generate the Panda controller, run IV-B for all three methods with the "
                       "generated and the numeric backends, write figures and the table, print the agreement.")
    p.add_argument("--out", default="out/demo", metavar="DIR", help="output folder (default: out/demo)")
    p.add_argument("--no-video", action="store_true", help="skip the video (rendering takes ~1 min on a CPU)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("view", help="live MuJoCo viewer with the controller in the loop: push the arm, watch the tank",
                       description="Open MuJoCo's interactive viewer on the spec's robot with the generated "
                       "controller at the spec's sample time in real time. Double-click a link and Ctrl + right-drag "
                       "to push it; the top-left panel shows E_t, alpha, S and the task errors. Keys: N next set-point, "
                       "L next law, Home reset. Needs a display; --still renders the scene offscreen instead.")
    _spec_arg(p)
    _method_override(p)
    p.add_argument("--backend", default="generated", choices=("generated", "numeric"),
                   help="controller in the loop (default: generated)")
    p.add_argument("--still", metavar="PNG", help="instead: push the TCP headless for 0.3 s and render the scene")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("bench", help="benchmark: step time (C, Python, numeric, C++ peer) and build time",
                       description="Measure NAME_step in a C loop (median, p99), through the Python runtime, the "
                       "numeric reference, a hand-written Pinocchio/Eigen C++ peer, and the spec -> library build. "
                       "Prints a table; --json writes the figures.")
    _spec_arg(p)
    _method_override(p)
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    p.add_argument("--calls", type=int, default=100_000, help="timed calls per measurement (default 100000)")
    p.add_argument("--no-peer", action="store_true", help="skip the C++ peer (it needs a one-time C++ build)")
    p.add_argument("--scale", action="store_true",
                   help="instead: step and build times over built-in specs of 2-15 DoF with 2-7 tasks "
                   "(SPEC and --method do not apply)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("robot", help="list the loadable robots, or one robot's joints, frames and mass",
                       description="Without NAME: every robot name a spec's robot.name accepts, its DoF and "
                       "file. With NAME (or a .urdf/.xml/.mjcf path): the DoF, each joint (type, position, "
                       "velocity and effort limits, armature), each frame (type, parent) and the mass, "
                       "named as a spec uses them.")
    p.add_argument("robot", nargs="?", default=None, metavar="NAME|PATH", help="a robot name or file; omit to list all")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=cmd_robot)

    p = sub.add_parser("example-spec", help="print a commented example spec to start from",
                       description="Print a spec with every field commented (the paper's Panda experiment) to start from.")
    p.set_defaults(func=cmd_example_spec)

    p = sub.add_parser("spec-reference", help="print the spec reference (markdown, from the schema)",
                       description="Print every spec field with its type, units and default, generated from the JSON Schema.")
    p.set_defaults(func=cmd_spec_reference)
    return ap


def main(argv: list[str] | None = None) -> int:
    # Offscreen rendering (demo pictures) needs the GL backend chosen before MuJoCo loads;
    # EGL works on CPU-only machines with Mesa.
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    args = parser().parse_args(argv)
    return run_command(args.func, args)


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def run_command(func, args) -> int:
    """Run a subcommand with the exit codes of EPILOG: every command gets this handling.

    Bad input (TankctlError) and failing file operations (OSError) print one line and
    exit 2; anything else is a bug: one line asking for a report, exit 1 (the traceback
    with TANKCTL_DEBUG=1).
    """
    import os

    try:
        return func(args)
    except CompileError as exc:  # the compiler's own lines are the useful part
        print(f"tankctl: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RunFailedError as exc:  # valid input, a run that failed (diverged): a failed check
        print(f"tankctl: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_CHECK_FAILED
    except TankctlError as exc:
        print(f"tankctl: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"tankctl: error: {where}{_one_line(exc.strerror or exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("tankctl: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the last line of defence: no traceback for users
        if os.environ.get("TANKCTL_DEBUG"):
            raise
        print(f"tankctl: internal error: {type(exc).__name__}: {_one_line(exc)[:300]} -- this is a bug in "
              f"tankctl {__version__}; please report it to the maintainers "
              "with the command line and the spec (TANKCTL_DEBUG=1 shows the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
