"""What `tankctl bench` measures, one function per row: the C loop (bench_step.c), the Python
runtime, the numeric reference, the C++ peer, the spec -> library build; the samples
they all run on; the machine."""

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
from tankctl.spec.model import Spec, pays_setpoints, settles, state_layout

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
        if pays_setpoints(spec):  # regulation: the set-point in use has reached xd (the fast path's case)
            sp = [s for s in state_layout(spec) if s.name.startswith("setpoint_")]
            state[sp[0].offset:sp[-1].offset + sp[-1].size] = xd
        out.append((q, dq, xd, 1e-3, state))
    return out


def _write_samples(path: Path, samples) -> None:
    rows = [np.concatenate([q, dq, xd, [dt], st]) for q, dq, xd, dt, st in samples]
    path.write_text(f"{len(rows)}\n" + "\n".join(" ".join(repr(float(x)) for x in r) for r in rows) + "\n")


def c_loop(spec: Spec, gen, samples, calls: int, work: Path, general: bool = False, track: bool = False) -> dict:
    """(a): compile bench_step.c with the runtime's flags against the generated C.

    The samples hold the spec's springs in use and no shaping, so the step takes its fast
    path (control-step.md, "Fast path"); general=True builds with -DNAME_NO_FAST_PATH;
    track=True times NAME_track with moving set-points (every xd_dot entry 0.05).
    """
    for fname, text in gen.files().items():
        (work / fname).write_text(text)
    src = Path(str(resources.files("tankctl.tools.bench") / "bench_step.c"))
    exe = work / ("bench_step_general" if general else "bench_step")
    flags = (f"-D{spec.name.upper()}_NO_FAST_PATH",) if general else ()
    cmd = [c_compiler(), *CFLAGS, *flags, f"-DCTRL_NAME={spec.name}", f"-DCTRL_PREFIX={spec.name.upper()}",
           f'-DCTRL_HEADER="{spec.name}.h"', f"-I{work}", str(src), str(work / f"{spec.name}.c"), "-o", str(exe), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        raise TankctlError(f"compiling the C benchmark failed:\n$ {' '.join(cmd)}\n{proc.stderr}")
    _write_samples(work / "samples.txt", samples)
    run = subprocess.run([str(exe), str(work / "samples.txt"), str(calls), *(["track"] if track else [])],
                         capture_output=True, text=True, check=True)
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


def closed_loop(spec: Spec, ctrl, repeats: int = 3) -> dict:
    """(h): the spec's scenario closed in MuJoCo (tankctl.tools.sim.loop.run): the compiled
    loop and the Python loop, against the same number of `mj_step` calls alone (one C call,
    `nstep`, on the loop's own model: a scene's table and contacts included), best of
    `repeats` each; samples per second."""
    import mujoco

    from tankctl.spec.load import robot_for
    from tankctl.tools.sim.loop import run
    from tankctl.tools.sim.mjmodel import mujoco_model
    from tankctl.tools.sim.plant.model import plant_pinocchio_model
    from tankctl.tools.sim.scene.table import attachments

    def best(fn):
        return min(fn() for _ in range(repeats))

    native = best(lambda: run(spec, controller=ctrl, progress=False, native=True).wall_s)
    python = best(lambda: run(spec, controller=ctrl, progress=False, native=False).wall_s)
    N = int(round(spec.scenario.duration_s / spec.sample_time_s))
    m = mujoco_model(plant_pinocchio_model(spec), name=spec.name, attachments=attachments(spec))
    m.opt.timestep = spec.sample_time_s

    def mj_alone():
        d = mujoco.MjData(m)
        d.qpos[:] = spec.q0
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, nstep=N)
        return time.perf_counter() - t0

    alone = best(mj_alone)
    return {"samples": N, "native_s": native, "python_s": python, "mj_step_s": alone,
            "native_per_s": N / native, "python_per_s": N / python, "mj_step_per_s": N / alone}


def peer(spec: Spec, samples, calls: int, gen_ctrl) -> dict:
    """(d): the hand-written C++ controller, checked equal to the generated one first."""
    from .peer import run_peer_bench, run_peer_check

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
