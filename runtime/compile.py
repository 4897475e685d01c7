"""Compile generated C into a shared library with the system C compiler."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from tankctl.errors import CompileError

# -O2: -O3 measured no faster on the generated straight-line code, and compiles slower.
CFLAGS = ("-O2", "-fPIC", "-std=c99", "-Wall", "-Wno-unused-variable", "-Wno-unused-parameter")


@dataclass(frozen=True)
class CompiledLibrary:
    path: Path
    seconds: float
    command: tuple[str, ...]


def c_compiler() -> str:
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if not cc or not shutil.which(cc):
        raise CompileError("no C compiler found (looked for $CC, gcc, cc); install one, e.g. `apt-get install gcc`")
    return cc


def compile_shared(c_file: Path, out: Path | None = None, extra_flags: tuple[str, ...] = ()) -> CompiledLibrary:
    """`cc -O2 -shared c_file -o lib<name>.so -lm`; compiler errors are raised with the command."""
    c_file = Path(c_file)
    out = Path(out) if out else c_file.with_name(f"lib{c_file.stem}.so")
    cmd = (c_compiler(), *CFLAGS, *extra_flags, "-shared", str(c_file), "-o", str(out), "-lm")
    start = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    seconds = time.monotonic() - start
    if proc.returncode != 0:
        raise CompileError(f"compiling {c_file.name} failed (exit {proc.returncode}):\n$ {' '.join(cmd)}\n{proc.stderr.strip()}")
    return CompiledLibrary(out, seconds, cmd)
