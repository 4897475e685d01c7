"""`tankctl sweep`: reproducible for a seed, the same on a process pool and on a Dask
cluster (a scheduler and a worker that the test starts and stops by their process ids).

Small sweeps (2-3 plants, 0.3 s of the double pendulum (IV-A), whose tank empties in the
first 23 ms): ~10 s each including the workers' start-up.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tankctl.cli import main
from tankctl.errors import TankctlError
from tankctl.spec.load import load_spec
from tankctl.tools.sweep.main import main_sweep
from tankctl.tools.sweep.run import jobs

SPEC, DURATION = "double_pendulum_paper", 0.3


def _records(out: Path) -> list[dict]:
    runs = json.loads((out / "sweep.json").read_text())["runs"]
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in runs]


def test_plants_are_seeded_and_shared_by_the_methods():
    spec = load_spec(SPEC)
    a = jobs(spec, 3, 10.0, ("classical", "proposed"), seed=1)
    b = jobs(spec, 3, 10.0, ("classical", "proposed"), seed=1)
    c = jobs(spec, 3, 10.0, ("classical", "proposed"), seed=2)
    assert [j.plant_seed for j in a] == [j.plant_seed for j in b] != [j.plant_seed for j in c]
    assert [j.plant_seed for j in a[:3]] == [j.plant_seed for j in a[3:]]  # same plants per method
    assert len({j.plant_seed for j in a[:3]}) == 3


def test_sweep_is_reproducible_on_a_process_pool(tmp_path, capsys):
    for name in ("a", "b"):
        assert main(["sweep", SPEC, "--plants", "3", "--perturb", "20", "--method", "all", "--seed", "5",
                     "--workers", "2", "--duration", str(DURATION), "--out", str(tmp_path / name)]) == 0
    a, b = _records(tmp_path / "a"), _records(tmp_path / "b")
    assert a == b and len(a) == 9
    payload = json.loads((tmp_path / "a" / "sweep.json").read_text())
    assert {s["method"] for s in payload["stats"]} == {"classical", "previous", "proposed"}
    # The perturbation matters: the three plants end at different errors.
    assert len({r["final_errors"][0] for r in a if r["method"] == "proposed"}) == 3
    assert (tmp_path / "a" / "sweep.png").stat().st_size > 10_000
    assert "| proposed |" in capsys.readouterr().out  # the table is printed


def test_a_diverging_plant_counts_as_unstable(tmp_path):
    """A torque-rate limit of 200 Nm/s on the pendulum's step at t = 0 makes the loop
    diverge (measured at t = 0.268 s): the sweep records it instead of stopping."""
    assert main_sweep(SPEC, 1, 1.0, "proposed", 0, tmp_path, workers=1, duration=DURATION,
                      plant_overrides={"torque_rate_limit": 200.0}) == 0
    (rec,) = _records(tmp_path)
    assert rec["stable"] is False and rec["completed"] is False
    assert 0.0 < rec["diverged_at_s"] < DURATION
    stats = json.loads((tmp_path / "sweep.json").read_text())["stats"][0]
    assert stats["stable_fraction"] == 0.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


def test_sweep_on_a_dask_cluster_equals_the_pool(tmp_path):
    pytest.importorskip("distributed")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "dask"]  # the `dask` CLI of this interpreter's environment
    scheduler = subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                  "--dashboard-address", ":0"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        worker = subprocess.Popen([*dask, "worker", address, "--nworkers", "1", "--nthreads", "1",
                                   "--dashboard-address", ":0"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        from distributed import Client

        with Client(address, timeout=30) as client:
            client.wait_for_workers(1, timeout=60)
        for name, kw in (("dask", {"scheduler": address}), ("pool", {"workers": 2})):
            assert main_sweep(SPEC, 2, 20.0, "proposed", 3, tmp_path / name, duration=DURATION, **kw) == 0
        assert _records(tmp_path / "dask") == _records(tmp_path / "pool")
        assert "Dask cluster" in json.loads((tmp_path / "dask" / "sweep.json").read_text())["executor"]
    finally:
        for proc in (worker, scheduler):
            if proc is not None:
                _stop(proc)
    assert scheduler.poll() is not None and worker.poll() is not None


def test_bad_sweep_arguments():
    with pytest.raises(TankctlError, match="--plants"):
        jobs(load_spec(SPEC), 0, 10.0, ("proposed",))
    with pytest.raises(TankctlError, match="--perturb"):
        jobs(load_spec(SPEC), 2, 150.0, ("proposed",))
    assert main(["sweep", SPEC, "--scheduler", f"tcp://127.0.0.1:{_free_port()}", "--plants", "1"]) == 2


def test_a_run_too_short_to_settle_gets_a_hint(tmp_path, capsys):
    """--duration just past the last set-point step: no plant comes to rest in time, and the
    table says why instead of a bare "0 %" (the column reads "settled", not "stable")."""
    spec = load_spec(SPEC)
    last = max(st.t_s for st in spec.scenario.steps)
    assert main(["sweep", SPEC, "--plants", "2", "--method", "proposed", "--workers", "1",
                 "--duration", str(last + 0.2), "--out", str(tmp_path)]) == 0
    text = (tmp_path / "sweep.md").read_text()
    assert "| method | settled |" in text and "| proposed | 0% |" in text
    assert "No run of proposed settled: the runs end 0.2 s after the last set-point step" in text


def test_scaling_measurement_runs_both_executors_and_leaves_no_process(capsys):
    """tools/sweep/scaling.py on one plant and one worker: a row per executor, the same
    records in both (it raises otherwise), and no worker process left once it returns."""
    import psutil

    from tankctl.tools.sweep.scaling import markdown, measure

    rows = measure(load_spec(SPEC), 1, 10.0, 1, DURATION)
    assert [(r["executor"], r["workers"], r["speedup"]) for r in rows] == [
        ("dask LocalCluster", 1, 1.0), ("process pool", 1, 1.0)]
    assert all(r["wall_s"] > 0 for r in rows)
    assert "results identical in every row" in markdown(rows, SPEC, 3)
    alive = [c for c in psutil.Process().children(recursive=True) if c.is_running() and c.status() != "zombie"
             and "multiprocessing.resource_tracker" not in " ".join(c.cmdline())]  # Python's own helper, ends with us
    assert not alive, [c.cmdline() for c in alive]


def test_sweep_bags_every_run(tmp_path):
    """--bag: each run of the sweep as a rosbag2 folder in OUT/bags, named by law and plant,
    its joint states the run's own (rosbags reads them back); the records name the bag."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    assert main(["sweep", SPEC, "--plants", "2", "--perturb", "10", "--method", "proposed", "--workers", "2",
                 "--duration", str(DURATION), "--bag", "--out", str(tmp_path)]) == 0
    runs = json.loads((tmp_path / "sweep.json").read_text())["runs"]
    bags = sorted(Path(r["bag"]).name for r in runs)
    assert bags == ["double_pendulum_paper_proposed_plant000_bag", "double_pendulum_paper_proposed_plant001_bag"]
    with AnyReader([tmp_path / "bags" / bags[0]], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        n = sum(1 for c, _, _ in reader.messages() if c.topic == "/joint_states")
    assert n == round(DURATION / load_spec(SPEC).sample_time_s)
