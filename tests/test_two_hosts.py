"""Two hosts, really: two network namespaces joined by a veth link. The hub holds a router and
the shared pool (vision, planner, solver replicas); the cell host holds its own router, linked
to the hub's, and two boards (a sim and a conductor each). Short games play through the two
routers, with the configs of deploy/zenoh that docs/MULTI_MACHINE.md describes (only the
address is filled in). Needs root (ip netns); the namespaces are made and deleted here."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import stop_all

ROOT = Path(__file__).resolve().parent.parent
DOC_ADDRESS = "192.0.2.10"
BOARDS = ("board1", "board2")
PLIES = 4


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture()
def two_hosts() -> Iterator[tuple[str, str, str]]:
    """(hub namespace, cell namespace, hub address) linked by a veth pair; deleted after."""
    tag = f"{os.getpid() % 100000}"
    hub, cell = f"cbhub{tag}", f"cbcell{tag}"
    net = random.randint(1, 250)
    hub_ip, cell_ip = f"10.213.{net}.1", f"10.213.{net}.2"
    ip("netns", "add", hub)
    try:
        ip("netns", "add", cell)
        ip(
            "link",
            "add",
            f"cbh{tag}",
            "netns",
            hub,
            "type",
            "veth",
            "peer",
            "name",
            f"cbc{tag}",
            "netns",
            cell,
        )
        for ns, dev, addr in ((hub, f"cbh{tag}", hub_ip), (cell, f"cbc{tag}", cell_ip)):
            ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")
        yield hub, cell, hub_ip
    finally:
        for ns in (hub, cell):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def config(tmp: Path, name: str, hub_ip: str) -> str:
    """A deploy/zenoh config with the hub's address filled in, as a user would."""
    text = (ROOT / "deploy" / "zenoh" / name).read_text()
    assert DOC_ADDRESS in text
    path = tmp / name
    path.write_text(text.replace(DOC_ADDRESS, hub_ip))
    return str(path)


def test_two_boards_play_through_two_routers_across_hosts(
    two_hosts: tuple[str, str, str], tmp_path: Path
) -> None:
    hub, cell_host, hub_ip = two_hosts
    procs: list[subprocess.Popen[bytes]] = []
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env.pop("CHESSBOT_RERUN_URL", None)

    def start(ns: str, name: str, *args: str, log: str) -> subprocess.Popen[bytes]:
        out = open(tmp_path / f"{log}.log", "wb")  # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, "-m", f"services.{name}", *args],
            cwd=ROOT,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
        procs.append(proc)
        return proc

    try:
        start(
            hub,
            "router",
            "--zenoh-config",
            config(tmp_path, "router.json5", hub_ip),
            log="hub-router",
        )
        service_conf = config(tmp_path, "service.json5", hub_ip)
        for name in ("vision", "planner", "solver"):
            start(hub, name, "--zenoh-config", service_conf, "--replica", "1", log=name)
        start(
            cell_host,
            "router",
            "--zenoh-config",
            config(tmp_path, "host-router.json5", hub_ip),
            log="cell-router",
        )
        conductors = []
        for i, board in enumerate(BOARDS):
            bus = ("--bus", "tcp/127.0.0.1:7447", "--cell", board)
            start(cell_host, "sim", *bus, "--seed", str(i + 1), log=f"{board}-sim")
            conductors.append(
                start(
                    cell_host,
                    "conductor",
                    *bus,
                    "--max-plies",
                    str(PLIES),
                    "--movetime",
                    "0.05",
                    "--seed",
                    str(i + 1),
                    "--out",
                    str(tmp_path / board),
                    log=f"{board}-conductor",
                )
            )
        deadline = time.monotonic() + 400
        for proc in conductors:
            try:
                code = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                code = None
            logs = "\n".join(p.read_text()[-2000:] for p in sorted(tmp_path.glob("*.log")))
            assert code == 0, f"a conductor ended with {code}:\n{logs}"
        listening = subprocess.run(
            ["ip", "netns", "exec", cell_host, "ss", "-ltnH"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
    finally:
        stop_all(procs)

    for board in BOARDS:
        report = json.loads((tmp_path / board / "report.json").read_text())
        plies = report["plies"]
        assert len(plies) == PLIES, board
        assert all(p["detection_ok"] and p["detected_uci"] == p["move_uci"] for p in plies), (
            board,
            [(p["move_uci"], p["detected_uci"]) for p in plies],
        )
        assert (tmp_path / board / "game.pgn").read_text().count(".") >= PLIES // 2
    # The cell host exposes nothing: its router and services listen on loopback only.
    addresses = [line.split()[3] for line in listening.splitlines() if line.strip()]
    assert addresses and all(a.startswith("127.0.0.1:") for a in addresses), addresses
