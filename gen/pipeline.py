"""Spec -> symbolic law -> C -> shared library, timed, with a content-addressed cache."""

from __future__ import annotations

import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .codegen.emit import GeneratedC, generate_c, write_c
from .spec.load import robot_for
from .spec.model import Spec
from .symbolic.laws import build_law


@dataclass(frozen=True)
class GenerateResult:
    spec: Spec
    out_dir: Path
    files: tuple[Path, ...]
    library: Path | None
    instructions: int
    symbolic_s: float  # primitives (bridge) + symbolic law
    codegen_s: float  # C emission
    compile_s: float  # system compiler


def generate_sources(spec: Spec) -> tuple[GeneratedC, float, float]:
    """The generated C for a spec, and the seconds spent on the symbolic build and on emission."""
    t0 = time.monotonic()
    robot = robot_for(spec.robot)
    law = build_law(spec, robot, prefix=f"{spec.name}_kernel_")
    t1 = time.monotonic()
    gen = generate_c(spec, law, robot.nv)
    return gen, t1 - t0, time.monotonic() - t1


def generate(spec: Spec, out_dir: Path, compile: bool = True, stream=None) -> GenerateResult:
    """Write `out_dir/NAME.c` and `NAME.h` and (optionally) compile `out_dir/libNAME.so`."""
    stream = sys.stderr if stream is None else stream  # bound at call time: sys streams may be replaced
    from tankctl.runtime.compile import compile_shared

    stream.write(f"tankctl: building the {spec.method} law for '{spec.name}' symbolically\n")
    gen, symbolic_s, codegen_s = generate_sources(spec)
    files = tuple(write_c(gen, Path(out_dir)))
    library, compile_s = None, 0.0
    if compile:
        stream.write(f"tankctl: compiling {files[0].name} ({gen.instructions} instructions)\n")
        stream.flush()
        lib = compile_shared(files[0])
        library, compile_s = lib.path, lib.seconds
    return GenerateResult(spec, Path(out_dir), files, library, gen.instructions, symbolic_s, codegen_s, compile_s)


def compiled_controller(spec: Spec, stream=None):
    """A loaded CompiledController for `spec`.

    The library is cached by the hash of the generated C itself, so a change anywhere in
    the generator (or the spec) recompiles, and nothing stale is ever reused.
    """
    stream = sys.stderr if stream is None else stream  # bound at call time: sys streams may be replaced
    import hashlib

    from tankctl.bridge.build import cache_root
    from tankctl.runtime.compile import compile_shared
    from tankctl.runtime.controller import CompiledController

    gen, _, _ = generate_sources(spec)
    key = hashlib.sha256((gen.c_source + gen.header).encode()).hexdigest()[:20]
    folder = cache_root() / "controllers" / f"{spec.name}-{key}"
    lib = folder / f"lib{spec.name}.so"
    if not lib.is_file():
        tmp = folder.with_name(folder.name + f".tmp{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        files = write_c(gen, tmp)
        stream.write(f"tankctl: compiling {spec.name} ({spec.method}, {gen.instructions} instructions)\n")
        stream.flush()
        compile_shared(files[0])
        shutil.rmtree(folder, ignore_errors=True)
        os.replace(tmp, folder)
    return CompiledController.from_spec(lib, spec)
