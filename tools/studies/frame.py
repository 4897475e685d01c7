"""One shape for every study: runs, then tables, then figures, all into one folder.

A study is three functions: `runs(progress)` does the simulations (the slow part; one
progress bar on `progress`, default stderr), `tables(runs)` returns {file name: markdown},
`figures(runs, out_dir)` saves its plots and returns their paths. `Study.main` writes and
prints the tables, saves the figures and says where; `cli` is the `python -m` entry.
A new study is a module in tankctl.tools.studies that builds one `Study` (see settle.py).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable


@dataclass(frozen=True)
class Study:
    name: str  # folder under out/ by default, and the progress bar's label
    runs: Callable[..., Any]  # runs(progress=None) -> whatever tables and figures read
    tables: Callable[[Any], dict[str, str]]  # {file name: markdown text, written as is}
    figures: Callable[[Any, Path], list[Path]]

    def main(self, out_dir: Path | None = None, stream=None) -> int:
        """Run, write `tables` and `figures` into out_dir (default out/<name>), print them."""
        stream = sys.stdout if stream is None else stream
        out_dir = Path(out_dir if out_dir is not None else Path("out") / self.name)
        out_dir.mkdir(parents=True, exist_ok=True)
        results = self.runs()
        for file_name, text in self.tables(results).items():
            (out_dir / file_name).write_text(text)
            stream.write(text if text.endswith("\n") else text + "\n")
        for path in self.figures(results, out_dir):
            stream.write(f"wrote {path}\n")
        stream.flush()
        return 0

    def cli(self, argv: list[str] | None = None) -> int:
        """`python -m tankctl.tools.studies.<name> [OUT_DIR]`."""
        argv = sys.argv[1:] if argv is None else argv
        return self.main(Path(argv[0]) if argv else None)


def progress_bar(items, label: str, progress=None, unit: str = "run"):
    """`items` with a tqdm bar on `progress` (default stderr): every study's progress output."""
    from tqdm import tqdm

    return tqdm(items, desc=label, unit=unit, file=progress or sys.stderr)


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display needed): see/plots' own."""
    from tankctl.tools.see.plots import plt

    return plt


def save(fig, path: Path, dpi: int = 130) -> Path:
    """Save `fig` to `path` (its folder made), close it, return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
    return path
