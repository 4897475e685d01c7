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

from .serve import READY_MARK

ROBOT_PORT, GRIPPER_PORT = 1337, 1338
START_TIMEOUT_S = 60.0  # a loaded 2-core machine needs ~3 s to import MuJoCo and Pinocchio


def _port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _loopback_candidates(first: int):
    """127.0.y.z (z in 1..254, never 127.0.0.1) starting at the `first`-th, wrapping round."""
    hosts = [f"127.0.{y}.{z}" for y in range(256) for z in range(1, 255) if (y, z) != (0, 1)]
    k = first % len(hosts)
    return hosts[k:] + hosts[:k]


def free_loopback_address(exclude: tuple[str, ...] = ()) -> str:
    """A 127.0.y.z whose robot and gripper ports are free, never 127.0.0.1 (a real libfranka
    service on localhost is never hit). The search starts at an offset taken from the
    process id, so that test runs in parallel on one machine pick different addresses."""
    for host in _loopback_candidates(os.getpid() % 4096):
        if host not in exclude and all(_port_free(host, p) for p in (ROBOT_PORT, GRIPPER_PORT)):
            return host
    raise TankctlError("no loopback address 127.0.y.z with TCP 1337 and 1338 free")


def _listening(host: str, port: int) -> bool:
    """True if something has bound host:port (probed by binding, not connecting: a probe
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


def _spawn(host: str, log_path: Path, pace: float, lockstep: bool, extra: tuple[str, ...] = ()) -> SimServer:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "tankctl.tools.franka.serve", "--hostname", host, "--pace", repr(float(pace))]
            + (["--lockstep"] if lockstep else []) + list(extra),
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
            start_new_session=True,  # own process group: stop_server ends it and its children
        )
    return SimServer(host, proc, log_path)


def _wait_ready(server: SimServer, timeout_s: float) -> str | None:
    """None once our own server says it listens (its log line, printed after binding);
    else why not. A bound port alone could be another process's server."""
    deadline = time.monotonic() + timeout_s
    while True:
        if READY_MARK in server.log_tail(50):
            return None
        if server.process.poll() is not None:
            return f"exited with status {server.process.returncode}"
        if time.monotonic() > deadline:
            return f"did not listen on {server.host}:{ROBOT_PORT} within {timeout_s:g} s"
        time.sleep(0.05)


def start_server(host: str | None, log_path: Path, pace: float = 1.0, lockstep: bool = False,
                 timeout_s: float = START_TIMEOUT_S, attempts: int = 5, extra: tuple[str, ...] = ()) -> SimServer:
    """Start franky-sim's MuJoCo server on `host` (default: a free loopback address), at
    `pace` wall seconds per simulated second, or in lockstep (see tankctl.tools.franka.serve);
    `extra`: more of serve's arguments (a table).

    With a chosen address, a server that lost the address to another process starting at
    the same moment is retried on the next free one (up to `attempts` addresses)."""
    try:
        import franky_sim  # noqa: F401  (only to fail early with a clear message)
    except ImportError:
        raise TankctlError("franky-sim is not installed; install it with pip install 'tankctl[franka]'") from None
    if host is not None and not host.startswith("127."):
        raise TankctlError(f"the simulated robot listens on a loopback address only; got {host!r}")
    if host is not None and _listening(host, ROBOT_PORT):
        raise TankctlError(f"{host}:{ROBOT_PORT} is already in use (another robot server?)")
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    tried: tuple[str, ...] = ()
    while True:
        server = _spawn(host or free_loopback_address(tried), log_path, pace, lockstep, extra)
        why = _wait_ready(server, timeout_s)
        if why is None:
            return server
        stop_server(server)
        tried += (server.host,)
        lost_the_address = server.process.returncode is not None and _listening(server.host, ROBOT_PORT)
        if host is not None or not lost_the_address or len(tried) >= attempts:
            raise TankctlError(f"the franky-sim server on {server.host} {why}; its output:\n{server.log_tail()}")


@contextmanager
def sim_server(host: str | None = None, log_path: Path = Path("franky_sim.log"), pace: float = 1.0,
               lockstep: bool = False, extra: tuple[str, ...] = ()):
    """A running franky-sim server for the duration of the block, stopped on every exit."""
    server = start_server(host, log_path, pace, lockstep, extra=extra)
    try:
        yield server
    finally:
        stop_server(server)
