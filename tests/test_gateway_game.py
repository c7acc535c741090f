"""The hardware swap, end to end: `run_all.sh --robot` plays a game whose robot is the sim of a
second `run_all.sh --serve`, through real UDP and a lossy proxy between the two."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from schemas import keys
from schemas.messages import Empty, GatewayStats
from services.common import bus
from tests.conftest import ROOT, free_port
from tests.test_gateway_bus import LossyProxy, free_udp_port

MATE_IN_ONE = "7k/8/6K1/8/8/8/8/1Q6 w - - 0 1"


def test_full_game_through_udp_with_the_hardware_gateway(tmp_path: Path) -> None:
    robot_bus, game_bus = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    udp_port = free_udp_port()
    env = {**os.environ, "CHESSBOT_GATEWAY_LISTEN": f"127.0.0.1:{udp_port}",
           "CHESSBOT_GATEWAY_LOCAL_PORT": "0"}
    serve = subprocess.Popen(["bash", "deploy/run_all.sh", "--serve", "--bus", robot_bus,
                              "--out", str(tmp_path / "robot")], cwd=ROOT, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             start_new_session=True)
    proxy: LossyProxy | None = None
    try:
        with bus.client_session(bus.BusOptions(connect=(robot_bus,))) as session:
            bus.wait_for_services(session, "cell0", ["sim", "gateway-inbound"], timeout_s=180)
            proxy = LossyProxy(("127.0.0.1", udp_port), seed=3)
            game = subprocess.run(
                ["bash", "deploy/run_all.sh", "--robot",
                 f"udp://{proxy.address[0]}:{proxy.address[1]}", "--bus", game_bus,
                 "--out", str(tmp_path / "game"), "--start-fen", MATE_IN_ONE,
                 "--movetime", "0.2", "--max-plies", "6"],
                cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
            assert game.returncode == 0, game.stdout + game.stderr
            report = json.loads((tmp_path / "game" / "report.json").read_text())
            assert (report["result"], report["termination"]) == ("1-0", "checkmate")
            assert all(p["detection_ok"] for p in report["plies"])
            # No ground truth behind the hardware gateway: no placement errors in the report.
            assert all(p["placement_error_mm"] == {} for p in report["plies"])
            log = (tmp_path / "game" / "logs" / "gateway-hardware.log").read_text()
            assert "gateway hardware: robot udp://" in log
            assert not (tmp_path / "game" / "logs" / "sim.log").exists()
            # The recording of a --robot game replays: its images came from the gateway.
            replayed = subprocess.run([sys.executable, "-m", "services.conductor.replay",
                                       str(tmp_path / "game" / "recording.rrd"), "--vision"],
                                      cwd=ROOT, capture_output=True, text=True, timeout=300)
            assert replayed.returncode == 0, replayed.stdout + replayed.stderr
            assert "1/1 plies agree" in replayed.stdout
            stats = bus.request(session, keys.build(keys.Routes.GATEWAY_INBOUND_STATS),
                                Empty(), GatewayStats, timeout_s=30)
            # Every distinct command the hardware gateway sent ran exactly once on the sim.
            assert stats.commands_executed == len(proxy.seqs)
            assert stats.executed_by_command.get("a", 0) > 0
            assert stats.executed_by_command.get("p", 0) >= 64  # reset by teleports
            assert proxy.counts["dropped"] > 0
    finally:
        if proxy is not None:
            proxy.close()
        if serve.poll() is None:
            os.killpg(serve.pid, signal.SIGTERM)
        serve.communicate(timeout=60)
    leftovers = subprocess.run(["pgrep", "-f", robot_bus], capture_output=True, text=True)
    assert leftovers.stdout.strip() == ""
