"""The simulation studies behind `tankctl simulate` and `tankctl demo`.

`main_simulate` runs a spec's scenario under one or all methods with one or both
backends and writes, into out_dir: one log per run (`<spec>_<method>_<backend>.csv` and
`.npz`), the figures (tankctl.tools.see.plots), and `results.md` (also printed): final task
errors, the summed increases of S, the tank-empty time and max |tau| per joint, and with
both backends the closed-loop agreement max |q_generated - q_numeric| per method.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from tankctl.errors import TankctlError, UnknownNameError
from tankctl.spec.load import load_spec, robot_for, with_method
from tankctl.spec.model import METHODS
from tankctl.tools.sim.controller import BACKENDS
from tankctl.tools.sim.logs import write_log
from tankctl.tools.sim.loop import run
from tankctl.tools.sim.metrics import max_q_difference, results_markdown, not_passive, summarize
from tankctl.tools.sim.record import Run, SimulationDiverged

METHOD_CHOICES = (*METHODS, "all")


BACKEND_CHOICES = (*BACKENDS, "both")


def methods_of(method: str) -> tuple[str, ...]:
    if method not in METHOD_CHOICES:
        raise UnknownNameError("method", method, METHOD_CHOICES)
    return METHODS if method == "all" else (method,)


def specs_for(base, methods, stream=None) -> dict:
    """{method: the spec under it} for the methods that accept the spec. A spec with a feature
    one law lacks (a task's force, the energy-budget mode: not the previous law) skips that
    law with a one-line note on `stream` when several are asked for; asked for alone, the
    spec error stands."""
    from tankctl.errors import SpecError

    out = {}
    for m in methods:
        try:
            out[m] = base if base.method == m else with_method(base, m)
        except SpecError as exc:
            if len(methods) == 1:
                raise
            (stream or sys.stderr).write(f"tankctl: note: method {m} skipped: {exc}\n")
    return out


def backends_of(backend: str) -> tuple[str, ...]:
    if backend not in BACKEND_CHOICES:
        raise UnknownNameError("backend", backend, BACKEND_CHOICES)
    return BACKENDS if backend == "both" else (backend,)


def check_duration(spec, duration: float | None, flag: str = "--duration") -> None:
    """A run length that covers at least one control step and every set-point step of the scenario."""
    if duration is None:
        return
    last = max((st.t_s for st in spec.scenario.steps), default=0.0)
    if not math.isfinite(duration) or duration < spec.sample_time_s or duration <= last:
        raise TankctlError(f"{flag} {duration!r} is not valid; expected a duration [s] >= the sample time "
                           f"{spec.sample_time_s} s" + (f" and > {last} s, the scenario's last set-point step"
                                                         if spec.scenario.steps else ""))


def run_study(spec_name_or_path, methods, backends, duration=None, progress=True,
              plant_overrides: dict | None = None, diverged: dict | None = None,
              stream=None) -> dict[tuple[str, str], Run]:
    """{(method, backend): Run} for the spec's scenario, on the spec's plant section with
    `plant_overrides` (tankctl.spec.plant) on top; `{"exact": True}` ignores the section.

    A run that diverges is reported in one line on `stream`; its partial run (with the
    plant's log on a plant that is not the model) goes into `diverged` (if given, else the
    error propagates) and the other runs go on.
    """
    from tankctl.spec.plant import plant_of

    base = load_spec(spec_name_or_path)
    overrides = dict(plant_overrides or {})
    exact = overrides.pop("exact", False)
    base_dir = Path(spec_name_or_path).parent if spec_name_or_path and Path(spec_name_or_path).is_file() else None
    plant = None if exact else plant_of(base, overrides, base_dir)  # checked before any run
    check_duration(base, duration)
    stream = stream or sys.stderr
    runs = {}
    for m, spec in specs_for(base, methods, stream).items():
        for b in backends:
            try:
                runs[(m, b)] = run(spec, b, duration=duration, progress=progress, plant=plant)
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


def report(runs: dict[tuple[str, str], Run], out_dir: Path, stream=None) -> tuple[str, list[Path]]:
    """Write logs, figures and results.md for `runs`; return the markdown and the files."""
    stream = sys.stdout if stream is None else stream  # bound at call time: sys streams may be replaced
    from tankctl.tools.see.plots import study_figures

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    for r in runs.values():
        files += write_log(r, out_dir)
    by_method = _by_method(runs)  # the generated runs where there are both
    files += study_figures(by_method, out_dir)
    spec = next(iter(runs.values())).spec
    agree = agreement(runs)
    text = results_markdown(spec, [summarize(r) for r in runs.values()], agree or None, verdicts(runs))
    if spec.scenario.scene is not None:
        from tankctl.tools.see.contact import contact_figure
        from tankctl.tools.sim.scene.report import contact_markdown, summarize_contact

        text += contact_markdown(spec, [summarize_contact(r) for r in runs.values()])
        files.append(contact_figure(by_method, out_dir / f"{spec.name}_contact.png"))
    on_plant = [r for r in runs.values() if r.plant is not None]
    if on_plant:
        from tankctl.tools.see.plant_figures import plant_figures
        from tankctl.tools.sim.plant.accounting import plant_markdown, summarize_plant

        text += plant_markdown([summarize_plant(r) for r in on_plant])
        files += plant_figures({m: r for m, r in by_method.items() if r.plant is not None}, out_dir)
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


def verdicts(runs: dict[tuple[str, str], Run]) -> dict[tuple[str, str], str | None]:
    """{(method, backend): why the run is not passive, or None} (metrics.not_passive)."""
    return {k: not_passive(r, summarize(r)) for k, r in runs.items()}


def _by_method(runs: dict[tuple[str, str], Run]) -> dict[str, Run]:
    """One run per method: the generated backend's where there are both."""
    out: dict[str, Run] = {}
    for (m, b), r in runs.items():
        if m not in out or b == "generated":
            out[m] = r
    return out


def write_video(runs: dict[tuple[str, str], Run], out_dir: Path, fps: float = 25.0, speed: float = 1.0,
                stream=None) -> Path:
    """`<spec>_video.mp4` in out_dir: the methods side by side with the tank overlay
    (tankctl.tools.see.video), and `<spec>_video.png`, its frame 0.2 s after the first set-point
    change (else mid-run); prints which geometry the robot got and the video's figures."""
    from tankctl.tools.see.video import video_of_runs
    from tankctl.tools.see.visuals import robot_mjcf

    stream = stream or sys.stdout
    by_method = _by_method(runs)
    spec = next(iter(by_method.values())).spec
    from tankctl.tools.sim.scene.table import TABLE, attachments

    mjcf = robot_mjcf(robot_for(spec.robot), sorted({t.frame for t in spec.tasks if t.frame}), spec.name, stream,
                      attachments(spec))
    scene = spec.scenario.scene
    removals = ((TABLE, scene.removed_at_s),) if scene is not None and scene.removed_at_s is not None else ()
    first = next(iter(by_method.values()))
    poster = first.setpoint_times[0] + 0.2 if first.setpoint_times else 0.5 * float(first.t[-1])
    res = video_of_runs(by_method, mjcf, Path(out_dir) / f"{spec.name}_video", fps=fps, speed=speed, poster_s=poster,
                        removals=removals)
    stream.write(res.summary() + ("" if res.path.suffix == ".mp4" else " (PyAV not installed: "
                                  "pip install av for MP4)") + "\n")
    stream.flush()
    return res.path


def main_simulate(spec_name_or_path: str | None, method: str, backend: str, duration: float | None,
                  out_dir: Path, plant_overrides: dict | None = None, video: bool = False, fps: float = 25.0,
                  speed: float = 1.0, bag: bool = False) -> int:
    """Simulate, log, plot and tabulate (and with `video`, write the video); the exit
    code is 3 if any controller step failed, a run diverged, or a tank law's run is not
    passive (metrics.not_passive: unpaid limit work, or S rising on the exact model)."""
    return simulate_all(spec_name_or_path, method, backend, duration, Path(out_dir), video, fps, speed,
                     plant_overrides, bag)[0]


def simulate_all(spec_name_or_path, method, backend, duration, out_dir: Path, video: bool, fps: float = 25.0,
              speed: float = 1.0, plant_overrides: dict | None = None, bag: bool = False) -> tuple[int, dict]:
    from tankctl.tools.see.video import frame_times

    methods, backends = methods_of(method), backends_of(backend)
    if video:
        frame_times(1.0, fps, speed)  # bad fps/speed: fail before the runs
    _stability_warnings(spec_name_or_path, methods)
    diverged: dict = {}
    runs = run_study(spec_name_or_path, methods, backends, duration, plant_overrides=plant_overrides,
                     diverged=diverged)
    for r in diverged.values():  # the log up to the divergence, for a post-mortem
        if r is None:
            continue
        csv, _ = write_log(r, out_dir)
        sys.stderr.write(f"tankctl: wrote the log up to the divergence: {csv}\n")
    if runs:
        report(runs, out_dir)
        if bag:
            from tankctl.tools.bag.main import write_bags

            write_bags(runs.values(), out_dir)
        if video:
            write_video(runs, out_dir, fps, speed)
    if runs:
        from tankctl.tools.sim.plant.payload import untold

        if untold(next(iter(runs.values())).spec):
            sys.stderr.write("tankctl: note: the controller hears of a scenario.payload change late or never: until "
                             "then the plant carries a payload the model does not, and S's rises include its "
                             "weight's work (no storage verdict)\n")
    unpassive = {k: why for k, why in verdicts(runs).items() if why}
    for (m, b), why in unpassive.items():
        sys.stderr.write(f"tankctl: {m} ({b}) is not passive: {why} (results.md)\n")
    failed = {k: int(r.failed.sum()) for k, r in runs.items() if not r.ok}
    for (m, b), n in failed.items():
        sys.stderr.write(f"tankctl: {m} ({b}): {n} controller steps failed (error status, fallback torque)\n")
    return (3 if failed or diverged or unpassive else 0), runs


def _stability_warnings(spec_name_or_path, methods) -> None:
    """One line per method whose sampled loop is unstable at the hold (tankctl check)."""
    from tankctl.tools.check.stability import quick_warning
    from tankctl.tools.reference import NumericController

    base = load_spec(spec_name_or_path)
    for m, spec in specs_for(base, methods, QUIET).items():
        line = quick_warning(spec, NumericController(spec), backend="numeric")
        if line:
            sys.stderr.write(f"tankctl: {line}\n")


class _Quiet:
    """A stream that drops what is written (a note already given once)."""

    def write(self, text: str) -> int:
        return len(text)


QUIET = _Quiet()


def render_study(runs: dict[tuple[str, str], Run], path: Path) -> Path:
    """A filmstrip of the methods' runs (generated backend where there are both), rendered offscreen."""
    from tankctl.tools.see.render import filmstrip
    from tankctl.tools.see.visuals import robot_mjcf

    by_method = _by_method(runs)
    spec = next(iter(by_method.values())).spec
    mjcf = robot_mjcf(robot_for(spec.robot), sorted({t.frame for t in spec.tasks if t.frame}), spec.name, sys.stdout)
    times = [0.0, 2.1, 2.3, 2.6, spec.scenario.duration_s]
    return filmstrip(by_method, times, mjcf, path)
