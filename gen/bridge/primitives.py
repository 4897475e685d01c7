"""Symbolic robot primitives (CasADi SX Functions) from Pinocchio's own algorithms."""

from __future__ import annotations

import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import casadi as ca

from ..errors import BridgeError
from ..robots import Robot
from .build import build_bridge


@dataclass(frozen=True)
class FramePrimitives:
    """frame(q, v) -> (p [3] in m, world frame; R [3x3] world <- frame;
    J [6 x n] LOCAL_WORLD_ALIGNED, linear rows first; dJ [6 x n] its time variation along v)."""

    name: str
    function: ca.Function


@dataclass(frozen=True)
class Primitives:
    """M(q) [n x n], C(q, v) [n x n] with dM/dt = C + C^T, g(q) [n], and per-frame kinematics.
    With a payload frame, M, C and g take the payload's 10 parameters as their last input
    (mass [kg], com [m] in the frame, inertia about the com [kg m^2]: xx, xy, xz, yy, yz, zz)."""

    n: int
    M: ca.Function
    C: ca.Function
    g: ca.Function
    frames: dict[str, FramePrimitives]
    payload_frame: str | None = None


def robot_primitives(robot: Robot, frames: Sequence[str], build_stream=None,
                     payload_frame: str | None = None) -> Primitives:
    """Run the (cached) bridge on `robot.model`, passed via Pinocchio's own serialization;
    `payload_frame`: the frame a payload is fixed in (its parameters become inputs of M, C, g)."""
    ids = [robot.frame_id(f) for f in frames]
    payload = ["--payload", str(robot.frame_id(payload_frame))] if payload_frame else []
    exe = build_bridge(**({"stream": build_stream} if build_stream else {}))
    with tempfile.TemporaryDirectory(prefix="tankctl-bridge-") as tmp:
        model_file = Path(tmp) / "model.txt"
        model_file.write_text(robot.model.saveToString())
        proc = subprocess.run(
            [str(exe), str(model_file), tmp, *payload, *map(str, ids)], capture_output=True, text=True, check=False
        )
        if proc.returncode != 0:
            raise BridgeError(f"the bridge failed on robot {robot.name!r} (exit {proc.returncode}): {proc.stderr.strip()}")
        load = lambda name: ca.Function.load(str(Path(tmp) / f"{name}.casadi"))  # noqa: E731
        return Primitives(
            n=robot.nv,
            M=load("M"),
            C=load("C"),
            g=load("g"),
            frames={f: FramePrimitives(f, load(f"frame_{k}")) for k, f in enumerate(frames)},
            payload_frame=payload_frame,
        )
