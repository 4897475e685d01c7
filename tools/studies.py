"""The simulation studies behind `tankctl simulate` and `tankctl demo`.

`main_simulate` runs a spec's scenario under one or all methods with one or both
backends and writes, into out_dir: one log per run (`<spec>_<method>_<backend>.csv` and
`.npz`), the figures (tankctl.tools.plots), and `results.md` (also printed): final task
errors, the summed increases of S, the tank-empty time and max |tau| per joint, and with
both backends the closed-loop agreement max |q_generated - q_numeric| per method.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tankctl.errors import TankctlError, UnknownNameError
from tankctl.spec.load import load_spec, robot_for
from tankctl.spec.model import METHODS

from .metrics import max_q_difference, results_markdown, summarize
from .simulate import BACKENDS, Run, SimulationDiverged, run, write_log

METHOD_CHOICES = (*METHODS, "all")
BACKEND_CHOICES = (*BACKENDS, "both")


def _methods(method: str) -> tuple[str, ...]:
    if method not in METHOD_CHOICES:
        raise UnknownNameError("method", method, METHOD_CHOICES)
    return METHODS if method == "all" else (method,)


def _backends(backend: str) -> tuple[str, ...]:
    if backend not in BACKEND_CHOICES:
        raise UnknownNameError("backend", backend, BACKEND_CHOICES)
    return BACKENDS if backend == "both" else (backend,)


def run_study(spec_name_or_path, methods, backends, duration=None, progress=True,
              diverged: dict | None = None, stream=sys.stderr) -> dict[tuple[str, str], Run]:
    """{(method, backend): Run} for the spec's scenario.

    A run that diverges is reported in one line on `stream`; its partial run goes into
    `diverged` (if given, else the error propagates) and the other runs go on.
    """
    base = load_spec(spec_name_or_path)
    runs = {}
    for m in methods:
        spec = base if base.method == m else base.with_method(m)
        for b in backends:
            try:
                runs[(m, b)] = run(spec, b, duration=duration, progress=progress)
            except SimulationDiverged as exc:
                if diverged is None:
                    raise
                stream.write(f"tankctl: {exc}\n")
                diverged[(m, b)] = exc.run
    return runs


def agreement(runs: dict[tuple[str, str], Run]) -> dict[str, float]:
    """Per method with both backends: max |q_generated - q_numeric| [rad]."""
    out = {}
    for (m, b), r in runs.items():
        if b == "generated" and (m, "numeric") in runs:
            out[m] = max_q_difference(r, runs[(m, "numeric")])
    return out


def report(runs: dict[tuple[str, str], Run], out_dir: Path, stream=sys.stdout) -> tuple[str, list[Path]]:
    """Write logs, figures and results.md for `runs`; return the markdown and the files."""
    from .plots import study_figures

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    for r in runs.values():
        files += write_log(r, out_dir)
    by_method: dict[str, Run] = {}
    for (m, b), r in runs.items():  # figures from the generated runs where there are both
        if m not in by_method or b == "generated":
            by_method[m] = r
    files += study_figures(by_method, out_dir)
    spec = next(iter(runs.values())).spec
    agree = agreement(runs)
    text = results_markdown(spec, [summarize(r) for r in runs.values()], agree or None)
    (out_dir / "results.md").write_text(text)
    files.append(out_dir / "results.md")
    stream.write(text)
    for m, d in agree.items():
        stream.write(f"{spec.name} {m}: max |q_generated - q_numeric| = {d:.3g} rad\n")
    logs = [p for p in files if p.suffix in (".csv", ".npz")]
    others = [p.name for p in files if p not in logs]
    stream.write(f"wrote to {out_dir}: {', '.join(others)} and {len(logs)} run logs (.csv with a header, .npz)\n")
    stream.flush()
    return text, files


def main_simulate(spec_name_or_path: str | None, method: str, backend: str, duration: float | None,
                  out_dir: Path) -> int:
    """Simulate, log, plot and tabulate; the exit code is 1 if any controller step failed."""
    methods, backends = _methods(method), _backends(backend)
    _stability_warnings(spec_name_or_path, methods)
    diverged: dict = {}
    runs = run_study(spec_name_or_path, methods, backends, duration, diverged=diverged)
    for r in diverged.values():  # the log up to the divergence, for a post-mortem
        csv, _ = write_log(r, Path(out_dir))
        sys.stderr.write(f"tankctl: wrote the log up to the divergence: {csv}\n")
    if runs:
        report(runs, Path(out_dir))
    failed = {k: int(r.failed.sum()) for k, r in runs.items() if not r.ok}
    for (m, b), n in failed.items():
        sys.stderr.write(f"tankctl: {m} ({b}): {n} controller steps failed (error status, fallback torque)\n")
    return 1 if failed or diverged else 0


def _stability_warnings(spec_name_or_path, methods) -> None:
    """One line per method whose sampled loop is unstable at the hold (tankctl check)."""
    from .reference import NumericController
    from .stability import quick_warning

    base = load_spec(spec_name_or_path)
    for m in methods:
        spec = base if base.method == m else base.with_method(m)
        line = quick_warning(spec, NumericController(spec), backend="numeric")
        if line:
            sys.stderr.write(f"tankctl: {line}\n")


def main_demo(out_dir: Path) -> int:
    """The Panda study of the paper (IV-B): all three methods, both backends, and a picture."""
    code = main_simulate("panda_paper", "all", "both", None, Path(out_dir))
    from .shaping_study import main as shaping

    print(shaping(Path(out_dir)))  # the shaped set-point beside the paper's step
    try:
        path = render_study("panda_paper", Path(out_dir) / "panda_filmstrip.png")
        print(f"rendered {path}")
    except TankctlError as exc:
        print(f"no picture: {exc}")
    return code


def render_study(spec_name: str, path: Path) -> Path:
    """A filmstrip of the three methods' runs (generated backend), rendered offscreen."""
    from .mjmodel import mjcf_from_model
    from .render import filmstrip

    spec = load_spec(spec_name)
    runs = {m: run(spec.with_method(m), "generated", None, False) for m in METHODS}
    mjcf = mjcf_from_model(robot_for(spec.robot).model, sites=sorted({t.frame for t in spec.tasks if t.frame}))
    times = [0.0, 2.1, 2.3, 2.6, spec.scenario.duration_s]
    return filmstrip(runs, times, mjcf, path)
