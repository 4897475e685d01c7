"""Build and run the peer (tools/bench/peer/peer.cpp): the same control law written by hand in C++
on Pinocchio's numeric algorithms, as the comparison point of the performance benchmark.

The executable is cached under `cache_root()/peer/<key>`, keyed like the bridge by the pin
and casadi versions, the compiler, the source and the flags. Flags: -O2 as for the
generated C, plus -std=c++17, -DNDEBUG (a release build: without it Eigen's and
Pinocchio's debug assertions, e.g. `model.check(data)` in every algorithm, run in the
step) and Pinocchio's required defines. Units as in the C API: q [rad], tau [Nm], E [J].

The peer's step takes the runtime parameter vector in the generated C's layout
(`params_layout`): the config carries the spec's values (the peer's defaults, its step's
NULL) and the layout's size, which the peer checks against the layout it builds itself.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from tankctl.bridge.build import DEFINES, cache_key, cache_root, compile_cached, compiler_version, toolchain
from tankctl.errors import TankctlError
from tankctl.spec.load import robot_for
from tankctl.spec.model import (Spec, default_params, diag_layout, layout_size, params_layout, has_forces, pays_setpoints, settles, state_layout,
                                xd_layout)

CXXFLAGS = ("-std=c++17", "-O2", "-DNDEBUG", "-w")
# Heap allocations inside the step are counted (and must be 0): malloc & co. of this
# translation unit are wrapped, operator new is replaced in peer.cpp.
LDFLAGS = ("-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc",)

Sample = tuple  # (q, dq, xd, dt, state) or (q, dq, xd, dt, state, params)


def peer_source() -> Path:
    return Path(__file__).with_name("peer.cpp")


def build_peer(force: bool = False, stream=None) -> Path:
    """Compile the peer if the cache has no build for this environment; return its path."""
    stream = sys.stderr if stream is None else stream  # bound at call time: sys streams may be replaced
    tc = toolchain()
    key = cache_key(compiler_version(tc.cxx), peer_source().read_text(), " ".join(CXXFLAGS + DEFINES + LDFLAGS),
                    *map(str, tc.lib_dirs))  # its rpath: another environment's libraries are another build
    exe = cache_root() / "peer" / key / "tankctl_peer"
    if exe.is_file() and not force:
        return exe
    prefix_lib = tc.lib_dirs[0]  # <sp>/cmeel.prefix/lib: boost_serialization

    def cmd_for(out: Path) -> list[str]:
        cmd = [tc.cxx, *CXXFLAGS, *(f"-D{d}" for d in DEFINES)]
        cmd += [f"-I{p}" for p in tc.include_dirs[:2]]  # cmeel include, eigen3
        return cmd + [str(peer_source()), "-o", str(out), f"-L{prefix_lib}", "-lboost_serialization",
                      f"-Wl,-rpath,{prefix_lib}", *LDFLAGS]

    compile_cached(cmd_for, exe, "the C++ peer",
                   "building the C++ peer (Pinocchio, double; once per environment, ~1.5-2.5 min, ~4 GB)", stream)
    return exe


def _nums(a) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(a, dtype=float).reshape(-1))


def peer_config(spec: Spec) -> str:
    """The peer's task config for `spec` (format documented in peer.cpp's parse_config)."""
    if pays_setpoints(spec) or has_forces(spec) or spec.payload is not None:
        raise TankctlError(f"{spec.name}: the C++ peer has no energy-budget mode (tank.pays_setpoints), no "
                           "commanded forces (task force) and no payload (robot.payload); bench it with --no-peer")
    robot = robot_for(spec.robot)
    lines = ["tankctl-peer-config 1", f"method {spec.method}", f"nv {robot.nv}"]
    if spec.method != "classical":
        t = spec.tank
        lines.append(f"tank {_nums([t.E0, t.E_min, t.E_max, t.delta_alpha])}")
    lines.append(f"singular_threshold {float(spec.singular_threshold)!r}")
    lines.append("damping_limit none" if spec.damping_limit is None else f"damping_limit {float(spec.damping_limit)!r}")
    lines.append(f"sample_time {float(spec.sample_time_s)!r}")
    if settles(spec):
        lines.append("settle 1")
        lines.append(f"reserve {float(spec.tank.reserve)!r}")
    lim = spec.limits
    if lim is not None:  # control-step.md, "Limits"
        if lim.torque is not None:
            lines.append(f"torque_limit {_nums(lim.torque)}")
        if lim.torque_rate is not None:
            lines.append(f"torque_rate {_nums(lim.torque_rate)}")
            lines.append(f"rate_policy {lim.rate_policy}")
        if lim.barrier is not None:
            b = lim.barrier
            lines.append(f"barrier {_nums(b.lower)} {_nums(b.upper)} {_nums(b.margin)} {_nums(b.stiffness)} "
                         f"{_nums(b.damping)}")
    lines.append(f"tasks {len(spec.tasks)}")
    for task in spec.tasks:
        lines.append(f"task {task.type}  # {task.name}")
        lines.append(f"  dim {task.dim}")
        if task.type == "joint":
            lines.append(f"  joint_v {robot.joint_index_v(task.joint)}")
        else:
            lines.append(f"  frame {robot.frame_id(task.frame)}")
        if task.type == "position":
            lines.append(f"  axes {_nums(task.axes)}")
        lines.append(f"  K {_nums(task.K)}")
        lines.append(f"  D {_nums(task.D)}")
        lines.append(f"  saturation {'none' if task.saturation is None else repr(float(task.saturation))}")
        lines.append(f"  beta {float(task.beta)!r}")
        lines.append(f"  kp {'none' if task.K_P is None else repr(float(task.K_P))}")
        lines.append(f"  rate_limit {float(task.rate_limit)!r}")
        lines.append(f"  time_constant {float(task.time_constant)!r}")
        lines.append("end")
    # the peer builds the parameter layout itself; its size is checked against the spec's
    lines.append(f"nparams {layout_size(params_layout(spec))}")
    return "\n".join(lines) + "\n"


def _sizes(spec: Spec) -> tuple[int, int, int, int]:
    return spec.n, layout_size(xd_layout(spec)), layout_size(state_layout(spec)), layout_size(diag_layout(spec))


def _write_inputs(spec: Spec, samples: Sequence[Sample], folder: Path,
                  with_params: bool = False) -> tuple[Path, Path, Path]:
    """Model, config and samples files. Rows carry a params vector when a sample gives one
    or `with_params` (then 5-tuples get the spec's values, NAME_default_params); else the
    peer's step gets NULL, its own defaults from the config."""
    n, nxd, ns, _ = _sizes(spec)
    model = folder / "model.txt"
    model.write_text(robot_for(spec.robot).model.saveToString())
    config = folder / "config.txt"
    config.write_text(peer_config(spec))
    with_params = with_params or any(len(s) == 6 for s in samples)
    defaults = default_params(spec)
    npar = defaults.size if with_params else 0
    rows = []
    for s in samples:
        q, dq, xd, dt, state = s[:5]
        params = (s[5] if len(s) == 6 else defaults) if with_params else np.zeros(0)
        row = np.concatenate([np.asarray(q, float).reshape(-1), np.asarray(dq, float).reshape(-1),
                              np.asarray(xd, float).reshape(-1), [float(dt)],
                              np.asarray(params, float).reshape(-1), np.asarray(state, float).reshape(-1)])
        if row.shape != (2 * n + nxd + 1 + npar + ns,):
            raise ValueError(f"sample has {row.shape[0]} values, expected {2 * n + nxd + 1 + npar + ns}")
        rows.append(row)
    path = folder / "samples.txt"
    with path.open("w") as f:
        f.write(f"{len(rows)} {npar}\n")
        np.savetxt(f, np.array(rows), fmt="%.17g")
    return model, config, path


def _run(args: list[str]) -> str:
    proc = subprocess.run(args, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise TankctlError(f"the peer failed (exit {proc.returncode}):\n$ {' '.join(args)}\n{proc.stderr.strip()}")
    return proc.stdout


def run_peer_check(spec: Spec, samples: Sequence[Sample], with_diag: bool = False,
                   with_status: bool = False) -> list[tuple]:
    """One peer step per sample: [(tau, state_next)] (or (tau, state_next, diag)), then the
    status if `with_status` (the generated C's codes: 0, 6 near-singular, 7 bad params, ...).
    A sample (q, dq, xd, dt, state, params) passes a parameter vector; without it the peer
    runs the spec's values."""
    exe = build_peer()
    n, _, ns, nd = _sizes(spec)
    with tempfile.TemporaryDirectory(prefix="tankctl-peer-") as d:
        model, config, path = _write_inputs(spec, samples, Path(d))
        out = Path(d) / "out.txt"
        _run([str(exe), "check", str(model), str(config), str(path), str(out)])
        lines = out.read_text().splitlines()
    tail = lines[-1].split()
    if tail[0] != "allocations" or int(tail[1]) != 0:
        raise TankctlError(f"the peer allocated on the heap inside the step: {lines[-1]}")
    vals = np.array([[float(x) for x in line.split()] for line in lines[:-1]])
    if vals.shape != (len(samples), 1 + n + ns + nd):
        raise TankctlError(f"peer output has shape {vals.shape}, expected {(len(samples), 1 + n + ns + nd)}")
    res = []
    for row in vals:
        status, tau, st, dg = int(row[0]), row[1:1 + n], row[1 + n:1 + n + ns], row[1 + n + ns:]
        out = (tau, st, dg) if with_diag else (tau, st)
        res.append(out + (status,) if with_status else out)
    return res


def run_peer_bench(spec: Spec, samples: Sequence[Sample], calls: int = 100_000) -> dict:
    """Time single peer steps cycling over `samples` (state reset before each call, as
    tools/bench/bench_step.c): median_us, p99_us, min_us, timer_overhead_us, and
    pinocchio_median_us (the Pinocchio calls of a step alone). Each call gets a parameter
    vector (the spec's values unless a sample gives one), checked and read in the step,
    as bench_step.c passes one to the generated C."""
    exe = build_peer()
    with tempfile.TemporaryDirectory(prefix="tankctl-peer-") as d:
        model, config, path = _write_inputs(spec, samples, Path(d), with_params=True)
        out = _run([str(exe), "bench", str(model), str(config), str(path), str(int(calls))])
    vals = dict(line.split(None, 1) for line in out.splitlines() if line.strip())
    if int(vals["allocations"]) != 0:
        raise TankctlError(f"the peer allocated on the heap inside the step ({vals['allocations']} times)")
    return {"median_us": float(vals["median_us"]), "p99_us": float(vals["p99_us"]),
            "min_us": float(vals["min_us"]), "timer_overhead_us": float(vals["timer_overhead_us"]),
            "pinocchio_median_us": float(vals["pinocchio_median_us"]), "calls": int(vals["calls"])}
