"""Videos of closed-loop runs: the robot (offscreen MuJoCo, its own meshes) beside a live
overlay of the tank energy E_t, the valve alpha and the task errors.

`video_of_runs(runs, mjcf, path)` draws one column per run (label -> tankctl.tools.sim.record.Run,
e.g. the three methods side by side): on top the robot at sample k, below a panel of that
run's E_t [J], alpha [1] and task errors (position [mm], orientation/joint [deg]) over the
whole run with a cursor at t_k, and a readout of the current values. Video frame i shows
simulated time t = i * speed / fps (speed 1: real time; 0.25: four times slower).

The panel is drawn once per run with matplotlib; per frame only the cursor and the readout
are drawn (numpy, Pillow), so the cost is the MuJoCo render plus the encoder.

Encoder: PyAV (a dependency; its wheels carry FFmpeg's libx264), H.264 MP4, yuv420p.
Without PyAV the same frames go to an animated GIF (Pillow) and the caller is told.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tankctl.errors import TankctlError

PANEL_H = 330  # [px] height of the overlay panel under each render
HEADER_H = 40  # [px] readout band (two lines) above each render


@dataclass(frozen=True)
class VideoResult:
    path: Path
    frames: int
    fps: float
    render_s: float  # wall time of the MuJoCo renders [s]
    encode_s: float  # wall time of the overlay composition and the encoder [s]
    bytes: int
    encoder: str  # "h264 (PyAV)" or "gif (Pillow)"

    def summary(self) -> str:
        return (f"video {self.path.name}: {self.frames} frames at {self.fps:g} fps, {self.encoder}, "
                f"{self.bytes / 1e6:.2f} MB, render {self.render_s:.1f} s, overlay+encode {self.encode_s:.1f} s")


def frame_times(duration_s: float, fps: float, speed: float) -> np.ndarray:
    """Simulated time [s] shown by each video frame: t_i = i * speed / fps <= duration."""
    if not (fps > 0 and speed > 0 and math.isfinite(fps) and math.isfinite(speed)):
        raise TankctlError(f"video fps {fps!r} and speed {speed!r} must be positive numbers")
    return np.arange(int(math.floor(duration_s * fps / speed + 1e-9)) + 1) * speed / fps


def _errors(r) -> tuple[np.ndarray, list[str]]:
    """(N, ntasks) task error magnitudes in display units, and their labels."""
    cols, labels = [], []
    for k, task in enumerate(r.spec.tasks):
        e = r.task_error(k)
        if task.type in ("orientation", "joint"):
            cols.append(np.degrees(e))
            labels.append(f"{task.name} [deg]")
        else:
            cols.append(1e3 * e)
            labels.append(f"{task.name} [mm]")
    return np.column_stack(cols), labels


class _Panel:
    """The static plot of one run and the pixel column of each time (for the cursor)."""

    def __init__(self, r, width: int, title: str):
        from .plots import plt  # matplotlib, Agg backend

        dpi = 100
        fig, axes = plt.subplots(3, 1, figsize=(width / dpi, PANEL_H / dpi), dpi=dpi, sharex=True)
        err, labels = _errors(r)
        self.run, self.err, self.labels = r, err, labels
        axes[0].plot(r.t, r.col("tank_energy"), color="tab:green", lw=1.2)
        axes[0].set_ylabel("E_t [J]", fontsize=7)
        axes[1].plot(r.t, r.col("alpha"), color="tab:blue", lw=1.2)
        axes[1].set_ylabel("alpha", fontsize=7)
        axes[1].set_ylim(-0.05, 1.05)
        for j, lab in enumerate(labels):
            axes[2].plot(r.t, err[:, j], lw=1.0, label=lab)
        axes[2].set_yscale("symlog", linthresh=1.0)
        axes[2].set_ylabel("|error|", fontsize=7)
        axes[2].legend(fontsize=6, ncol=min(4, len(labels)), loc="upper right", frameon=False)
        axes[2].set_xlabel("t [s]", fontsize=7)
        for ax in axes:
            ax.tick_params(labelsize=6)
            ax.grid(alpha=0.3)
            for t_s in r.setpoint_times:
                ax.axvline(t_s, color="k", ls=":", lw=0.8)
        axes[0].set_title(title, fontsize=8)
        fig.tight_layout(pad=0.4)
        fig.canvas.draw()
        self.image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        h = self.image.shape[0]
        x0 = axes[0].transData.transform((r.t[0], 0.0))[0]
        x1 = axes[0].transData.transform((r.t[-1], 0.0))[0]
        self._x = (x0, x1, r.t[0], r.t[-1])
        tops = [h - ax.get_window_extent().y1 for ax in axes]
        bottoms = [h - ax.get_window_extent().y0 for ax in axes]
        self._spans = [(int(a), int(b)) for a, b in zip(tops, bottoms)]
        plt.close(fig)

    def readout(self, k: int) -> str:
        """Two lines: time, E_t and alpha at sample k; the task errors."""
        r = self.run
        errs = "  ".join(f"{lab} {self.err[k, j]:.3g}" for j, lab in enumerate(self.labels))
        tank = f"E_t = {r.col('tank_energy')[k]:.3g} J" if r.spec.tank is not None else "no tank"
        return (f"t = {r.t[k]:.2f} s   {tank}   alpha = {r.col('alpha')[k]:.2f}\n"
                f"|e|: {errs}")

    def at(self, t: float) -> np.ndarray:
        x0, x1, t0, t1 = self._x
        col = int(round(x0 + (x1 - x0) * (t - t0) / max(t1 - t0, 1e-12)))
        img = self.image.copy()
        for a, b in self._spans:
            img[a:b, max(col - 1, 0):col + 1] = (220, 30, 30)
        return img


def font(size: int):
    """Pillow's bundled scalable font at `size` px (its bitmap font before Pillow 10.1)."""
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:
        return ImageFont.load_default()


