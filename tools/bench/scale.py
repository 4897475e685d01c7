"""`tankctl bench --scale`: how step and build times grow with n and with the number of tasks.

Each case is a proposed-law spec built here (so the sweep needs no files): robots of
2, 6, 7 and 15 DoF, and the 7-DoF Panda with 3, 4 (the paper's) and 7 tasks.
"""

from __future__ import annotations

import yaml

from tankctl.spec.load import parse_spec, resolve_spec_path
from tankctl.spec.model import Spec

TANK = {"E0": 2.0, "E_min": 1.0, "E_max": 5.0, "delta_alpha": 0.05}
PANDA = {"name": "panda", "lock": ["panda_finger_joint1", "panda_finger_joint2"]}
PANDA_Q0 = [0.2, -0.3, 0.4, -1.8, 0.1, 1.6, 0.8]


def _position(name: str, frame: str, axes=None) -> dict:
    task = {"name": name, "type": "position", "frame": frame, "K": 300, "D": 35, "saturation": 15}
    return task | ({"axes": {"select": axes}} if axes else {})


def _orientation(name: str, frame: str) -> dict:
    return {"name": name, "type": "orientation", "frame": frame, "K": 50, "D": 8, "saturation": 10}


def _joint(joint: str) -> dict:
    return {"name": f"j_{joint}", "type": "joint", "joint": joint, "K": 50, "D": 5}


def _spec(name: str, robot: dict, q0: list[float], tasks: list[dict]) -> dict:
    return {"name": name, "robot": robot, "method": "proposed", "sample_time": 0.001, "q0": q0,
            "tank": TANK, "tasks": tasks}


def _shipped(name: str) -> dict:
    return yaml.safe_load(resolve_spec_path(name).read_text())


def scale_cases() -> list[tuple[str, dict]]:
    """(label, raw spec) for each case of the sweep."""
    baxter_arm = [0.3, -0.5, 0.2, 1.2, 0.1, 0.8, 0.2]
    baxter_lock = ["l_gripper_l_finger_joint", "l_gripper_r_finger_joint",
                   "r_gripper_l_finger_joint", "r_gripper_r_finger_joint"]
    return [
        ("double pendulum, n=2, 2 tasks", _shipped("double_pendulum_paper")),
        ("ur5, n=6, 2 tasks", _spec("scale_ur5", {"name": "ur5"}, [0.3, -1.2, 1.5, -1.0, -1.4, 0.2],
                                    [_position("p", "tool0"), _orientation("r", "tool0")])),
        ("panda, n=7, 3 tasks", _spec("scale_panda3", PANDA, PANDA_Q0,
                                      [_position("p", "panda_hand_tcp"), _orientation("r", "panda_hand_tcp"),
                                       _joint("panda_joint1")])),
        ("panda, n=7, 4 tasks (paper)", _shipped("panda_paper")),
        ("panda, n=7, 7 tasks", _spec("scale_panda7", PANDA, PANDA_Q0,
                                      [_position(f"p{a}", "panda_hand_tcp", [a]) for a in "xyz"]
                                      + [_joint(f"panda_joint{i}") for i in (1, 5, 6, 7)])),
        ("baxter, n=15, 7 tasks", _spec("scale_baxter", {"name": "baxter", "lock": baxter_lock},
                                        [0.1] + baxter_arm + [-baxter_arm[0]] + baxter_arm[1:],
                                        [_position("lp", "left_gripper"), _orientation("lr", "left_gripper"),
                                         _position("rp", "right_gripper"), _orientation("rr", "right_gripper"),
                                         _joint("head_pan"), _joint("left_s0"), _joint("right_s0")])),
    ]


def scale_specs() -> list[tuple[str, Spec]]:
    return [(label, parse_spec(raw, source=label)) for label, raw in scale_cases()]


def run_scale(calls: int, progress) -> list[dict]:
    from tankctl.pipeline import compiled_controller, generate_sources

    from .harness import build_timings, c_loop, sample_inputs

    rows = []
    import tempfile
    from pathlib import Path

    for label, spec in scale_specs():
        progress(f"scale: {label}")
        build = build_timings(spec)
        ctrl = compiled_controller(spec)
        gen, _, _ = generate_sources(spec)
        with tempfile.TemporaryDirectory(prefix="tankctl-scale-") as tmp:
            c = c_loop(spec, gen, sample_inputs(spec, ctrl), calls, Path(tmp))
        rows.append({"case": label, "n": spec.n, "tasks": len(spec.tasks), "instructions": build["instructions"],
                     "c_step_median_us": c["median_us"], "c_step_p99_us": c["p99_us"],
                     "build_s": build["build_s"], "compile_s": build["compile_s"],
                     "spec_to_library_s": build["total_s"]})
    return rows


def scale_table(rows: list[dict]) -> str:
    head = "| case | n | tasks | instructions | C step median / p99 [µs] | symbolic + C [s] | compile [s] | spec -> library [s] |"
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['n']} | {r['tasks']} | {r['instructions']} | "
                     f"{r['c_step_median_us']:.2f} / {r['c_step_p99_us']:.2f} | {r['build_s']:.2f} | "
                     f"{r['compile_s']:.2f} | {r['spec_to_library_s']:.2f} |")
    return "\n".join(lines)
