"""The search: CMA-ES (the `cma` package) or uniform random sampling over disturbance
programs (program.py), each candidate one closed-loop run of the outside energy audit
(tankctl.tools.audit.energy: S rebuilt from MuJoCo and the controller's state, W_ext by
quadrature), maximising the largest window rise of S - W_ext net of the plant's own balance
error. Candidates run in parallel on the sweep's process pool; the search stops at its
time budget (wall clock) or its evaluation cap, whichever comes first.
"""

from __future__ import annotations

import functools
import io
import json
import math
import time
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np

from tankctl.errors import TankctlError

from . import program as pg

METHODS = ("cma", "random")
SIGMA0 = 0.3  # CMA-ES's initial step in the unit cube


@dataclass(frozen=True)
class Outcome:
    """One evaluated program."""

    program: dict  # Program.to_json()
    rise_J: float  # largest window rise of S - W_ext, net of the plant's balance error
    rise_raw_J: float  # the same, raw
    unaccounted_J: float  # what the step itself reported it could not pay (diag sum)
    yielded_samples: int  # samples where the rate bound yielded to braking
    diverged: str | None
    failures: int
    wall_s: float
    ran_s: float = 0.0  # how long the run lasted before it ended or left the operating range [s]

    @property
    def score(self) -> float:
        """What the search maximises: the rise (of a run that diverged: up to where it did)."""
        return self.rise_J if math.isfinite(self.rise_J) else math.inf


@functools.lru_cache(maxsize=4)
def _controller(canonical: str):
    from tankctl.pipeline import compiled_controller
    from tankctl.spec.load import parse_spec

    spec = parse_spec(json.loads(canonical), source="audit")
    return spec, compiled_controller(spec, stream=io.StringIO())  # built by the parent: only loaded here


def evaluate(canonical: str, prog: dict) -> Outcome:
    """Run one program (in a worker) and audit it."""
    spec, ctrl = _controller(canonical)
    p = pg.Program.from_json(prog)
    t0 = time.perf_counter()
    return outcome(trace(spec, p, ctrl), p, time.perf_counter() - t0)


def trace(spec, p: pg.Program, ctrl):
    """One program's closed-loop run (tankctl.tools.audit.energy), within the operating range."""
    from tankctl.tools.audit import energy as en

    return en.simulate(spec, pg.to_scene(p), ctrl, hard_stops=False, beta=p.beta, dt=p.dt_s, q0=np.array(p.q0),
                       dq_range=pg.operating_range(spec))


def outcome(tr, p: pg.Program, wall_s: float) -> Outcome:
    from tankctl.tools.audit import energy as en

    if tr.N < 2:  # ended at once: nothing to audit (failures still count)
        return Outcome(p.to_json(), 0.0, 0.0, 0.0, 0, tr.diverged or "no sample", tr.failures, wall_s, 0.0)
    R = en.residual(tr)
    R_net = en.residual(tr, net_of_plant=True)
    un = en._diag(tr, "unaccounted")
    yl = en._diag(tr, "rate_yielded")
    return Outcome(p.to_json(), en.max_rise(R_net), en.max_rise(R), float(np.nansum(un)) if un is not None else 0.0,
                   int(np.count_nonzero(yl > 0)) if yl is not None else 0, tr.diverged, tr.failures, wall_s,
                   float(tr.N * tr.dt_s))


@dataclass
class Result:
    outcomes: list  # every Outcome, in the order evaluated
    wall_s: float
    method: str

    @property
    def worst(self) -> Outcome:
        return max(self.outcomes, key=lambda o: o.score)


def run(spec, duration_s: float, method: str, budget_s: float, seed: int, executor: Executor, workers: int,
        max_evals: int | None = None, progress: bool = True, popsize: int | None = None) -> Result:
    """Search for the program of largest rise within `budget_s` seconds."""
    if method not in METHODS:
        raise TankctlError(f"--method: {method!r} is not a search method; expected one of {', '.join(METHODS)}")
    if not (budget_s > 0 and math.isfinite(budget_s)):
        raise TankctlError(f"--budget: {budget_s} is not valid; expected a time budget > 0 [s]")
    sp = pg.space(spec, duration_s)
    canonical = json.dumps(spec.raw, sort_keys=True)
    rng = np.random.default_rng(seed)
    lam = popsize or max(8, 2 * workers)  # a generation keeps every worker busy twice
    es = None
    if method == "cma":
        import cma

        es = cma.CMAEvolutionStrategy(rng.uniform(0.2, 0.8, sp.dim), SIGMA0,
                                      {"bounds": [0.0, 1.0], "popsize": lam, "seed": seed + 1, "verbose": -9})
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=int(budget_s), desc=f"audit {spec.name} ({method})", unit="s",
                   bar_format="{desc}: {n_fmt}/{total_fmt} s |{bar}| {postfix}")
    t0, outcomes = time.perf_counter(), []
    try:
        while time.perf_counter() - t0 < budget_s and (max_evals is None or len(outcomes) < max_evals):
            n = lam if max_evals is None else min(lam, max_evals - len(outcomes))
            xs = es.ask(n) if es is not None else [rng.uniform(0.0, 1.0, sp.dim) for _ in range(n)]
            progs = [pg.decode(sp, spec, x).to_json() for x in xs]
            batch = list(executor.map(evaluate, [canonical] * len(progs), progs))
            outcomes += batch
            if es is not None and len(batch) == lam:
                es.tell(xs, [-_finite(o.score) for o in batch])
            if bar is not None:
                w = max(outcomes, key=lambda o: o.score)
                bar.n = min(int(time.perf_counter() - t0), int(budget_s))
                bar.set_postfix_str(f"{len(outcomes)} runs, worst rise {w.score:.3g} J")
    finally:
        if bar is not None:
            bar.close()
    return Result(outcomes, time.perf_counter() - t0, method)


def _finite(x: float) -> float:
    return x if math.isfinite(x) else 1e12