def _header(text: str, width: int) -> np.ndarray:
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (width, HEADER_H), (255, 255, 255))
    ImageDraw.Draw(img).multiline_text((6, 4), text, fill=(20, 20, 20), font=font(13), spacing=3)
    return np.asarray(img)


class _Writer:
    def __init__(self, path: Path, fps: float, size: tuple[int, int], prefer: str = "mp4"):
        self.fps, self.size = fps, size
        self._frames: list = []
        self.av = None
        if prefer == "mp4":
            try:
                import av
            except ImportError:
                av = None
            self.av = av
        if self.av is not None:
            from fractions import Fraction

            self.path = path.with_suffix(".mp4")
            self.container = self.av.open(str(self.path), mode="w")
            self.stream = self.container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
            self.stream.width, self.stream.height = size
            self.stream.pix_fmt = "yuv420p"
            self.stream.options = {"crf": "23", "preset": "veryfast"}
            self.encoder = "h264 (PyAV)"
        else:
            self.path = path.with_suffix(".gif")
            self.encoder = "gif (Pillow)"

    def add(self, img: np.ndarray) -> None:
        if self.av is not None:
            frame = self.av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            for packet in self.stream.encode(frame):
                self.container.mux(packet)
        else:
            from PIL import Image

            self._frames.append(Image.fromarray(img).quantize(colors=128))

    def close(self) -> None:
        if self.av is not None:
            for packet in self.stream.encode():
                self.container.mux(packet)
            self.container.close()
        elif self._frames:
            self._frames[0].save(self.path, save_all=True, append_images=self._frames[1:],
                                 duration=int(round(1000 / self.fps)), loop=0)


REMOVED_ALPHA = 0.15  # a removed scene element, still drawn faintly


def video_of_runs(runs: dict, mjcf: str, path: Path, fps: float = 25.0, speed: float = 1.0, width: int = 480,
                  height: int = 360, encoder: str = "mp4", shadows: bool = False, progress: bool = True,
                  poster_s: float | None = None, removals: tuple = ()) -> VideoResult:
    """Write the video of the module docstring (MP4, or GIF with encoder="gif" or without
    PyAV) and return what was written and how long it took. Shadows are off by default: they
    make each CPU-rendered frame ~4x slower. With `poster_s`, the frame nearest that simulated
    time [s] is also saved as a PNG beside the video (`<name>.png`). `removals`: (geom name,
    t_s) pairs: that geom is drawn faded from t_s on (a scene's table after its removal)."""
    from .plots import LABELS
    from .render import Offscreen

    if encoder not in ("mp4", "gif"):
        raise TankctlError(f"unknown video encoder {encoder!r}; valid encoders are: mp4, gif")
    width, height = width - width % 2, height - height % 2  # yuv420p needs even sizes
    first = next(iter(runs.values()))
    times = frame_times(float(first.t[-1]), fps, speed)
    panels = {lab: _Panel(r, width, f"{r.spec.name}: {LABELS.get(lab, lab)}") for lab, r in runs.items()}
    view = Offscreen(mjcf, width, height, shadows=shadows, antialias=False)  # many frames: the faster buffer
    writer = _Writer(Path(path), fps, (width * len(runs), HEADER_H + height + PANEL_H), encoder)
    poster_i = None if poster_s is None else int(np.argmin(np.abs(times - poster_s)))
    import mujoco

    faded = [(mujoco.mj_name2id(view.model, mujoco.mjtObj.mjOBJ_GEOM, name), t_s) for name, t_s in removals]
    alpha = {g: float(view.model.geom_rgba[g, 3]) for g, _ in faded if g >= 0}
    render_s = encode_s = 0.0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(times), desc=f"video {writer.path.name}", unit="frame", leave=False, mininterval=0.5)
    try:
        for i, t in enumerate(times):
            for g, t_s in faded:
                if g >= 0:
                    view.model.geom_rgba[g, 3] = REMOVED_ALPHA if t >= t_s else alpha[g]
            columns = []
            for lab, r in runs.items():
                k = min(int(round(t / r.spec.sample_time_s)), len(r.t) - 1)
                w0 = time.perf_counter()
                robot = view.image(r.q[k])
                w1 = time.perf_counter()
                columns.append(np.vstack([_header(panels[lab].readout(k), width), robot, panels[lab].at(r.t[k])]))
                render_s += w1 - w0
                encode_s += time.perf_counter() - w1
            w1 = time.perf_counter()
            writer.add(np.hstack(columns))
            if i == poster_i:
                from PIL import Image

                Image.fromarray(np.hstack(columns)).save(Path(path).with_suffix(".png"))
            encode_s += time.perf_counter() - w1
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        w1 = time.perf_counter()
        writer.close()
        view.close()
        encode_s += time.perf_counter() - w1
    return VideoResult(writer.path, len(times), fps, render_s, encode_s, writer.path.stat().st_size, writer.encoder)
