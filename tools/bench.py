"""`tankctl bench`: what one control step and one spec -> library build cost, measured.

A benchmark, not a test: it prints a table and writes JSON; nothing here fails on a slow
machine. Every figure comes from one run on one machine:
  (a) NAME_step in a C loop (tools/c/bench_step.c), median and p99 per call, on its fast
      path (the spec's gains, no shaping) and built without it (the general path);
  (b) the same call through the Python runtime (ctypes);
  (c) the numeric reference (numpy + Pinocchio), per step;
  (d) the hand-written C++ peer on Pinocchio + Eigen (tools/peer), same -O2;
  (e) spec -> shared library: symbolic build, C emission, compilation;
  (f) instruction count and C size; (g) peak memory of the build.
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import numpy as np

from tankctl.errors import TankctlError
from tankctl.runtime.compile import CFLAGS, c_compiler
from tankctl.spec.model import Spec, settles

N_SAMPLES = 256


def sample_inputs(spec: Spec, ctrl, n: int = N_SAMPLES, seed: int = 0) -> list[tuple]:
    """(q, dq, xd, dt, state) near q0 with moderate errors, tanks in every regime, dt = 1 ms."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = spec.q0 + rng.uniform(-0.3, 0.3, spec.n)
        dq = rng.normal(0.0, 0.5, spec.n)
        xd = ctrl.task_values(spec.q0 + rng.uniform(-0.2, 0.2, spec.n))
        state = ctrl.init(spec.q0)
        if settles(spec):  # hold a previous call, so that the timed step settles it
            state = ctrl.step(q - 1e-3 * dq, dq, xd, 1e-3, state)[1]
        if spec.tank is not None and spec.method != "classical":
            state[0] = rng.uniform(spec.tank.E_min, spec.tank.E0 + spec.tank.delta_alpha)
        out.append((q, dq, xd, 1e-3, state))
    return out


def _write_samples(path: Path, samples) -> None:
    rows = [np.concatenate([q, dq, xd, [dt], st]) for q, dq, xd, dt, st in samples]
    path.write_text(f"{len(rows)}\n" + "\n".join(" ".join(repr(float(x)) for x in r) for r in rows) + "\n")


