"""The bridge is built once per environment: a second process reuses the cached build."""

from __future__ import annotations

import os
import subprocess
import sys

from tankctl.bridge.build import bridge_path


def test_second_process_uses_cache_without_rebuilding(bridge):
    before = os.stat(bridge).st_mtime_ns
    code = (
        "from tankctl.robots import load_robot\n"
        "from tankctl.bridge.primitives import robot_primitives\n"
        "r = load_robot('panda', ['panda_finger_joint1', 'panda_finger_joint2'])\n"
        "p = robot_primitives(r, ['panda_hand_tcp'])\n"
        "print(p.M.n_instructions() > 0, p.n)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=os.environ)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["True", "7"]
    assert "building the Pinocchio/CasADi bridge" not in proc.stderr
    assert os.stat(bridge).st_mtime_ns == before
    assert bridge_path() == bridge


def test_cache_key_changes_with_versions(monkeypatch, bridge):
    """The key covers pin's and casadi's versions: another version means another build."""
    from importlib import metadata

    from tankctl.bridge import build

    real = metadata.version
    monkeypatch.setattr(build.metadata, "version", lambda d: "0.0.0-other" if d == "casadi" else real(d))
    assert build.bridge_path() != bridge


def test_missing_compiler_says_what_to_install(monkeypatch):
    import pytest

    from tankctl.bridge import build
    from tankctl.errors import BridgeError

    monkeypatch.setenv("CXX", "/nonexistent/g++")
    with pytest.raises(BridgeError, match=r"no C\+\+ compiler found .*apt-get install g\+\+"):
        build.toolchain()


def test_missing_headers_say_which_package(monkeypatch, tmp_path):
    import pytest

    from tankctl.bridge import build
    from tankctl.errors import BridgeError

    monkeypatch.setattr(build, "_dist_path", lambda dist, rel: tmp_path / dist / rel)
    with pytest.raises(BridgeError, match=r"header pinocchio/autodiff/casadi.hpp not found .*reinstall the pip package 'pin'"):
        build.toolchain()


def test_low_memory_refuses_to_start_the_build(monkeypatch, tmp_path):
    import pytest

    from tankctl.bridge import build
    from tankctl.errors import BridgeError

    monkeypatch.setenv("TANKCTL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(build, "_available_memory_gb", lambda: 1.2)
    with pytest.raises(BridgeError, match=r"needs about 4.5 GB of free memory; 1.2 GB is available"):
        build.build_bridge()


def test_cache_key_changes_with_the_environment_it_links_against(monkeypatch, bridge):
    """The bridge reaches libcasadi and boost through an rpath into its environment: a build
    from another venv (same versions, other folders) is another entry, not a reuse that fails
    with "libcasadi.so: cannot open shared object file" once that venv is gone."""
    import dataclasses
    from pathlib import Path

    from tankctl.bridge import build

    real = build.toolchain()
    other = dataclasses.replace(real, lib_dirs=tuple(Path("/elsewhere") / p.name for p in real.lib_dirs))
    assert build.bridge_path(other) != build.bridge_path(real) == bridge
