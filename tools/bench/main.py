"""`tankctl bench`: what one control step and one spec -> library build cost, measured.

A benchmark, not a test: it prints a table and writes JSON; nothing here fails on a slow
machine. Every figure comes from one run on one machine:
  (a) NAME_step in a C loop (tools/bench/bench_step.c), median and p99 per call, on its fast
      path (the spec's gains, no shaping) and built without it (the general path);
  (b) the same call through the Python runtime (ctypes);
  (c) the numeric reference (numpy + Pinocchio), per step;
  (d) the hand-written C++ peer on Pinocchio + Eigen (tools/bench/peer), same -O2;
  (e) spec -> shared library: symbolic build, C emission, compilation;
  (f) instruction count and C size; (g) peak memory of the build;
  (h) the spec's scenario closed in MuJoCo, samples per second: the compiled loop
      (tankctl.tools.sim.native), the Python loop, and mj_step alone.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from tankctl.errors import TankctlError
from tankctl.spec.model import Spec

from .harness import build_timings, c_loop, closed_loop, machine, numeric_reference, peer, python_runtime, sample_inputs


def run_bench(spec: Spec, calls: int = 100_000, with_peer: bool = True, progress=print) -> dict:
    from tankctl.pipeline import compiled_controller, generate_sources

    progress(f"[1/6] build: spec -> library for {spec.name} ({spec.method}), fresh, in a child process")
    build = build_timings(spec)
    ctrl = compiled_controller(spec)
    samples = sample_inputs(spec, ctrl)
    gen, _, _ = generate_sources(spec)
    with tempfile.TemporaryDirectory(prefix="tankctl-bench-") as tmp:
        progress(f"[2/6] C loop: {calls} calls of {spec.name}_step, fast path and general, and of {spec.name}_track")
        c = c_loop(spec, gen, samples, calls, Path(tmp))
        c_general = c_loop(spec, gen, samples, calls, Path(tmp), general=True)
        c_track = c_loop(spec, gen, samples, calls, Path(tmp), track=True)
    progress(f"[3/6] Python runtime: {calls} calls through ctypes")
    py = python_runtime(ctrl, samples, calls)
    progress("[4/6] numeric reference: 2000 steps")
    num = numeric_reference(spec, samples, 2000)
    peer_res = None
    if with_peer:
        progress(f"[5/6] C++ peer (Pinocchio + Eigen): check against generated, then {calls} calls")
        peer_res = peer(spec, samples, calls, ctrl)
    else:
        progress("[5/6] C++ peer: skipped (--no-peer)")
    progress("[6/6] closed loop in MuJoCo: the scenario, compiled loop and Python loop, against mj_step alone")
    loop = closed_loop(spec, ctrl)
    return {
        "spec": spec.name, "method": spec.method, "n": spec.n, "tasks": len(spec.tasks),
        "c_step_median_us": c["median_us"], "c_step_p99_us": c["p99_us"],
        "c_step_general_median_us": c_general["median_us"], "c_step_general_p99_us": c_general["p99_us"],
        "c_track_median_us": c_track["median_us"], "c_track_p99_us": c_track["p99_us"],
        "timer_overhead_us": c["timer_overhead_us"],
        "python_step_median_us": py["median_us"], "python_step_p99_us": py["p99_us"],
        "python_step_raw_median_us": py["raw_median_us"],
        "python_convenience_step_median_us": py["step_median_us"],
        "numeric_step_median_us": num["median_us"],
        "peer_cpp_step_median_us": peer_res["median_us"] if peer_res else None,
        "peer_cpp_step_p99_us": peer_res["p99_us"] if peer_res else None,
        "peer_max_rel_diff": peer_res["max_rel_diff"] if peer_res else None,
        "build_s": build["build_s"], "compile_s": build["compile_s"], "spec_to_library_s": build["total_s"],
        "symbolic_s": build["symbolic_s"], "codegen_s": build["codegen_s"],
        "instructions": build["instructions"], "c_bytes": build["c_bytes"],
        "peak_rss_python_mb": build["peak_rss_python_mb"], "peak_rss_compiler_mb": build["peak_rss_compiler_mb"],
        "closed_loop_samples": loop["samples"], "closed_loop_per_s": loop["native_per_s"],
        "closed_loop_python_per_s": loop["python_per_s"], "mj_step_alone_per_s": loop["mj_step_per_s"],
        "calls": calls, "machine": machine(),
    }


def table(r: dict) -> str:
    def f(x, unit="µs"):
        return "n/a" if x is None else f"{x:.2f} {unit}"

    rows = [
        ("(a) generated C, C loop: median / p99", f"{f(r['c_step_median_us'])} / {f(r['c_step_p99_us'])} "
         f"(general path, -DNAME_NO_FAST_PATH: {f(r['c_step_general_median_us'])} / "
         f"{f(r['c_step_general_p99_us'])}); tracking, NAME_track with xd_dot != 0: "
         f"{f(r['c_track_median_us'])} / {f(r['c_track_p99_us'])}"),
        ("(b) generated C via Python runtime: median", f"{f(r['python_step_median_us'])} bound buffers incl. copies in "
         f"(step_raw {f(r['python_step_raw_median_us'])}, checked step() {f(r['python_convenience_step_median_us'])})"),
        ("(c) numeric reference (numpy + Pinocchio)", f(r["numeric_step_median_us"])),
        ("(d) C++ peer (Pinocchio + Eigen, -O2): median / p99", f"{f(r['peer_cpp_step_median_us'])} / {f(r['peer_cpp_step_p99_us'])}"),
        ("(e) spec -> library: symbolic + C / compile / total", f"{r['build_s']:.2f} s / {r['compile_s']:.2f} s / {r['spec_to_library_s']:.2f} s"),
        ("(f) instructions / C size", f"{r['instructions']} / {r['c_bytes'] / 1024:.0f} KiB"),
        ("(g) peak memory: generator / compiler", f"{r['peak_rss_python_mb']:.0f} MB / {r['peak_rss_compiler_mb']:.0f} MB"),
        ("(h) closed loop in MuJoCo, samples/s", f"{r['closed_loop_per_s']:.0f} compiled loop, "
         f"{r['closed_loop_python_per_s']:.0f} Python loop; mj_step alone {r['mj_step_alone_per_s']:.0f} "
         f"(compiled loop {r['mj_step_alone_per_s'] / r['closed_loop_per_s']:.2f}x its time, "
         f"{r['closed_loop_samples']} samples)"),
    ]
    w = max(len(a) for a, _ in rows)
    head = f"{r['spec']} ({r['method']}, n = {r['n']}, {r['tasks']} tasks) on {r['machine']['cpu']}, {r['machine']['cores']} cores"
    return "\n".join([head] + [f"  {a:<{w}}  {b}" for a, b in rows])


def main_bench(spec_arg: str | None, method: str | None, json_path: Path | None, calls: int, with_peer: bool,
               scale: bool = False) -> int:
    from tankctl.spec.load import load_spec, with_method

    if scale:
        from .scale import run_scale, scale_table

        rows = run_scale(calls, progress=lambda m: print(m, file=sys.stderr))
        print(scale_table(rows))
        if json_path:
            json_path.parent.mkdir(parents=True, exist_ok=True)
            json_path.write_text(json.dumps({"scale": rows, "machine": machine()}, indent=2) + "\n")
            print(f"wrote {json_path}")
        return 0

    spec = load_spec(spec_arg)
    if method:
        spec = with_method(spec, method)
    if calls < 1000:
        raise TankctlError(f"--calls {calls} is too few for a p99; use at least 1000 (default 100000)")
    res = run_bench(spec, calls=calls, with_peer=with_peer, progress=lambda m: print(m, file=sys.stderr))
    print(table(res))
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {json_path}")
    return 0