def c_loop(spec: Spec, gen, samples, calls: int, work: Path, general: bool = False) -> dict:
    """(a): compile bench_step.c with the runtime's flags against the generated C.

    The samples hold the spec's springs in use and no shaping, so the step takes its fast
    path (control-step.md, "Fast path"); general=True builds with -DNAME_NO_FAST_PATH.
    """
    for fname, text in gen.files().items():
        (work / fname).write_text(text)
    src = Path(str(resources.files("tankctl.tools") / "c" / "bench_step.c"))
    exe = work / ("bench_step_general" if general else "bench_step")
    flags = (f"-D{spec.name.upper()}_NO_FAST_PATH",) if general else ()
    cmd = [c_compiler(), *CFLAGS, *flags, f"-DCTRL_NAME={spec.name}", f"-DCTRL_PREFIX={spec.name.upper()}",
           f'-DCTRL_HEADER="{spec.name}.h"', f"-I{work}", str(src), str(work / f"{spec.name}.c"), "-o", str(exe), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        raise TankctlError(f"compiling the C benchmark failed:\n$ {' '.join(cmd)}\n{proc.stderr}")
    _write_samples(work / "samples.txt", samples)
    run = subprocess.run([str(exe), str(work / "samples.txt"), str(calls)], capture_output=True, text=True, check=True)
    vals = dict(line.split() for line in run.stdout.splitlines())
    return {"median_us": float(vals["median_us"]), "p99_us": float(vals["p99_us"]),
            "timer_overhead_us": float(vals["timer_overhead_us"])}


def _timed(fn, samples, calls: int) -> dict:
    times = np.empty(calls)
    n = len(samples)
    for k in range(-calls // 10, calls):
        args = samples[k % n]
        t0 = time.perf_counter_ns()
        fn(*args)
        t1 = time.perf_counter_ns()
        if k >= 0:
            times[k] = (t1 - t0) * 1e-3
    return {"median_us": float(np.median(times)), "p99_us": float(np.percentile(times, 99))}


def python_runtime(ctrl, samples, calls: int) -> dict:
    """(b): the ctypes call: bound buffers (the fast loop), step_raw, and the checked step()."""
    buf = ctrl.buffers()

    def bound(q, dq, xd, dt, st):
        buf.q[:], buf.dq[:], buf.xd[:], buf.state[:] = q, dq, xd, st
        buf.step(dt)

    tau, diag = np.zeros(ctrl.nq), np.zeros(ctrl.ndiag)

    def raw(q, dq, xd, dt, st):
        ctrl.step_raw(q, dq, xd, dt, st.copy(), tau, diag)

    fast = _timed(bound, samples, calls)
    return {**fast, "raw_median_us": _timed(raw, samples, max(calls // 10, 1000))["median_us"],
            "step_median_us": _timed(ctrl.step, samples, max(calls // 10, 1000))["median_us"]}


def build_timings(spec: Spec) -> dict:
    """(e), (f), (g): a fresh spec -> library build, timed and measured.

    Two child processes, so that each peak-memory figure is its own: the generator
    (parse, bridge, symbolic law, C emission) reports its ru_maxrss; the compile runs
    under a bare Python launcher (a few MB) whose RUSAGE_CHILDREN is the compiler's peak.
    """
    generator = (
        "import json, resource, sys, time\n"
        "from pathlib import Path\n"
        "from tankctl.spec.load import parse_spec\n"
        "from tankctl.pipeline import generate\n"
        "t0 = time.monotonic(); spec = parse_spec(json.loads(sys.argv[1])); t_spec = time.monotonic() - t0\n"
        "res = generate(spec, Path(sys.argv[2]), compile=False, stream=open('/dev/null', 'w'))\n"
        "print(json.dumps({'spec_s': t_spec, 'symbolic_s': res.symbolic_s, 'codegen_s': res.codegen_s,\n"
        "  'instructions': res.instructions, 'c_file': str(res.files[0]), 'c_bytes': res.files[0].stat().st_size,\n"
        "  'peak_rss_python_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))\n"
    )
    launcher = (
        "import resource, subprocess, sys, time\n"
        "t0 = time.monotonic(); rc = subprocess.run(sys.argv[1:]).returncode; t = time.monotonic() - t0\n"
        "print(rc, t, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)\n"
    )
    with tempfile.TemporaryDirectory(prefix="tankctl-bench-build-") as tmp:
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-c", generator, json.dumps(spec.raw), tmp], capture_output=True, text=True)
        if proc.returncode:
            raise TankctlError(f"the timed build failed:\n{proc.stderr[-2000:]}")
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        c_file = Path(out.pop("c_file"))
        cmd = [c_compiler(), *CFLAGS, "-shared", str(c_file), "-o", str(c_file.with_suffix(".so")), "-lm"]
        comp = subprocess.run([sys.executable, "-S", "-c", launcher, *cmd], capture_output=True, text=True)
        rc, seconds, rss = comp.stdout.split()
        if int(rc):
            raise TankctlError(f"compiling the generated C failed:\n$ {' '.join(cmd)}\n{comp.stderr[-2000:]}")
        wall = time.monotonic() - t0
    out.update(compile_s=float(seconds), peak_rss_compiler_mb=float(rss), total_s=wall)
    out["build_s"] = out["spec_s"] + out["symbolic_s"] + out["codegen_s"]
    return out


def numeric_reference(spec: Spec, samples, calls: int) -> dict:
    from tankctl.tools.reference import NumericController

    num = NumericController(spec)
    return _timed(num.step, samples, calls)


def peer(spec: Spec, samples, calls: int, gen_ctrl) -> dict:
    """(d): the hand-written C++ controller, checked equal to the generated one first."""
    from tankctl.tools.peer import run_peer_bench, run_peer_check

    checked = run_peer_check(spec, samples)
    worst = 0.0
    for (q, dq, xd, dt, st), (tau_p, st_p) in zip(samples, checked):
        tau_g, st_g, _ = gen_ctrl.step(q, dq, xd, dt, st)
        worst = max(worst, np.abs(tau_p - tau_g).max() / max(np.abs(tau_g).max(), 1e-12),
                    np.abs(st_p - st_g).max() / max(np.abs(st_g).max(), 1e-12))
    if worst > 1e-9:
        raise TankctlError(f"the C++ peer differs from the generated controller by {worst:.3g} (relative) > 1e-9")
    return {**run_peer_bench(spec, samples, calls), "max_rel_diff": worst}


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os

    cc = subprocess.run([c_compiler(), "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "compiler": cc,
            "cflags": " ".join(CFLAGS)}


def run_bench(spec: Spec, calls: int = 100_000, with_peer: bool = True, progress=print) -> dict:
    from tankctl.pipeline import compiled_controller, generate_sources

    progress(f"[1/5] build: spec -> library for {spec.name} ({spec.method}), fresh, in a child process")
    build = build_timings(spec)
    ctrl = compiled_controller(spec)
    samples = sample_inputs(spec, ctrl)
    gen, _, _ = generate_sources(spec)
    with tempfile.TemporaryDirectory(prefix="tankctl-bench-") as tmp:
        progress(f"[2/5] C loop: {calls} calls of {spec.name}_step, fast path and general")
        c = c_loop(spec, gen, samples, calls, Path(tmp))
        c_general = c_loop(spec, gen, samples, calls, Path(tmp), general=True)
    progress(f"[3/5] Python runtime: {calls} calls through ctypes")
    py = python_runtime(ctrl, samples, calls)
    progress("[4/5] numeric reference: 2000 steps")
    num = numeric_reference(spec, samples, 2000)
    peer_res = None
    if with_peer:
        progress(f"[5/5] C++ peer (Pinocchio + Eigen): check against generated, then {calls} calls")
        peer_res = peer(spec, samples, calls, ctrl)
    else:
        progress("[5/5] C++ peer: skipped (--no-peer)")
    return {
        "spec": spec.name, "method": spec.method, "n": spec.n, "tasks": len(spec.tasks),
        "c_step_median_us": c["median_us"], "c_step_p99_us": c["p99_us"],
        "c_step_general_median_us": c_general["median_us"], "c_step_general_p99_us": c_general["p99_us"],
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
        "calls": calls, "machine": machine(),
    }


def table(r: dict) -> str:
    def f(x, unit="µs"):
        return "n/a" if x is None else f"{x:.2f} {unit}"

    rows = [
        ("(a) generated C, C loop: median / p99", f"{f(r['c_step_median_us'])} / {f(r['c_step_p99_us'])} "
         f"(general path, -DNAME_NO_FAST_PATH: {f(r['c_step_general_median_us'])} / "
         f"{f(r['c_step_general_p99_us'])})"),
        ("(b) generated C via Python runtime: median", f"{f(r['python_step_median_us'])} bound buffers incl. copies in "
         f"(step_raw {f(r['python_step_raw_median_us'])}, checked step() {f(r['python_convenience_step_median_us'])})"),
        ("(c) numeric reference (numpy + Pinocchio)", f(r["numeric_step_median_us"])),
        ("(d) C++ peer (Pinocchio + Eigen, -O2): median / p99", f"{f(r['peer_cpp_step_median_us'])} / {f(r['peer_cpp_step_p99_us'])}"),
        ("(e) spec -> library: symbolic + C / compile / total", f"{r['build_s']:.2f} s / {r['compile_s']:.2f} s / {r['spec_to_library_s']:.2f} s"),
        ("(f) instructions / C size", f"{r['instructions']} / {r['c_bytes'] / 1024:.0f} KiB"),
        ("(g) peak memory: generator / compiler", f"{r['peak_rss_python_mb']:.0f} MB / {r['peak_rss_compiler_mb']:.0f} MB"),
    ]
    w = max(len(a) for a, _ in rows)
    head = f"{r['spec']} ({r['method']}, n = {r['n']}, {r['tasks']} tasks) on {r['machine']['cpu']}, {r['machine']['cores']} cores"
    return "\n".join([head] + [f"  {a:<{w}}  {b}" for a, b in rows])


def main_bench(spec_arg: str | None, method: str | None, json_path: Path | None, calls: int, with_peer: bool,
               scale: bool = False) -> int:
    from tankctl.spec.load import load_spec

    if scale:
        from .bench_scale import run_scale, scale_table

        rows = run_scale(calls, progress=lambda m: print(m, file=sys.stderr))
        print(scale_table(rows))
        if json_path:
            json_path.parent.mkdir(parents=True, exist_ok=True)
            json_path.write_text(json.dumps({"scale": rows, "machine": machine()}, indent=2) + "\n")
            print(f"wrote {json_path}")
        return 0

    spec = load_spec(spec_arg)
    if method:
        spec = spec.with_method(method)
    if calls < 1000:
        raise TankctlError(f"--calls {calls} is too few for a p99; use at least 1000 (default 100000)")
    res = run_bench(spec, calls=calls, with_peer=with_peer, progress=lambda m: print(m, file=sys.stderr))
    print(table(res))
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {json_path}")
    return 0

