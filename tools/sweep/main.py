"""`tankctl sweep`: executors, the table, the figure and the JSON of a Monte-Carlo sweep.

Executor: a local process pool (`workers` processes, spawned) or, given a scheduler
address, `dask.distributed`'s executor on that cluster (`pip install tankctl[dask]`);
both are `concurrent.futures` executors running the same `run_job`.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from multiprocessing import get_context
from pathlib import Path

from tankctl.errors import TankctlError

from .run import STABLE_DQ, STABLE_WINDOW_S, MethodStats, execute, jobs, stats_dicts, tabulate


@contextmanager
def executor_for(scheduler: str | None, workers: int | None):
    """A concurrent.futures executor: dask.distributed on `scheduler`, else a process pool."""
    if scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise TankctlError("--scheduler needs dask.distributed: pip install 'tankctl[dask]'") from None
        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError) as exc:
            raise TankctlError(f"--scheduler: no Dask scheduler reachable at {scheduler!r} ({exc})") from None
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    if n < 1:
        raise TankctlError(f"--workers: {n} is not valid; expected a number of processes >= 1")
    with ProcessPoolExecutor(max_workers=n, mp_context=get_context("spawn")) as pool:
        yield pool


def _fmt(task, x: float) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if task.type == "orientation":
        return f"{math.degrees(x):.3g}°"
    return f"{x:.3g} {'rad' if task.type == 'joint' else 'm'}"


def sweep_markdown(spec, stats: list[MethodStats], n: int, perturb: float, seed: int, wall_s: float,
                   executor: str, duration: float | None = None) -> str:
    tasks = spec.tasks
    head = ["method", "settled"] + [f"{t.name} median / p95" for t in tasks] + [
        "largest rise of S net of flows, max / median [J]", "min tank energy [J]",
        "torque / rate clipped samples per run", "limit samples per run"]
    lines = [f"## {spec.name}: sweep over {n} plants, inertias +-{perturb:g} % (seed {seed})", "",
             f"Settled: completed, no failed step, max |dq| < {STABLE_DQ} rad/s over the last {STABLE_WINDOW_S} s. "
             f"Errors at the last sample over the completed runs. Wall time {wall_s:.1f} s ({executor}).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in stats:
        row = [s.method, f"{s.stable_fraction:.0%}"]
        row += [f"{_fmt(t, a)} / {_fmt(t, b)}" for t, a, b in zip(tasks, s.final_error_median, s.final_error_p95)]
        row += [f"{s.net_max_rise_J:.3g} / {s.net_max_rise_median_J:.3g}",
                "—" if s.min_tank_energy_J is None else f"{s.min_tank_energy_J:.4g}",
                f"{s.torque_clipped_mean:.1f} / {s.rate_clipped_mean:.1f}", f"{s.limit_samples_mean:.1f}"]
        lines.append("| " + " | ".join(row) + " |")
    T = spec.scenario.duration_s if duration is None else float(duration)
    last = max((st.t_s for st in spec.scenario.steps), default=0.0)
    unsettled = [s.method for s in stats if s.stable_fraction == 0.0]
    if unsettled and T - last < 2.0:  # a hint where the run is too short to tell
        lines += ["", f"No run of {', '.join(unsettled)} settled: the runs end {T - last:.3g} s after the last "
                  f"set-point step (t = {last:g} s); a longer --duration (the scenario's own is "
                  f"{spec.scenario.duration_s:g} s) lets a stable plant come to rest."]
    return "\n".join(lines) + "\n"


def sweep_figure(spec, records: list[dict], path: Path) -> Path:
    """Per method: final error of each task per plant (log scale), unstable plants marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from tankctl.tools.see.plots import COLORS, LABELS

    methods = list(dict.fromkeys(r["method"] for r in records))
    k = len(spec.tasks)
    fig, axes = plt.subplots(1, k + 1, figsize=(2.6 * (k + 1), 3.2))
    for j, ax in enumerate(axes[:k]):
        for x, m in enumerate(methods):
            vals = np.array([r["final_errors"][j] for r in records if r["method"] == m and r["completed"]])
            scale = 180 / math.pi if spec.tasks[j].type == "orientation" else 1.0
            ax.scatter(np.full(len(vals), x) + np.linspace(-0.2, 0.2, len(vals)), np.maximum(vals * scale, 1e-16),
                       s=8, color=COLORS.get(m, "gray"))
        ax.set_yscale("log")
        ax.set_xticks(range(len(methods)), [LABELS.get(m, m) for m in methods], rotation=30, fontsize=7)
        unit = "deg" if spec.tasks[j].type == "orientation" else ("rad" if spec.tasks[j].type == "joint" else "m")
        ax.set_title(f"final error {spec.tasks[j].name} [{unit}]", fontsize=8)
    ax = axes[k]
    for x, m in enumerate(methods):
        rs = [r for r in records if r["method"] == m]
        ax.bar(x, sum(r["stable"] for r in rs) / len(rs), color=COLORS.get(m, "gray"))
    ax.set_xticks(range(len(methods)), [LABELS.get(m, m) for m in methods], rotation=30, fontsize=7)
    ax.set_ylim(0, 1)
    ax.set_title("fraction stable", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main_sweep(spec_name_or_path: str | None, plants: int, perturb: float, method: str, seed: int,
               out_dir: Path, workers: int | None = None, scheduler: str | None = None,
               duration: float | None = None, plant_overrides: dict | None = None, stream=None,
               bag: bool = False) -> int:
    from tankctl.spec.load import load_spec, parse_spec
    from tankctl.spec.plant import plant_of
    from tankctl.tools.studies.simulate import check_duration, methods_of

    spec = load_spec(spec_name_or_path)
    check_duration(spec, duration)
    methods = methods_of(method)
    overrides = {k: v for k, v in (plant_overrides or {}).items() if k != "exact"}
    if (plant_overrides or {}).get("exact"):  # ignore the spec's plant section
        spec = parse_spec({k: v for k, v in spec.raw.items() if k != "plant"}, source=spec.name)
    if overrides.get("mjcf") is not None or (spec.raw.get("plant") or {}).get("mjcf") is not None:
        raise TankctlError("sweep: plant.mjcf is not valid in a sweep; the sweep perturbs the model's inertias")
    plant_of(spec, {**overrides, "perturbation": perturb})  # bad values fail here, not in a worker
    bag_dir = str(Path(out_dir).absolute() / "bags") if bag else None
    job_list = jobs(spec, plants, perturb, methods, seed, overrides, duration, bag_dir)
    t0 = time.perf_counter()
    with executor_for(scheduler, workers) as ex:
        records = execute(job_list, ex)
    wall = time.perf_counter() - t0
    stats = tabulate(records)
    where = f"Dask cluster at {scheduler}" if scheduler else f"process pool of {workers or os.cpu_count()}"
    text = sweep_markdown(spec, stats, plants, perturb, seed, wall, where, duration)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "sweep.md").write_text(text)
    payload = {"spec": spec.name, "spec_sha256": spec.sha256, "plants": plants, "perturbation_pct": perturb,
               "seed": seed, "methods": list(methods), "duration_s": duration, "plant_overrides": overrides,
               "wall_s": wall, "executor": where, "stats": stats_dicts(stats), "runs": records}
    (out_dir / "sweep.json").write_text(json.dumps(payload, indent=1, default=float))
    fig = sweep_figure(spec, records, out_dir / "sweep.png")
    stream = stream or sys.stdout
    stream.write(text)
    stream.write(f"wrote {out_dir / 'sweep.md'}, {out_dir / 'sweep.json'}, {fig}\n")
    return 0
