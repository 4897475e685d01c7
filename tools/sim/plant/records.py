"""The plant's compiled MuJoCo model and where the robot's joints sit in it (built by
`model`, `external`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PlantModel:
    model: object  # mujoco.MjModel
    dof: np.ndarray  # (n,) MuJoCo dof index of each joint of q
    qadr: np.ndarray  # (n,) MuJoCo qpos index of each joint of q
    jnt: np.ndarray  # (n,) MuJoCo joint index of each joint of q
    source: str  # "model", "model perturbed +-p % (seed s)" or the MJCF path
