"""Logs, tables and figures of protocol runs: the same as `simulate` writes, plus the
protocol side (latency, skipped states, commanded vs measured torque, compute time)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tankctl.tools.see.plots import COLORS, LABELS  # noqa: E402
from tankctl.tools.sim.logs import log_stem  # noqa: E402
from tankctl.tools.sim.record import Run

from .loop import FR3_TAU_RATE_MAX_NM_S, UNMATCHED, ProtocolTrace  # noqa: E402


@dataclass(frozen=True)
class ProtocolSummary:
    method: str
    cycles: int
    skipped_states: int
    latency_p50: float  # [samples]
    latency_p99: float
    latency_max: float
    unmatched: int  # cycles whose echo matched no recent command
    compute_median_us: float  # readOnce -> writeOnce, client side
    compute_p99_us: float
    cycles_per_wall_s: float  # the simulator's pace (a real arm: 1000)
    max_torque_rate_Nm_s: float
    clipped: int
    rate_limited: int
    min_success_rate: float
    min_tank_J: float | None
    robot_load: str  # the load the robot reported after set_load (robot.payload in the flange frame)


def summarize_protocol(run: Run, trace: ProtocolTrace) -> ProtocolSummary:
    lat = trace.latency_samples[trace.latency_samples != UNMATCHED]
    tank = run.col("tank_energy") if run.spec.tank is not None else None
    return ProtocolSummary(
        run.method, len(run.t), trace.skipped_states, trace.latency_percentile(50), trace.latency_percentile(99),
        float(lat.max()) if len(lat) else math.inf, trace.unmatched,
        1e6 * float(np.median(trace.compute_s)), 1e6 * float(np.percentile(trace.compute_s, 99)),
        len(run.t) / trace.wall_s, trace.max_torque_rate(run.spec.sample_time_s), int(trace.clipped.sum()),
        int(trace.rate_limited.sum()),
        float(trace.success_rate.min()), None if tank is None else float(np.nanmin(tank)),
        trace.robot_load.summary())


def protocol_markdown(spec, summaries: list[ProtocolSummary], host: str) -> str:
    head = ["method", "cycles", "skipped states", "latency p50 / p99 / max [samples]", "unmatched echoes",
            "client compute median / p99 [µs]", "cycles per wall second", "largest torque rate [Nm/s]",
            "clipped commands", "rate-limited commands", "min success rate", "min tank E_t [J]",
            "robot load (set_load, read back)"]
    lines = [f"## {spec.name}: libfranka protocol ({host})", "",
             "Latency: cycles between writing a torque and seeing it as tau_J_d in the state. Skipped "
             "states: robot time that advanced by more than one sample between two reads. "
             f"A real FR3 stops above {FR3_TAU_RATE_MAX_NM_S:g} Nm/s of torque rate (libfranka's "
             "kMaxTorqueRate); the simulator does not.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in summaries:
        lines.append("| " + " | ".join([
            s.method, str(s.cycles), str(s.skipped_states),
            f"{s.latency_p50:g} / {s.latency_p99:g} / {s.latency_max:g}", str(s.unmatched),
            f"{s.compute_median_us:.0f} / {s.compute_p99_us:.0f}", f"{s.cycles_per_wall_s:.0f}",
            f"{s.max_torque_rate_Nm_s:.4g}", str(s.clipped), str(s.rate_limited), f"{s.min_success_rate:.3g}",
            "—" if s.min_tank_J is None else f"{s.min_tank_J:.4g}", s.robot_load]) + " |")
    return "\n".join(lines) + "\n"


def write_trace(run: Run, trace: ProtocolTrace, out_dir: Path) -> Path:
    """`<spec>_<method>_libfranka_protocol.npz`: every array of the trace, with units."""
    path = Path(out_dir) / f"{log_stem(run)}_protocol.npz"
    np.savez_compressed(path, t=run.t, period_samples=trace.period_samples, tau_cmd=trace.tau_cmd,
                        tau_J_d=trace.tau_J_d, tau_J=trace.tau_J, gravity=trace.gravity,
                        latency_samples=trace.latency_samples, compute_s=trace.compute_s,
                        success_rate=trace.success_rate, clipped=trace.clipped, rate_limited=trace.rate_limited,
                        host=trace.host, load_mass_kg=trace.robot_load.mass_kg,
                        load_com_flange_m=np.array(trace.robot_load.com_flange_m),
                        load_inertia_flange_kgm2=np.array(trace.robot_load.inertia_flange_kgm2),
                        move_s=trace.move_s, wall_s=trace.wall_s,
                        units=np.array(["t: s", "period: samples", "tau_*: Nm", "gravity: Nm", "latency: samples",
                                        "compute: s", "load_mass: kg", "load_com_flange: m (flange frame)",
                                        "load_inertia_flange: kg m^2 (about the com, column-major)"]))
    return path


def plot_timing(runs: dict[str, tuple[Run, ProtocolTrace]], path: Path) -> Path:
    """Latency per cycle and its histogram, robot-time period (skipped states), compute time."""
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 7.5), constrained_layout=True)
    lat_ax, per_ax, cmp_ax = axes
    width = 0.8 / max(len(runs), 1)
    for i, (m, (run, tr)) in enumerate(runs.items()):
        lat = tr.latency_samples[1:]
        values, counts = np.unique(lat, return_counts=True)
        lat_ax.bar(values + (i - (len(runs) - 1) / 2) * width, 100.0 * counts / len(lat), width=width,
                   color=COLORS.get(m), label=LABELS.get(m, m))
        per_ax.plot(run.t, tr.period_samples, color=COLORS.get(m), lw=0.8, label=LABELS.get(m, m))
        cmp_ax.plot(run.t, 1e6 * tr.compute_s, color=COLORS.get(m), lw=0.5, alpha=0.8, label=LABELS.get(m, m))
    lat_ax.set_yscale("log")
    lat_ax.set_xlabel(f"command latency [samples] ({UNMATCHED}: echo matched no recent command)")
    lat_ax.set_ylabel("share of cycles [%]")
    lat_ax.set_title("libfranka torque loop: latency, robot-time period, client compute time")
    per_ax.set_ylabel("period [samples]\n(> 1: states skipped)")
    per_ax.set_xlabel("robot time [s]")
    cmp_ax.set_ylabel("readOnce → writeOnce [µs]")
    cmp_ax.set_xlabel("robot time [s]")
    cmp_ax.set_yscale("log")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return Path(path)


def plot_torques(run: Run, trace: ProtocolTrace, path: Path, window_s: float = 0.25) -> Path:
    """Per joint: the command sent (tau - g), the robot's echo tau_J_d, and the measured
    torque tau_J minus the gravity taken out, around the last set-point step."""
    t_step = run.setpoint_times[-1] if run.setpoint_times else 0.0
    sel = (run.t >= t_step - 0.2 * window_s) & (run.t <= t_step + window_s)
    fig, axes = plt.subplots(4, 2, figsize=(9.0, 8.0), sharex=True, constrained_layout=True)
    for j, ax in enumerate(axes.flat):
        if j >= trace.tau_cmd.shape[1]:
            ax.axis("off")
            continue
        ax.plot(run.t[sel], trace.tau_cmd[sel, j], color="k", lw=1.2, drawstyle="steps-post", label="sent τ − g")
        ax.plot(run.t[sel], trace.tau_J_d[sel, j], color="tab:orange", lw=1.0, ls="--", drawstyle="steps-post",
                label="robot's tau_J_d")
        ax.plot(run.t[sel], trace.tau_J[sel, j] - trace.gravity[sel, j], color="tab:blue", lw=0.8,
                label="measured tau_J − g")
        ax.set_ylabel(f"joint {j + 1} [Nm]")
        ax.grid(alpha=0.3)
        for t_s in run.setpoint_times:
            ax.axvline(t_s, color="k", ls=":", lw=0.8)
    axes.flat[0].legend(fontsize=7, loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("robot time [s]")
    fig.suptitle(f"{run.spec.name} {run.method}: commanded vs measured torque around the set-point step\n"
                 "(tau_J − g differs from τ − g by the robot's own gravity model minus the controller's)",
                 fontsize=10)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return Path(path)


def protocol_figures(runs: dict[str, tuple[Run, ProtocolTrace]], out_dir: Path) -> list[Path]:
    out_dir = Path(out_dir)
    name = next(iter(runs.values()))[0].spec.name
    files = [plot_timing(runs, out_dir / f"{name}_protocol_timing.png")]
    for m, (run, tr) in runs.items():
        files.append(plot_torques(run, tr, out_dir / f"{name}_{m}_protocol_torques.png"))
    return files
