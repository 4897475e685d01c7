"""Shared fixtures. The bridge is built once per environment (first test run: ~2-3 min)."""

from __future__ import annotations

import os
import sys

# Offscreen rendering (tests of renders, videos and the viewer still): MuJoCo picks its GL
# backend when first imported, so choose EGL (CPU-only Mesa works) before any test imports it.
os.environ.setdefault("MUJOCO_GL", "egl")
# The suite's cached controllers at -O1: 60 % of -O2's compile time, the same results bit for
# bit (tankctl.pipeline.cache_opt_flags; checked in tests/test_compile_cache.py). Inherited by
# the parallel workers and by the CLI subprocesses tests start.
os.environ.setdefault("TANKCTL_CONTROLLER_OPT", "-O1")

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


# The files that take longest (seconds of one worker, cold cache, measured 2026-12-22 with
# --durations: test_limits ~380, test_limits_passivity ~230, test_franka ~225, test_peer ~180;
# warm: test_franka ~200, test_visuals ~70, ...). The suite runs file by file on parallel
# workers (--dist loadfile, --no-loadscope-reorder) in this order, longest first, so that no
# long file starts last and leaves the other cores idle; the rest keep their collected order.
LONGEST_FIRST = ("test_limits.py", "test_limits_passivity.py", "test_franka.py", "test_peer.py", "test_fast_path.py",
                 "test_visuals.py", "test_stability.py", "test_singular.py", "test_closed_loop.py", "test_demo.py",
                 "test_fuzz_spec.py", "test_codegen.py", "test_sweep.py", "test_interaction.py",
                 "test_audit_falsifier.py", "test_settle.py", "test_payload.py", "test_franka_payload.py", "test_forces.py", "test_embedding.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's own order is kept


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
