"""A franky-sim server (the libfranka network protocol over MuJoCo physics) as a child process.

`sim_server()` picks a free loopback address, starts franky-sim's MuJoCo server there
(`tankctl.tools.franka.serve`: free-running at a pace, or in lockstep with the client) in
its own process group, waits until it listens, and always stops it (the whole group, by
its id) on exit. franky-sim serves one client at a time on TCP 1337 (robot) and 1338
(gripper); a second client waits silently, so every run gets a server of its own.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from tankctl.errors import TankctlError

ROBOT_PORT, GRIPPER_PORT = 1337, 1338
START_TIMEOUT_S = 60.0  # a loaded 2-core machine needs ~3 s to import MuJoCo and Pinocchio


def _port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def free_loopback_address(start: int = 2) -> str:
    """The first 127.0.x.y (from 127.0.0.<start>) whose robot and gripper ports are free.

    127.0.0.1 is skipped so that a real libfranka service on localhost is never hit."""
    for y in range(256):
        for z in range(start if y == 0 else 1, 255):
            host = f"127.0.{y}.{z}"
            if all(_port_free(host, p) for p in (ROBOT_PORT, GRIPPER_PORT)):
                return host
    raise TankctlError("no loopback address 127.0.x.y with TCP 1337 and 1338 free")


def _listening(host: str, port: int) -> bool:
    """True once a server has bound host:port (probed by binding, not connecting: a probe
    connection would take the server's single client slot)."""
    return not _port_free(host, port)


@dataclass
class SimServer:
    host: str
    process: subprocess.Popen
    log_path: Path

    @property
    def pid(self) -> int:
        return self.process.pid

    def log_tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def stop_server(server: SimServer, timeout_s: float = 10.0) -> None:
    """SIGINT (franky-sim's clean shutdown) to the server's process group, SIGKILL if it has
    not exited in timeout_s."""
    proc = server.process
    if proc.poll() is not None:
        return
    for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGKILL, timeout_s)):
        try:
            os.killpg(proc.pid, sig)  # the group id is the server's pid (start_new_session)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            continue


def start_server(host: str | None, log_path: Path, pace: float = 1.0, lockstep: bool = False,
                 timeout_s: float = START_TIMEOUT_S) -> SimServer:
    """Start franky-sim's MuJoCo server on `host` (default: a free loopback address), at
    `pace` wall seconds per simulated second, or in lockstep (see tankctl.tools.franka.serve)."""
    try:
        import franky_sim  # noqa: F401  (only to fail early with a clear message)
    except ImportError:
        raise TankctlError("franky-sim is not installed; install it with pip install 'tankctl[franka]'") from None
    host = host or free_loopback_address()
    if not host.startswith("127."):
        raise TankctlError(f"the simulated robot listens on a loopback address only; got {host!r}")
    if _listening(host, ROBOT_PORT):
        raise TankctlError(f"{host}:{ROBOT_PORT} is already in use (another robot server?)")
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "tankctl.tools.franka.serve", "--hostname", host, "--pace", repr(float(pace))]
            + (["--lockstep"] if lockstep else []),
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
            start_new_session=True,  # own process group: stop_server ends it and its children
        )
    server = SimServer(host, proc, log_path)
    deadline = time.monotonic() + timeout_s
    while not _listening(host, ROBOT_PORT):
        if proc.poll() is not None or time.monotonic() > deadline:
            stop_server(server)
            why = f"exited with status {proc.returncode}" if proc.returncode is not None else \
                f"did not listen on {host}:{ROBOT_PORT} within {timeout_s:g} s"
            raise TankctlError(f"the franky-sim server {why}; its output:\n{server.log_tail()}")
        time.sleep(0.05)
    return server


@contextmanager
def sim_server(host: str | None = None, log_path: Path = Path("franky_sim.log"), pace: float = 1.0,
               lockstep: bool = False):
    """A running franky-sim server for the duration of the block, stopped on every exit."""
    server = start_server(host, log_path, pace, lockstep)
    try:
        yield server
    finally:
        stop_server(server)
