"""The generated controller builds with users' tools: CMake add_subdirectory and pkg-config."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _tool(name: str) -> str:
    """Prefer the venv's copy (the test extra installs cmake and pkgconf from PyPI)."""
    path = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])
    found = shutil.which(name, path=path)
    if not found:
        pytest.fail(f"{name} not found; `pip install -e '.[test]'` installs it")
    return found


def _run(cmd, **kw):
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert proc.returncode == 0, f"$ {' '.join(map(str, cmd))}\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def test_cmake_robot_stack_example_builds_and_runs(tmp_path):
    cmake = _tool("cmake")
    src = REPO / "tools" / "examples" / "robot_stack"
    build = tmp_path / "build"
    _run([cmake, "-S", src, "-B", build, "-DCMAKE_BUILD_TYPE=Release"])
    _run([cmake, "--build", build, "-j", "2"])
    out = _run([build / "robot_stack", "500"])
    values = dict(line.split() for line in out.splitlines())
    assert values["ticks"] == "500" and values["errors"] == "0" and values["warnings"] == "0"
    assert 0 < float(values["max_abs_tau"]) < 200  # holding the Panda against gravity: tens of Nm
    assert float(values["tank_energy"]) >= 1.0  # never below E_min


def test_pkg_config_links_the_controller(tmp_path, bridge):
    from tankctl.pipeline import generate
    from tankctl.spec.load import load_spec

    spec = load_spec("double_pendulum_paper")
    out = tmp_path / spec.name
    generate(spec, out, compile=True)
    # The command line documented in the .pc file itself, run from the folder above `out`
    # with the documented relative path; the binary must then run from any other folder.
    documented = next(line[2:] for line in (out / f"{spec.name}.pc").read_text().splitlines()
                      if "pkg-config --cflags --libs" in line)
    command = documented.replace("path/to/generated/", "").replace("pkg-config", shlex.quote(_tool("pkgconf")))
    flags = subprocess.run(["bash", "-c", command], cwd=tmp_path, capture_output=True, text=True,
                           check=True).stdout.split()
    loop = Path(str(resources.files("tankctl.tools") / "examples" / "control_loop.c"))
    exe = tmp_path / "loop"
    _run(["gcc", "-O2", f"-DCTRL_NAME={spec.name}", f"-DCTRL_PREFIX={spec.name.upper()}",
          f'-DCTRL_HEADER="{spec.name}.h"', str(loop), "-o", str(exe), *flags], cwd=tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    result = _run([exe, *map(repr, spec.q0.tolist()), "100"], cwd=elsewhere)
    assert "failures 0" in result
