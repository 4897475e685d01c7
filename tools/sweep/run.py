"""Monte-Carlo sweeps: the spec's scenario on N seeded perturbed plants, per method.

Plant i (i = 0..N-1) is the spec's plant section plus `perturbation = P` and the seed
`SeedSequence([seed, i])` (its first 32-bit word): the same N plants for every method,
so the laws are compared on identical plants, and the same numbers for a given seed
whatever the executor or the order in which the runs finish.

Each run is one `Job` done by `run_job` in a worker (a `concurrent.futures` executor:
a local process pool, or `dask.distributed`'s `Client.get_executor()` for a cluster);
the controller is the generated C, compiled once per spec and method (the compile cache
is shared). A run's record: `stable` (it completed, no controller step failed, and
max |dq| of the plant over its last STABLE_WINDOW_S < STABLE_DQ), final task errors,
the largest rise of S net of the accounted flows, the minimum tank energy, clipping and
limit counts, and `diverged_at_s` when the plant diverged.
"""

from __future__ import annotations

import functools
import math
import time
from concurrent.futures import Executor, as_completed
from dataclasses import asdict, dataclass

import numpy as np

from tankctl.errors import TankctlError

STABLE_WINDOW_S = 0.5  # [s]
STABLE_DQ = 0.05  # [rad/s]


@dataclass(frozen=True)
class Job:
    raw: dict  # the spec's validated content (method set)
    method: str
    plant_index: int
    plant_seed: int
    overrides: dict  # plant section keys on top of the spec's
    duration: float | None
    bag_dir: str | None = None  # write the run as a rosbag2 folder there (tools/bag; the worker's filesystem)


def plant_seed(seed: int, i: int) -> int:
    return int(np.random.SeedSequence([seed, i]).generate_state(1)[0])


def jobs(spec, n_plants: int, perturb: float, methods, seed: int = 0, overrides: dict | None = None,
         duration: float | None = None, bag_dir: str | None = None) -> list[Job]:
    if n_plants < 1:
        raise TankctlError(f"--plants: {n_plants} is not valid; expected a number of plants >= 1")
    if not (0.0 <= perturb < 100.0):
        raise TankctlError(f"--perturb: {perturb} is not valid; expected a percentage in [0, 100)")
    base = {**(overrides or {}), "perturbation": perturb}
    return [Job({**spec.raw, "method": m}, m, i, plant_seed(seed, i), {**base, "seed": plant_seed(seed, i)}, duration,
                bag_dir) for m in methods for i in range(n_plants)]


@functools.lru_cache(maxsize=8)
def _controller(canonical: str):
    import json

    from tankctl.pipeline import compiled_controller
    from tankctl.spec.load import parse_spec

    spec = parse_spec(json.loads(canonical), source="sweep")
    return spec, compiled_controller(spec)


def run_job(job: Job) -> dict:
    """One run of the sweep (in a worker): its record (see the module docstring)."""
    import json

    from tankctl.tools.sim.plant.accounting import net_max_rise
    from tankctl.spec.plant import plant_of
    from tankctl.tools.sim.plant.loop import PlantDivergedError, run_on_plant

    spec, ctrl = _controller(json.dumps(job.raw, sort_keys=True))
    plant = plant_of(spec, job.overrides)
    rec = {"method": job.method, "plant": job.plant_index, "seed": job.plant_seed}
    t0 = time.perf_counter()
    try:
        r = run_on_plant(spec, plant, "generated", job.duration, progress=False, controller=ctrl)
    except PlantDivergedError as exc:
        rec.update(stable=False, completed=False, diverged_at_s=exc.t_s, final_errors=[math.nan] * len(spec.tasks),
                   net_max_rise_J=math.nan, min_tank_energy_J=math.nan, torque_clipped=-1, rate_clipped=-1,
                   limit_samples=-1, wall_s=time.perf_counter() - t0)
        return rec
    log = r.plant
    tail = r.t >= r.t[-1] - STABLE_WINDOW_S
    settled = bool(np.abs(log.dq_plant[tail]).max() < STABLE_DQ)
    errors = [float(r.task_error(k)[-1]) for k in range(len(spec.tasks))]
    rec.update(stable=bool(r.ok and settled), completed=True, diverged_at_s=None, final_errors=errors,
               net_max_rise_J=net_max_rise(r),
               min_tank_energy_J=None if spec.tank is None else float(np.nanmin(r.col("tank_energy"))),
               torque_clipped=int(log.torque_clipped.sum()), rate_clipped=int(log.rate_clipped.sum()),
               limit_samples=int(log.limit_active.sum()),
               wall_s=time.perf_counter() - t0)
    if job.bag_dir is not None:  # after the timing: the bag is not part of the run's wall time
        from pathlib import Path

        from tankctl.tools.bag.write import write_bag

        path, _ = write_bag(r, Path(job.bag_dir) / f"{spec.name}_{job.method}_plant{job.plant_index:03d}_bag")
        rec["bag"] = str(path)
    return rec


def execute(job_list: list[Job], executor: Executor, progress: bool = True) -> list[dict]:
    """Run the jobs on `executor`; records in job order (not completion order)."""
    futures = {executor.submit(run_job, j): k for k, j in enumerate(job_list)}
    out: list[dict | None] = [None] * len(job_list)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(job_list), desc="sweep", unit="run")
    try:
        for fut in as_completed(futures):
            out[futures[fut]] = fut.result()
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return out  # type: ignore[return-value]


@dataclass(frozen=True)
class MethodStats:
    method: str
    plants: int
    stable_fraction: float
    final_error_median: list[float]  # per task, over completed runs [m or rad]
    final_error_p95: list[float]
    net_max_rise_J: float  # max over completed runs
    net_max_rise_median_J: float
    min_tank_energy_J: float | None  # min over completed runs
    torque_clipped_mean: float  # samples per run
    rate_clipped_mean: float
    limit_samples_mean: float


def tabulate(records: list[dict]) -> list[MethodStats]:
    out = []
    for m in dict.fromkeys(r["method"] for r in records):
        rs = [r for r in records if r["method"] == m]
        done = [r for r in rs if r["completed"]]
        err = np.array([r["final_errors"] for r in done]) if done else np.full((1, len(rs[0]["final_errors"])), np.nan)
        rise = np.array([r["net_max_rise_J"] for r in done]) if done else np.array([np.nan])
        tanks = [r["min_tank_energy_J"] for r in done if r["min_tank_energy_J"] is not None]

        def mean(key):
            return float(np.mean([r[key] for r in done])) if done else math.nan

        out.append(MethodStats(m, len(rs), sum(r["stable"] for r in rs) / len(rs),
                               np.median(err, axis=0).tolist(), np.percentile(err, 95, axis=0).tolist(),
                               float(np.max(rise)), float(np.median(rise)), min(tanks) if tanks else None,
                               mean("torque_clipped"), mean("rate_clipped"), mean("limit_samples")))
    return out


def stats_dicts(stats: list[MethodStats]) -> list[dict]:
    return [asdict(s) for s in stats]
