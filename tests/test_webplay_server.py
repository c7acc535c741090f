"""The webplay server's own refusals, with a real bus and a real socket but no game."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import ROOT, free_port, stop_all


def webplay(bus_endpoint: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "services.webplay", "--bus", bus_endpoint, *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_an_address_off_loopback_needs_allow_remote_and_says_so(bus_endpoint: str) -> None:
    refused = webplay(bus_endpoint, "--host", "0.0.0.0")
    _, err = refused.communicate(timeout=60)
    assert refused.returncode == 2
    assert err.strip() == (
        "webplay: --host 0.0.0.0 is reachable from other machines: add "
        "--allow-remote if that is meant"
    )
    bad = webplay(bus_endpoint, "--host", "my-laptop")
    assert bad.communicate(timeout=60)[1].strip() == (
        "webplay: --host 'my-laptop' is not an IP address"
    )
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


def test_the_conductor_refuses_a_page_without_a_human_or_with_stdin(capsys: object) -> None:
    from services.conductor.__main__ import main

    cases = [
        (["--play-web", "--check"], "--play-web and --human-input bus need a human side"),
        (["--human-input", "bus", "--check"], "need a human side"),
        (
            ["--white", "human", "--play-web", "--human-input", "stdin", "--check"],
            "cannot go with --human-input stdin",
        ),
        (["--white", "human", "--play-web", "0", "--check"], "the port must be in 1..65535"),
    ]
    for argv, why in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err  # type: ignore[attr-defined]
        assert why in err and err.count("\n") == 1, err
    assert main(["--white", "human", "--play-web", "--check"]) == 0
