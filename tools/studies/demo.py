"""`tankctl demo`: the paper's Panda study with both backends, the shaped set-point beside
the paper's step, a filmstrip and the side-by-side video."""

from __future__ import annotations

from pathlib import Path

from tankctl.errors import TankctlError

from .simulate import render_study, simulate_all, write_video


def main_demo(out_dir: Path, video: bool = True) -> int:
    """The Panda study of the paper (IV-B): all three methods, both backends, a filmstrip
    and (unless video=False) the side-by-side video."""
    out_dir = Path(out_dir)
    code, runs = simulate_all("panda_paper", "all", "both", None, out_dir, False)
    from .shaping import STUDY as shaping

    shaping.main(out_dir)  # the shaped set-point beside the paper's step
    try:
        path = render_study(runs, out_dir / "panda_filmstrip.png")
        print(f"rendered {path}")
        if video:
            write_video(runs, out_dir)
    except TankctlError as exc:
        print(f"no picture: {exc}")
    return code
