"""`tankctl`: generate, compile, simulate and benchmark passive hierarchical controllers."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__
from .errors import CompileError, TankctlError
from .outputs import output_dir, output_file

EPILOG = """examples:
  tankctl demo                              the paper's Panda study, both backends
  tankctl generate                          C for the built-in default spec (panda_paper)
  tankctl generate my_robot.yaml -o out/    C for your spec
  tankctl simulate double_pendulum_paper --method all --backend both
  tankctl simulate --interaction            wall, spring and push: the energy audit
  tankctl bench --json bench.json           step and build times, C vs Python vs C++ peer
  tankctl example-spec > my_robot.yaml      a commented spec to start from

exit status:
  0  success
  1  internal error (a bug in tankctl: the message asks for a report)
  2  bad input: a spec, a path or a flag (one line on stderr naming it and what is valid),
     or a file operation that failed
  3  the controller failed a check: an unstable sampled loop, controller steps that
     returned an error status, or a failed energy audit
  130  interrupted (Ctrl-C)
"""

# Exit codes (documented in the epilog above and in the README).
EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_CHECK_FAILED = 0, 1, 2, 3


def _spec_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "spec", nargs="?", default=None,
        help="a shipped spec name (panda_paper, double_pendulum_paper) or a YAML file; default: panda_paper",
    )


def cmd_build_bridge(args) -> int:
    from .bridge.build import build_bridge

    path = build_bridge(force=args.force)
    print(f"bridge: {path}")
    return 0


def cmd_generate(args) -> int:
    from .pipeline import generate
    from .spec.load import load_spec

    spec = load_spec(args.spec)
    if args.method:
        spec = spec.with_method(args.method)
    out = Path(args.output) if args.output else Path("generated") / spec.name
    names = [f"{spec.name}.c", f"{spec.name}.h", f"{spec.name}.pc", "CMakeLists.txt", f"lib{spec.name}.so"]
    output_dir(out, "-o/--output" if args.output else "the default output folder", names)
    res = generate(spec, out, compile=not args.no_compile)
    for f in res.files + ((res.library,) if res.library else ()):
        print(f"wrote {f}")
    print(f"method: {spec.method}, n = {spec.n}, tasks: {', '.join(t.name for t in spec.tasks)}")
    print(f"instructions: {res.instructions}")
    compiled = f", compile {res.compile_s:.2f} s" if res.library else " (not compiled: --no-compile)"
    print(f"build time: symbolic {res.symbolic_s:.2f} s, C emission {res.codegen_s:.2f} s{compiled}")
    return 0


def cmd_simulate(args) -> int:
    if args.frame and not args.interaction:
        raise TankctlError(f"--frame {args.frame!r} applies only with --interaction")
    output_dir(args.out, "--out")
    if args.interaction:
        from tankctl.tools.interaction import main_interaction

        return main_interaction(Path(args.out), spec_name=args.spec or "panda_paper", frame=args.frame)
    from tankctl.tools.studies import main_simulate

    return main_simulate(args.spec, args.method, args.backend, args.duration, Path(args.out))


def cmd_demo(args) -> int:
    from tankctl.tools.studies import main_demo

    output_dir(args.out, "--out")
    return main_demo(Path(args.out))


def cmd_bench(args) -> int:
    from tankctl.tools.bench import main_bench

    if args.scale and (args.spec or args.method):
        raise TankctlError("--scale benchmarks its own built-in specs (2-15 DoF, 2-7 tasks); "
                           "drop SPEC and --method, or drop --scale to benchmark your spec")
    if args.json:
        output_file(args.json, "--json")
    return main_bench(args.spec, args.method, Path(args.json) if args.json else None, args.calls, not args.no_peer,
                      scale=args.scale)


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
    p.add_argument("-o", "--output", metavar="DIR", help="output folder (default: generated/NAME)")
    p.add_argument("--method", choices=("classical", "previous", "proposed"), help="override the spec's method")
    p.add_argument("--no-compile", action="store_true", help="write the C files only")
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("simulate", help="closed-loop MuJoCo runs of a spec's scenario",
                       description="Run the spec's scenario in MuJoCo (RK4 at the spec's sample_time, one controller "
                       "call per step, zero-order hold) and write logs, figures and a results table. Exit 3 if "
                       "a controller step returned an error status (or, with --interaction, an energy audit failed).")
    _spec_arg(p)
    p.add_argument("--method", default="all", help="classical | previous | proposed | all (default: all)")
    p.add_argument("--backend", default="generated", help="generated | numeric | both (default: generated)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS", help="override the scenario duration")
    p.add_argument("--out", default="out", metavar="DIR", help="output folder (default: out)")
    p.add_argument("--interaction", action="store_true",
                   help="instead: the end effector meets a wall, a spring-damper and a push; energy audit per law")
    p.add_argument("--frame", metavar="FRAME", default=None,
                   help="with --interaction: the frame the environment acts on (default: the frame of the "
                   "highest-priority position task)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("demo", help="the main job: the paper's Panda study (IV-B) with both backends",
                       description="Generate the Panda controller, run IV-B for all three methods with the "
                       "generated and the numeric backends, write figures and the table, print the agreement.")
    p.add_argument("--out", default="out/demo", metavar="DIR", help="output folder (default: out/demo)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("bench", help="benchmark: step time (C, Python, numeric, C++ peer) and build time",
                       description="Measure NAME_step in a C loop (median, p99), through the Python runtime, the "
                       "numeric reference, a hand-written Pinocchio/Eigen C++ peer, and the spec -> library build. "
                       "Prints a table; --json writes the figures.")
    _spec_arg(p)
    p.add_argument("--method", choices=("classical", "previous", "proposed"), help="override the spec's method")
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    p.add_argument("--calls", type=int, default=100_000, help="timed calls per measurement (default 100000)")
    p.add_argument("--no-peer", action="store_true", help="skip the C++ peer (it needs a one-time C++ build)")
    p.add_argument("--scale", action="store_true",
                   help="instead: step and build times over built-in specs of 2-15 DoF with 2-7 tasks "
                   "(SPEC and --method do not apply)")
    p.set_defaults(func=cmd_bench)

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
