"""How a sweep scales with workers: the same jobs on a local Dask cluster and on the local
process pool, 1..W workers each, wall time and speed-up against one worker of the same kind.

    python -m tankctl.tools.sweep.scaling [SPEC] [--plants N] [--perturb P] [--max-workers W] [--duration S]

Each cluster is a `distributed.LocalCluster` of single-threaded worker processes (a control
run holds the GIL; threads would not run in parallel) started and closed here; its start-up
is printed apart from the sweep's wall time (the pool spawns its workers at the first
submit, so its start-up is inside its wall time and prints as 0). The records of every run must equal those of
the first (the sweep is deterministic whatever the executor): a mismatch is an error.
Speed-ups are ratios within one run, so they hold on a slower or busier machine, where
the absolute seconds do not.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from contextlib import contextmanager

from tankctl.errors import TankctlError

from .main import executor_for
from .run import execute, jobs


@contextmanager
def _dask(workers: int):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise TankctlError("the Dask measurement needs dask.distributed: pip install 'tankctl[dask]'") from None
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    try:
        yield client.get_executor(), time.perf_counter() - t0
    finally:
        client.close()
        cluster.close()


@contextmanager
def _pool(workers: int):
    t0 = time.perf_counter()
    with executor_for(None, workers) as ex:
        yield ex, time.perf_counter() - t0


def _comparable(records: list[dict]) -> str:
    """The records (in job order) without their wall times, as JSON: NaN equals NaN there."""
    return json.dumps([{k: v for k, v in r.items() if k != "wall_s"} for r in records], sort_keys=True)


def measure(spec, plants: int, perturb: float, max_workers: int, duration: float | None = None,
            stream=sys.stdout) -> list[dict]:
    """Rows (executor, workers, start-up [s], wall [s], speed-up against 1 worker)."""
    from tankctl.tools.studies.simulate import check_duration, methods_of

    check_duration(spec, duration)
    job_list = jobs(spec, plants, perturb, methods_of("all"), duration=duration)
    rows, reference = [], None
    for kind, make in (("dask LocalCluster", _dask), ("process pool", _pool)):
        base = None
        for w in range(1, max_workers + 1):
            stream.write(f"{kind}, {w} worker(s): {len(job_list)} runs ...\n")
            with make(w) as (ex, startup):
                t0 = time.perf_counter()
                records = execute(job_list, ex, progress=False)
                wall = time.perf_counter() - t0
            same = _comparable(records)
            if reference is None:
                reference = same
            elif same != reference:
                raise TankctlError(f"{kind} with {w} workers gave other results than the first run")
            base = base or wall
            rows.append({"executor": kind, "workers": w, "startup_s": startup, "wall_s": wall,
                         "speedup": base / wall})
    return rows


def markdown(rows: list[dict], spec_name: str, n_runs: int) -> str:
    lines = [f"sweep scaling, {spec_name}: {n_runs} runs per row, results identical in every row", "",
             "| executor | workers | start-up [s] | sweep wall [s] | speed-up vs 1 worker |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['executor']} | {r['workers']} | {r['startup_s']:.1f} | {r['wall_s']:.1f} | {r['speedup']:.2f}× |"
              for r in rows]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    from tankctl.spec.load import load_spec

    ap = argparse.ArgumentParser(prog="python -m tankctl.tools.sweep.scaling", description=__doc__.split("\n\n")[0])
    ap.add_argument("spec", nargs="?", default="panda_paper")
    ap.add_argument("--plants", type=int, default=10)
    ap.add_argument("--perturb", type=float, default=10.0)
    ap.add_argument("--max-workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--duration", type=float, default=None, help="seconds per run (default: the scenario's)")
    args = ap.parse_args(argv)
    try:
        spec = load_spec(args.spec)
        if args.max_workers < 1:
            raise TankctlError(f"--max-workers: {args.max_workers} is not valid; expected >= 1")
        rows = measure(spec, args.plants, args.perturb, args.max_workers, args.duration)
    except TankctlError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(markdown(rows, spec.name, 3 * args.plants))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
