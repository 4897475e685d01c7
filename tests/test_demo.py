"""The main job end to end: `tankctl demo` (without the video, which test_video covers)."""

from __future__ import annotations

import re

from tankctl.cli import main


def test_demo_writes_figures_table_filmstrip_and_agreement(bridge, tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--no-video"]) == 0
    for name in ("results.md", "fig8_storage.png", "fig9_errors.png", "panda_filmstrip.png"):
        assert (out / name).is_file(), name
    text = capsys.readouterr().out
    diffs = [float(x) for x in re.findall(r"max \|q_generated - q_numeric\| = (\S+) rad", text)]
    assert len(diffs) == 3 and max(diffs) < 1e-12  # the two backends agree over the 8 s runs
