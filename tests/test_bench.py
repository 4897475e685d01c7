"""`tankctl bench` runs end to end and writes the documented JSON keys (no timing asserts:
speed is reported by the benchmark, never enforced by a test)."""

from __future__ import annotations

import json
import subprocess
import sys

KEYS = ["c_step_median_us", "c_step_p99_us", "c_step_general_median_us", "python_step_median_us", "numeric_step_median_us",
        "peer_cpp_step_median_us", "build_s", "compile_s", "instructions", "closed_loop_per_s",
        "closed_loop_python_per_s", "mj_step_alone_per_s"]


def test_bench_writes_table_and_json(tmp_path, bridge):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "tankctl.cli", "bench", "double_pendulum_paper", "--calls", "2000",
                           "--json", str(out)], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "(a) generated C, C loop" in proc.stdout and "(d) C++ peer" in proc.stdout
    assert "(h) closed loop in MuJoCo" in proc.stdout
    res = json.loads(out.read_text())
    for key in KEYS:
        assert isinstance(res[key], (int, float)) and res[key] > 0, key
    assert res["peer_max_rel_diff"] < 1e-9
    assert res["machine"]["cores"] >= 1
