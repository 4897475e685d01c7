"""The CLI side of bags: `simulate --bag` (write_bags) and `tankctl replay` (main_replay)."""

from __future__ import annotations

import sys
from pathlib import Path

from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec

from .read import parse_joint_map, read_joint_states


def write_bags(runs, out_dir: Path, stream=None) -> list[Path]:
    """One rosbag2 folder per run, `<spec>_<method>_<backend>_bag/` in out_dir; prints each's
    size and write time per second of run."""
    from tankctl.tools.sim.logs import log_stem

    from .foxglove import write_layout
    from .write import write_bag

    stream = stream or sys.stdout
    out = []
    for r in runs:
        path, wall = write_bag(r, Path(out_dir) / f"{log_stem(r)}_bag")
        write_layout(r.spec, path)
        size = sum(f.stat().st_size for f in path.iterdir())
        T = max(float(r.t[-1] - r.t[0]) + r.spec.sample_time_s, 1e-9)
        stream.write(f"wrote {path}: {size / 1e6:.2f} MB ({size / 1e6 / T:.2f} MB per second of run), written in "
                     f"{wall:.2f} s\n")
        out.append(path)
    return out


def main_replay(bag: Path, spec: Spec, topic: str, joint_map: str | None, backend: str, out_dir: Path,
                stream=None) -> int:
    """Exit 0, or 3 if a replayed step returned an error status."""
    from tankctl.outputs import output_dir

    from .replay import replay, write_replay

    stream = stream or sys.stdout
    output_dir(out_dir, "--out")
    rec = read_joint_states(bag, list(robot_for(spec.robot).joint_names), topic, parse_joint_map(joint_map))
    rp = replay(spec, rec, backend)
    text, files = write_replay(rp, out_dir)
    stream.write(text)
    stream.write(f"wrote {', '.join(str(f) for f in files)}\n")
    return 3 if rp.failed.any() else 0
