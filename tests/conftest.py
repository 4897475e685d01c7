"""Shared fixtures. The bridge is built once per environment (first test run: ~2-3 min)."""

from __future__ import annotations

import os
import sys

# Offscreen rendering (tests of renders, videos and the viewer still): MuJoCo picks its GL
# backend when first imported, so choose EGL (CPU-only Mesa works) before any test imports it.
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest


def pytest_addoption(parser):
    parser.addoption(
        "--update-generated", action="store_true", default=False,
        help="rewrite generated/NAME/ from the current generator instead of failing on a diff",
    )


def uncaptured(request):
    """A context in which output reaches the terminal: one-time builds show their progress."""
    return request.config.pluginmanager.getplugin("capturemanager").global_and_fixture_disabled()


def pytest_sessionstart(session):
    """With parallel workers (pytest-xdist's -n, the default), build the one-time C++
    executables, the bridge and the C++ peer, side by side on two cores in the controller
    before any worker starts: otherwise the first worker builds the bridge while the others
    wait on its cache lock. Each is a no-op once the cache holds it."""
    config = session.config
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    from concurrent.futures import ThreadPoolExecutor

    from tankctl.bridge.build import build_bridge
    from tankctl.tools.bench.peer.build import build_peer

    with config.pluginmanager.getplugin("capturemanager").global_and_fixture_disabled():
        with ThreadPoolExecutor(max_workers=2) as pool:
            for f in [pool.submit(build, stream=sys.stderr) for build in (build_bridge, build_peer)]:
                f.result()


@pytest.fixture(scope="session")
def bridge(request):
    from tankctl.bridge.build import build_bridge

    with uncaptured(request):
        return build_bridge(stream=sys.stderr)


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


PANDA_LOCK = ["panda_finger_joint1", "panda_finger_joint2"]
