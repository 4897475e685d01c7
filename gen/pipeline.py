"""Spec -> symbolic law -> C -> shared library, timed, with a content-addressed cache."""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from .codegen.emit import GeneratedC, generate_c, write_c
from .errors import TankctlError
from .spec.robot import robot_for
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
    return generate_all([(spec, out_dir)], compile, stream)[0]


def generate_all(jobs: list[tuple[Spec, Path]], compile: bool = True, stream=None) -> list[GenerateResult]:
    """`generate` for several (spec, folder) pairs: the symbolic builds one after the other,
    then the compiles side by side (one compiler process each, a thread waiting on each)."""
    stream = sys.stderr if stream is None else stream  # bound at call time: sys streams may be replaced
    from concurrent.futures import ThreadPoolExecutor

    from tankctl.runtime.compile import compile_shared

    built = []
    for spec, out_dir in jobs:
        stream.write(f"tankctl: building the {spec.method} law for '{spec.name}' symbolically\n")
        gen, symbolic_s, codegen_s = generate_sources(spec)
        built.append((spec, Path(out_dir), tuple(write_c(gen, Path(out_dir))), gen, symbolic_s, codegen_s))
    libs = [None] * len(built)
    if compile:
        names = ", ".join(f"{b[2][0].name} ({b[3].instructions} instructions)" for b in built)
        stream.write(f"tankctl: compiling {names}{' side by side' if len(built) > 1 else ''}\n")
        stream.flush()
        with ThreadPoolExecutor(max_workers=max(1, min(len(built), os.cpu_count() or 1))) as pool:
            libs = list(pool.map(lambda b: compile_shared(b[2][0]), built))
    return [GenerateResult(spec, out, files, lib.path if lib else None, gen.instructions, sym, cg,
                           lib.seconds if lib else 0.0)
            for (spec, out, files, gen, sym, cg), lib in zip(built, libs)]


# TANKCTL_CONTROLLER_OPT: the optimisation level of the cached controllers (default the
# runtime's -O2). The test suite sets -O1: the generated straight-line C compiles in 60 % of
# the time, and GCC keeps IEEE semantics at every level without -ffast-math (no
# reassociation, no contraction under -std=c99), so the results are the -O2 build's bit for
# bit (tests/test_compile_cache.py checks it). `generate` and `bench` always use -O2.
OPT_LEVELS = ("-O0", "-O1", "-O2", "-O3", "-Os")


def cache_opt_flags() -> tuple[str, ...]:
    """() for the default -O2, else the level TANKCTL_CONTROLLER_OPT names."""
    level = os.environ.get("TANKCTL_CONTROLLER_OPT", "").strip()
    if level in ("", "-O2"):
        return ()
    if level not in OPT_LEVELS:
        raise TankctlError(f"TANKCTL_CONTROLLER_OPT {level!r} is not valid; expected one of {', '.join(OPT_LEVELS)}")
    return (level,)


def compiled_controller(spec: Spec, stream=None, flags: tuple[str, ...] = ()):
    """A loaded CompiledController for `spec`; `flags`: extra compiler flags (e.g.
    -DNAME_NO_FAST_PATH), a build of its own in the cache.

    The library is cached by the hash of the generated C itself, so a change anywhere in
    the generator (or the spec) recompiles, and nothing stale is ever reused. In front of
    that cache an index maps `controller_key(spec)` (the generator's own files, the
    controller part of the spec and the robot's model) to the library, so a controller
    already built is loaded without building the law again.
    """
    stream = sys.stderr if stream is None else stream  # bound at call time: sys streams may be replaced
    from tankctl.bridge.build import cache_lock, cache_root
    from tankctl.runtime.compile import compile_shared
    from tankctl.runtime.controller import CompiledController

    root = cache_root() / "controllers"
    flags = (*flags, *cache_opt_flags())
    variant = "" if not flags else "-" + hashlib.sha256(" ".join(flags).encode()).hexdigest()[:8]
    index = root / "index" / (controller_key(spec) + variant)
    if index.is_file():
        lib = root / index.read_text().strip() / f"lib{spec.name}.so"
        if lib.is_file():
            return CompiledController.from_spec(lib, spec)
    gen, _, _ = generate_sources(spec)
    key = hashlib.sha256((gen.c_source + gen.header).encode()).hexdigest()[:20]
    folder = root / f"{spec.name}-{key}{variant}"
    lib = folder / f"lib{spec.name}.so"
    with cache_lock(folder, stream):  # concurrent builders of one controller: one compiles
        if not lib.is_file():
            tmp = folder.with_name(folder.name + f".tmp{os.getpid()}")
            shutil.rmtree(tmp, ignore_errors=True)
            files = write_c(gen, tmp)
            stream.write(f"tankctl: compiling {spec.name} ({spec.method}, {gen.instructions} instructions)\n")
            stream.flush()
            compile_shared(files[0], extra_flags=tuple(flags))
            shutil.rmtree(folder, ignore_errors=True)  # a folder without its library: a build cut short
            os.replace(tmp, folder)
        index.parent.mkdir(parents=True, exist_ok=True)
        tmp_index = index.with_name(index.name + f".tmp{os.getpid()}")
        tmp_index.write_text(folder.name + "\n")
        os.replace(tmp_index, index)
    return CompiledController.from_spec(lib, spec)


@functools.lru_cache(maxsize=1)
def generator_fingerprint() -> str:
    """Hash of every file the generated C depends on: this package without tankctl.tools
    (spec handling, robots and their data, the bridge's source, the laws, the emitter), the
    runtime (its compiler flags), and the casadi and pin versions."""
    import tankctl
    import tankctl.runtime

    h = hashlib.sha256()
    for part in (metadata.version("casadi"), metadata.version("pin"), sys.platform):
        h.update(part.encode() + b"\0")
    for top in (Path(tankctl.__file__).parent, Path(tankctl.runtime.__file__).parent):
        for path in sorted(top.rglob("*")):
            rel = path.relative_to(top)
            if rel.parts[0] in ("tools", "runtime") and top == Path(tankctl.__file__).parent:
                continue  # tools never feed the generator; the runtime is hashed as its own top
            if path.is_file() and "__pycache__" not in rel.parts and path.suffix != ".pyc":
                h.update(str(rel).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def controller_key(spec: Spec) -> str:
    """What the generated C of `spec` is a function of: the generator, the spec without its
    plant section, and the robot's model as Pinocchio holds it (any URDF, MJCF or package
    file it came from, with its locked joints, extra frames and armature)."""
    model = robot_for(spec.robot).model.saveToString()
    h = hashlib.sha256()
    for part in (generator_fingerprint(), spec.controller_sha256, model):
        h.update(part.encode() + b"\0")
    return h.hexdigest()[:24]
