"""Shared fixtures: a real Zenoh router on a free loopback port, and service subprocesses."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from services.common import loopback
from services.common.bus import BusOptions, client_session, wait_for_services

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("MUJOCO_GL", "egl")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now (services.common.loopback)."""
    return loopback.free_port()


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    return loopback.free_port(socket.SOCK_DGRAM)


def _wait_port(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise RuntimeError(f"router did not listen on {port} within {timeout_s} s")


@pytest.fixture()
def bus_endpoint() -> Iterator[str]:
    """A real Zenoh router process on a free loopback port; yields its endpoint."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.router", "--listen", endpoint], cwd=ROOT
    )
    try:
        _wait_port(port, 20.0)
        yield endpoint
    finally:
        proc.terminate()
        assert proc.wait(timeout=20) == 0, "the router did not stop cleanly on SIGTERM"


@pytest.fixture()
def bus_options(bus_endpoint: str) -> BusOptions:
    """BusOptions for a test process joining the fixture's router."""
    return BusOptions(connect=(bus_endpoint,))


ServiceStarter = Callable[..., subprocess.Popen[bytes]]


@pytest.fixture()
def start_service(bus_endpoint: str) -> Iterator[ServiceStarter]:
    """Start `python -m services.<name> --bus <router> [args]` and wait for its liveliness."""
    procs: list[subprocess.Popen[bytes]] = []

    def start(
        name: str, *args: str, alive_as: str | None = None, timeout_s: float = 60.0
    ) -> subprocess.Popen[bytes]:
        proc = subprocess.Popen(
            [sys.executable, "-m", f"services.{name}", "--bus", bus_endpoint, *args], cwd=ROOT
        )
        procs.append(proc)
        with client_session(BusOptions(connect=(bus_endpoint,))) as session:
            wait_for_services(session, "cell0", [alive_as or name], timeout_s=timeout_s)
        return proc

    yield start
    stop_all(procs)


def stop_all(procs: list[subprocess.Popen[bytes]]) -> None:
    """SIGTERM every process still running, then wait for each (SIGKILL after 15 s)."""
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture()
def robot_side(start_service: ServiceStarter) -> tuple[str, int]:
    """The sim (with the planner that times its point moves) and its (tagged) inbound gateway
    on the fixture's bus; yields the UDP address."""
    port = free_udp_port()
    start_service("planner")
    start_service("sim", "--seed", "1")
    start_service(
        "gateway", "inbound", "--udp-listen", f"127.0.0.1:{port}", alive_as="gateway-inbound"
    )
    return ("127.0.0.1", port)
