"""Build (once per environment) and run the C++ bridge that exports Pinocchio's algorithms as CasADi.

The executable is cached under the user's cache directory, keyed by the versions of pin
and casadi, the compiler, the bridge's own source and flags and the library folders it
links against (its rpath): a new environment or a new compiler rebuilds, everything else
reuses it.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from importlib import metadata, resources
from pathlib import Path

from ..errors import BridgeError

# From pinocchio's CMake config: without them boost/variant fails with
# "wrong number of template arguments (25 ...)".
DEFINES = (
    "BOOST_MPL_LIMIT_LIST_SIZE=30",
    "BOOST_MPL_LIMIT_VECTOR_SIZE=30",
    "BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
    "BOOST_FUSION_INVOKE_MAX_ARITY=12",
)
# -O1: the SX-templated translation unit needs ~2 min and ~4 GB; -O2 buys nothing here
# (the bridge runs once per robot, in milliseconds).
CXXFLAGS = ("-std=c++17", "-O1", "-w")
MIN_MEMORY_GB = 4.5


@dataclass(frozen=True)
class Toolchain:
    cxx: str
    include_dirs: tuple[Path, ...]
    lib_dirs: tuple[Path, ...]
    libs: tuple[str, ...]


def _dist_path(dist: str, rel: str) -> Path:
    try:
        return Path(str(metadata.distribution(dist).locate_file(rel)))
    except metadata.PackageNotFoundError:
        raise BridgeError(f"the pip package {dist!r} is not installed; `pip install tankctl` installs it") from None


def toolchain() -> Toolchain:
    cxx = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")
    if not cxx or not shutil.which(cxx):
        raise BridgeError(
            "no C++ compiler found (looked for $CXX, g++, c++); install one, e.g. "
            "`apt-get install g++` (Debian/Ubuntu)"
        )
    prefix = _dist_path("pin", "cmeel.prefix")
    casadi_dir = _dist_path("casadi", "casadi")
    includes = (prefix / "include", prefix / "include" / "eigen3", casadi_dir / "include")
    needed = {
        "pinocchio/autodiff/casadi.hpp": ("pin", includes[0]),
        "Eigen/Core": ("cmeel-eigen", includes[1]),
        "casadi/casadi.hpp": ("casadi", includes[2]),
        "boost/serialization/access.hpp": ("cmeel-boost", includes[0]),
    }
    for header, (package, folder) in needed.items():
        if not (folder / header).is_file():
            raise BridgeError(
                f"header {header} not found under {folder}; reinstall the pip package "
                f"{package!r} (`pip install --force-reinstall {package}`)"
            )
    return Toolchain(cxx, includes, (prefix / "lib", casadi_dir), ("casadi", "boost_serialization"))


def compiler_version(cxx: str) -> str:
    out = subprocess.run([cxx, "--version"], capture_output=True, text=True, check=False)
    return out.stdout.splitlines()[0] if out.stdout else cxx


def bridge_source() -> Path:
    return Path(str(resources.files("tankctl") / "bridge" / "bridge.cpp"))


def cache_root() -> Path:
    env = os.environ.get("TANKCTL_CACHE_DIR")
    if env:
        return Path(env)
    import platformdirs

    return Path(platformdirs.user_cache_dir("tankctl"))


def cache_key(*parts: str) -> str:
    """Hash of the pin and casadi versions, the platform and `parts` (compiler, source, flags)."""
    h = hashlib.sha256()
    for part in (metadata.version("pin"), metadata.version("casadi"), sys.platform, *parts):
        h.update(part.encode() + b"\0")
    return h.hexdigest()[:16]


def bridge_key(tc: Toolchain) -> str:
    # the library folders too: the executable finds libcasadi and boost through its rpath into
    # this environment, so a build linked against another (deleted) venv must not be reused
    return cache_key(compiler_version(tc.cxx), bridge_source().read_text(), " ".join(CXXFLAGS + DEFINES),
                     *map(str, tc.lib_dirs))


def bridge_path(tc: Toolchain | None = None) -> Path:
    tc = tc or toolchain()
    return cache_root() / "bridge" / bridge_key(tc) / "tankctl_bridge"


def _available_memory_gb() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 1024**2
    except OSError:
        pass
    return None


def _progress(stop: threading.Event, label: str, stream) -> None:
    start = time.monotonic()
    while not stop.wait(5.0):
        stream.write(f"  {label}: {time.monotonic() - start:5.0f} s elapsed\n")
        stream.flush()


@contextlib.contextmanager
def cache_lock(entry: Path, stream=None):
    """Hold an exclusive lock on one cache entry (a file `entry`.lock beside it) while it is
    built: processes that share the cache (parallel test workers, two CLI runs) build each
    entry once, the later ones wait and then find it built. flock is released by the kernel
    if the holder dies, so a killed build never leaves the cache locked."""
    entry.parent.mkdir(parents=True, exist_ok=True)
    with open(entry.with_name(entry.name + ".lock"), "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if stream is not None:
                stream.write(f"tankctl: waiting for another process building {entry.name}\n")
                stream.flush()
            fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def compile_cached(cmd_for, exe: Path, label: str, announce: str, stream=None) -> float:
    """Run the compiler command `cmd_for(tmp_output)` with progress output every 5 s, then
    move the result to `exe` atomically, under the entry's cache lock (a process that finds
    the entry built by another while it waited compiles nothing and returns 0). Returns the
    seconds it took; raises BridgeError with the command and the compiler's last lines on
    failure."""
    stream = sys.stderr if stream is None else stream  # bound at call time: sys streams may be replaced
    with cache_lock(exe, stream):
        if exe.is_file():
            return 0.0
        return _compile(cmd_for, exe, label, announce, stream)


def _compile(cmd_for, exe: Path, label: str, announce: str, stream) -> float:
    mem = _available_memory_gb()
    if mem is not None and mem < MIN_MEMORY_GB:
        raise BridgeError(
            f"building {label} needs about {MIN_MEMORY_GB} GB of free memory; "
            f"{mem:.1f} GB is available. Close other programs and try again"
        )
    exe.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=exe.parent)) / exe.name
    cmd = cmd_for(tmp)
    stream.write(f"tankctl: {announce}\n")
    stream.flush()
    stop = threading.Event()
    ticker = threading.Thread(target=_progress, args=(stop, f"compiling {label}", stream), daemon=True)
    ticker.start()
    start = time.monotonic()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    finally:
        stop.set()
        ticker.join()
    seconds = time.monotonic() - start
    if proc.returncode != 0:
        shutil.rmtree(tmp.parent, ignore_errors=True)
        tail = "\n".join(proc.stderr.splitlines()[-30:])
        hint = ""
        if proc.returncode < 0 or "Killed" in proc.stderr or "virtual memory" in proc.stderr:
            hint = f"\n(the compiler was killed: probably out of memory; it needs about {MIN_MEMORY_GB} GB)"
        raise BridgeError(f"compiling {label} failed (exit {proc.returncode}):\n$ {' '.join(map(str, cmd))}\n{tail}{hint}")
    os.replace(tmp, exe)
    shutil.rmtree(tmp.parent, ignore_errors=True)
    stream.write(f"tankctl: {label} built in {seconds:.0f} s -> {exe}\n")
    stream.flush()
    return seconds


def build_bridge(force: bool = False, stream=None) -> Path:
    """Compile the bridge if the cache has no build for this environment; return its path."""
    stream = sys.stderr if stream is None else stream  # bound at call time: sys streams may be replaced
    tc = toolchain()
    exe = bridge_path(tc)
    if exe.is_file() and not force:
        return exe

    def cmd_for(out: Path) -> list[str]:
        cmd = [tc.cxx, *CXXFLAGS, *(f"-D{d}" for d in DEFINES)]
        cmd += [f"-I{p}" for p in tc.include_dirs]
        cmd += [str(bridge_source()), "-o", str(out)]
        cmd += [f"-L{p}" for p in tc.lib_dirs] + [f"-l{lib}" for lib in tc.libs]
        return cmd + [f"-Wl,-rpath,{p}" for p in tc.lib_dirs]

    compile_cached(cmd_for, exe, "the bridge", "building the Pinocchio/CasADi bridge (once per environment; "
                   f"about 2-3 min and {MIN_MEMORY_GB:.0f} GB)", stream)
    return exe
