"""The webplay server's own refusals, with a real bus and a real socket but no game."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import ROOT, free_port, stop_all


def webplay(bus_endpoint: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "services.webplay", "--bus", bus_endpoint,
                             *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def test_an_address_off_loopback_needs_allow_remote_and_says_so(bus_endpoint: str) -> None:
    refused = webplay(bus_endpoint, "--host", "0.0.0.0")
    _, err = refused.communicate(timeout=60)
    assert refused.returncode == 2
    assert err.strip() == ("webplay: --host 0.0.0.0 is reachable from other machines: add "
                           "--allow-remote if that is meant")
    bad = webplay(bus_endpoint, "--host", "my-laptop")
    assert bad.communicate(timeout=60)[1].strip() == ("webplay: --host 'my-laptop' is not an "
                                                      "IP address")
    port = free_port()
    remote = webplay(bus_endpoint, "--host", "0.0.0.0", "--allow-remote", "--port", str(port))
    try:
        assert remote.stdout is not None
        first, second = remote.stdout.readline(), remote.stdout.readline()
        assert "reachable from other machines (--allow-remote)" in first
        assert second.startswith(f"webplay: play from http://0.0.0.0:{port}/?token=")
    finally:
        stop_all([remote])  # type: ignore[list-item]
    assert remote.returncode == 0
