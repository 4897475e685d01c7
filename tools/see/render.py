"""Offscreen pictures of a closed-loop run (MuJoCo's renderer on EGL, CPU-only Mesa works).

The robot is drawn with the MJCF's visual geoms (its own meshes with tankctl.tools.see.visuals,
else capsules), plus a floor and lights added here;
the dynamics model is untouched (visual elements have no mass and no contacts).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from tankctl.errors import TankctlError


def scene_xml(mjcf: str, antialias: bool = True) -> str:
    """`mjcf` with the floor, lights and sky of every tankctl picture (visual only);
    without `antialias` the offscreen buffer is not multisampled (MuJoCo's default is 4
    samples): a third less time per frame on CPU Mesa, edges barely rougher at video size."""
    root = ET.fromstring(mjcf)
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "headlight", ambient="0.35 0.35 0.35", diffuse="0.5 0.5 0.5")
    ET.SubElement(visual, "global", offwidth="1280", offheight="960")
    if not antialias:
        ET.SubElement(visual, "quality", offsamples="0")
    assets = ET.SubElement(root, "asset")
    ET.SubElement(assets, "texture", name="grid", type="2d", builtin="checker", width="512", height="512",
                  rgb1="0.92 0.92 0.92", rgb2="0.82 0.82 0.85")
    ET.SubElement(assets, "material", name="grid", texture="grid", texrepeat="20 20")
    ET.SubElement(assets, "texture", type="skybox", builtin="gradient", rgb1="1 1 1", rgb2="0.78 0.84 0.92",
                  width="256", height="256")
    world = root.find("worldbody")
    ET.SubElement(world, "light", pos="1 -1 2.5", dir="-0.4 0.4 -1", diffuse="0.6 0.6 0.6")
    ET.SubElement(world, "geom", name="tk_floor", type="plane", size="5 5 0.01", material="grid", contype="0", conaffinity="0")
    return ET.tostring(root, encoding="unicode")


def _renderer(mjcf: str, width: int, height: int, antialias: bool = True):
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    model = mujoco.MjModel.from_xml_string(scene_xml(mjcf, antialias))
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as exc:  # no GL context: say what would make it work
        raise TankctlError(
            f"offscreen rendering is unavailable ({type(exc).__name__}: {exc}); it needs EGL "
            "(Debian: libegl-mesa0 libgl1-mesa-dri) or OSMesa with MUJOCO_GL=osmesa"
        ) from None
    return mujoco, model, renderer


def frame_camera(mujoco, model, data, cam, lookat=None, distance: float | None = None) -> None:
    """Point the free camera `cam` at the robot's bodies, sites and drawn geometry in `data`
    (after kinematics), far enough to see them all; hide the floor for a robot hanging below
    its base. Geoms count by their bounding boxes (a head mesh reaches above its body's
    origin); planes (the floor) do not count."""
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "tk_floor")
    drawn = [g for g in range(model.ngeom) if g != floor and model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE]
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    box = model.geom_aabb[drawn]  # per geom: centre and half sizes in its own frame
    local = box[:, None, :3] + signs[None] * box[:, None, 3:]  # the 8 corners
    corners = np.einsum("gij,gkj->gki", data.geom_xmat[drawn].reshape(-1, 3, 3), local) + data.geom_xpos[drawn][:, None]
    pts = np.vstack([data.xpos, data.site_xpos, corners.reshape(-1, 3)])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    cam.lookat[:] = centre if lookat is None else lookat
    cam.distance = distance if distance is not None else max(0.6, 2.4 * radius + 0.4)
    if np.vstack([data.xpos, data.site_xpos])[:, 2].min() < -0.01 and floor >= 0:  # bodies, not meshes, below 0
        model.geom_rgba[floor, 3], model.geom_matid[floor] = 0.0, -1


class Offscreen:
    """One offscreen renderer of an MJCF scene: `image(q)` draws the robot at configuration q.

    The camera looks at `lookat` [m, world] from `distance` [m]; with lookat=None it frames
    the robot's bodies at the first configuration drawn (any robot, not only the Panda).
    """

    def __init__(self, mjcf: str, width: int = 480, height: int = 400, lookat=None, distance: float | None = None,
                 azimuth: float = 100.0, elevation: float = -12.0, shadows: bool = True, antialias: bool = True):
        self.mujoco, self.model, self.renderer = _renderer(mjcf, width, height, antialias)
        # Shadows read well but cost ~4x per frame on CPU Mesa (0.29 vs 0.08 s at 480 x 360).
        self.renderer.scene.flags[self.mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self.data = self.mujoco.MjData(self.model)
        self.cam = self.mujoco.MjvCamera()
        self.cam.azimuth, self.cam.elevation = azimuth, elevation
        self._lookat, self._distance = lookat, distance
        self._framed = False

    def _frame(self) -> None:
        frame_camera(self.mujoco, self.model, self.data, self.cam, self._lookat, self._distance)
        self._framed = True

    def image(self, q, decorate=None) -> np.ndarray:
        """RGB image (height x width x 3, uint8) of the robot at q; `decorate(scene)` may add
        geoms (arrows, markers) to the MjvScene before it is drawn."""
        self.data.qpos[:] = q
        self.mujoco.mj_forward(self.model, self.data)
        if not self._framed:
            self._frame()
        self.renderer.update_scene(self.data, camera=self.cam)
        if decorate is not None:
            decorate(self.renderer.scene)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


def render_frames(mjcf: str, qs: np.ndarray, width: int = 480, height: int = 400,
                  lookat=(0.3, 0.0, 0.4), distance: float = 1.45, azimuth: float = 100.0,
                  elevation: float = -12.0) -> list[np.ndarray]:
    """RGB images (height x width x 3, uint8) of the robot at each configuration in qs."""
    view = Offscreen(mjcf, width, height, lookat, distance, azimuth, elevation)
    frames = [view.image(q) for q in qs]
    view.close()
    return frames


def filmstrip(runs: dict, times_s, mjcf: str, path: Path) -> Path:
    """One row per run (label -> Run), one column per time: a PNG with captions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(runs), len(times_s), figsize=(2.6 * len(times_s), 2.4 * len(runs)), squeeze=False)
    for r, (label, run) in enumerate(runs.items()):
        ks = [int(np.argmin(np.abs(run.t - t))) for t in times_s]
        for c, img in enumerate(render_frames(mjcf, run.q[ks])):
            ax = axes[r][c]
            ax.imshow(img)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"t = {times_s[c]:.2f} s", fontsize=10)
            if c == 0:
                ax.set_ylabel(label, fontsize=10)
    fig.suptitle("Panda, paper study IV-B in MuJoCo (set-points step at t = 2 s)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
