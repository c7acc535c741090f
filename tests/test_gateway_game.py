"""The hardware swap, end to end, once per dialect: `run_all.sh --robot` plays a whole game
(tests/data/udp_whole_game.pgn: 60 plies with both castlings, en passant and two promotions)
whose robot is the sim of a second `run_all.sh --serve`, through real UDP and a lossy proxy
(30 % loss, duplicates, reordering) between the two. Vision reads every ply from the images
fetched with `i`. Tagged: every distinct command ran exactly once. Paper: the robot side is
strict Table 3 (tags and extensions refused), and the board ends where the game says."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import chess
import chess.pgn
import pytest
from rerun.chunk import RrdReader

from schemas import keys
from schemas.messages import Empty, GatewayStats, PiecePoses
from services.common import bus
from services.common import geometry as g
from services.gateway.hardware import COMMANDS_ENTITY
from tests.conftest import ROOT, free_port, free_udp_port
from tests.test_gateway_bus import LossyProxy

PGN = ROOT / "tests" / "data" / "udp_whole_game.pgn"
LINK_ARGS = "--resend-s 0.03 --move-resend-s 0.3 --settle-s 0.04 --command-deadline-s 30"
"""Loopback timings: short resends (moves every 0.3 s, so copies of a move do not fill a
slow robot's queue), and a paper reordering window (--settle-s, 40 ms) above the proxy's hold
(hold_s, 20 ms: a reordered datagram goes out after the next one, or after that much silence,
so none is later than the hold plus the proxy thread's scheduling delay). The window must stay
above the hold with room for a loaded machine; every paper command but `i` costs two windows."""


def final_board() -> chess.Board:
    with PGN.open() as f:
        game = chess.pgn.read_game(f)
    assert game is not None
    return game.end().board()


def truth_squares(poses: PiecePoses) -> dict[str, tuple[str, str]]:
    """square -> (color, type) of every piece standing on a square, from the sim's truth."""
    out = {}
    for p in poses.poses:
        if p.square is not None and g.is_square(p.square):
            out[p.square] = g.piece_color_type(p.piece)
    return out


def recorded_rows(path: Path) -> dict[str, int]:
    """entity path -> rows logged, over a recording."""
    rows: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.to_record_batch().num_rows
    return rows


def stop_both_sides(
    serve: subprocess.Popen[str], game: subprocess.Popen[str] | None, proxy: LossyProxy | None
) -> None:
    """Stop the game's run_all.sh, the proxy and the robot side's run_all.sh, in that order."""
    if game is not None and game.poll() is None:
        os.killpg(game.pid, signal.SIGTERM)
        game.communicate(timeout=120)
    if proxy is not None:
        proxy.close()
    if serve.poll() is None:
        os.killpg(serve.pid, signal.SIGTERM)
    serve.communicate(timeout=60)


def assert_nothing_left(*endpoints: str) -> None:
    """No process of either run (each named by its bus endpoint) outlived it."""
    for endpoint in endpoints:
        leftovers = subprocess.run(["pgrep", "-f", endpoint], capture_output=True, text=True)
        assert leftovers.stdout.strip() == ""


@pytest.mark.timeout(2400)
@pytest.mark.parametrize(
    "dialect",
    [
        "tagged",
        # Two windows and a probe per command through 30 % loss: ~7 min, so in the slow tier
        # (`deploy/test.sh -m slow`); the strict paper robot is driven in the default suite by
        # tests/test_gateway_dialects.py.
        pytest.param("paper", marks=pytest.mark.slow),
    ],
)
def test_whole_game_through_lossy_udp(tmp_path: Path, dialect: str) -> None:
    robot_bus, game_bus = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    udp_port = free_udp_port()
    env = {
        **os.environ,
        "CHESSBOT_GATEWAY_LISTEN": f"127.0.0.1:{udp_port}",
        "CHESSBOT_GATEWAY_LOCAL_PORT": "0",
        "CHESSBOT_GATEWAY_ARGS": LINK_ARGS,
    }
    serve = subprocess.Popen(
        [
            "bash",
            "deploy/run_all.sh",
            "--serve",
            "--bus",
            robot_bus,
            "--dialect",
            dialect,
            "--out",
            str(tmp_path / "robot"),
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    proxy: LossyProxy | None = None
    game: subprocess.Popen[str] | None = None
    try:
        with bus.client_session(bus.BusOptions(connect=(robot_bus,))) as session:
            bus.wait_for_services(session, "cell0", ["sim", "gateway-inbound"], timeout_s=180)
            proxy = LossyProxy(("127.0.0.1", udp_port), seed=3, hold_s=0.02, max_s=2400)
            game = subprocess.Popen(
                [
                    "bash",
                    "deploy/run_all.sh",
                    "--robot",
                    f"udp://{proxy.address[0]}:{proxy.address[1]}?dialect={dialect}",
                    "--bus",
                    game_bus,
                    "--out",
                    str(tmp_path / "game"),
                    "--pgn-in",
                    str(PGN),
                ],
                cwd=ROOT,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                start_new_session=True,
            )
            output, _ = game.communicate(timeout=2300)
            assert game.returncode == 0, output[-4000:]
            report = json.loads((tmp_path / "game" / "report.json").read_text())
            plies = report["plies"]
            assert report["termination"] == "pgn_end" and len(plies) == 60
            # Vision read every ply right, from the images fetched over UDP alone.
            assert all(p["detection_ok"] and p["detected_uci"] == p["move_uci"] for p in plies), [
                p["move_uci"] for p in plies if not p["detection_ok"]
            ]
            assert all(p["placement_error_mm"] == {} for p in plies)  # no truth behind UDP
            assert output.count("placement n/a") == len(plies) and " 0.0 mm" not in output
            assert not (tmp_path / "game" / "logs" / "sim.log").exists()
            log = (tmp_path / "game" / "logs" / "gateway-hardware.log").read_text()
            assert f"({dialect} dialect)" in log
            # The recording shows the robot's side: every image fetched (the conductor logs
            # each image it gets, here from the gateway's `i`), every command sent (text), the
            # arm targets (paper) or plan setpoints (tagged) as 3D points.
            rows = recorded_rows(tmp_path / "game" / "recording.rrd")
            assert rows.get("/camera/image", 0) >= len(plies)
            # (one image per ply: a clean ply's after-image is the next one's before-image)
            assert rows.get(f"/{COMMANDS_ENTITY}", 0) > 5 * len(plies)
            target = "/scene/arm/w/setpoints" if dialect == "tagged" else "/scene/arm/w/target"
            assert rows.get(target, 0) > 0 and rows.get(target.replace("/w/", "/b/"), 0) > 0
            # The recording of a --robot game replays: its images came from the gateway.
            replayed = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "services.replay",
                    str(tmp_path / "game" / "recording.rrd"),
                    "--vision",
                ],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=300,
            )
            assert replayed.returncode == 0, replayed.stdout + replayed.stderr
            assert f"{len(plies)}/{len(plies)} plies agree" in replayed.stdout
            stats = bus.request(
                session,
                keys.build(keys.Routes.GATEWAY_INBOUND_STATS),
                Empty(),
                GatewayStats,
                timeout_s=30,
            )
            truth = bus.request(
                session, keys.build(keys.Routes.SIM_TRUTH), Empty(), PiecePoses, timeout_s=30
            )
            board = final_board()
            want = {
                chess.square_name(sq): (
                    "white" if pc.color else "black",
                    chess.piece_name(pc.piece_type),
                )
                for sq, pc in board.piece_map().items()
            }
            assert truth_squares(truth) == want
            assert stats.dialect == dialect
            assert proxy.counts["dropped"] > 0 and proxy.counts["duplicated"] > 0
            assert proxy.counts["reordered"] > 0
            if dialect == "tagged":
                # Every distinct command the hardware gateway sent ran exactly once.
                assert stats.commands_executed == len(proxy.seqs)
                assert stats.executed_by_command.get("g", 0) > 0
                # Trajectories went as plans: the only `a`s are the reset's moves to rest.
                assert stats.executed_by_command.get("a", 0) == 2
            else:
                assert proxy.seqs == set()  # nothing tagged went out
                assert set(stats.executed_by_command) <= set("ripam")
                assert stats.errors_sent == 0  # nothing the strict robot had to refuse
            print(
                f"{dialect}: {len(plies)} plies, inbound {stats.to_json()!r}, proxy {proxy.counts}"
            )
    finally:
        stop_both_sides(serve, game, proxy)
    assert_nothing_left(robot_bus, game_bus)


def test_robot_that_stops_answering_stops_the_game_resumably(tmp_path: Path) -> None:
    robot_bus, game_bus = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    udp_port = free_udp_port()
    env = {
        **os.environ,
        "CHESSBOT_GATEWAY_LISTEN": f"127.0.0.1:{udp_port}",
        "CHESSBOT_GATEWAY_LOCAL_PORT": "0",
        "CHESSBOT_GATEWAY_ARGS": "--resend-s 0.05 --command-deadline-s 2 --move-deadline-s 4",
    }
    serve = subprocess.Popen(
        [
            "bash",
            "deploy/run_all.sh",
            "--serve",
            "--bus",
            robot_bus,
            "--out",
            str(tmp_path / "robot"),
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    proxy: LossyProxy | None = None
    out = tmp_path / "game"
    game: subprocess.Popen[str] | None = None
    try:
        with bus.client_session(bus.BusOptions(connect=(robot_bus,))) as session:
            bus.wait_for_services(session, "cell0", ["sim", "gateway-inbound"], timeout_s=180)
            proxy = LossyProxy(("127.0.0.1", udp_port), drop=0.0, duplicate=0.0, reorder=0.0)
            args = [
                "bash",
                "deploy/run_all.sh",
                "--robot",
                f"udp://{proxy.address[0]}:{proxy.address[1]}",
                "--bus",
                game_bus,
            ]
            game = subprocess.Popen(
                [*args, "--out", str(out), "--pgn-in", str(PGN), "--max-plies", "3"],
                cwd=ROOT,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                start_new_session=True,
            )
            for _ in range(1200):  # bounded: until the first ply is persisted
                report = out / "report.json"
                if report.exists() and json.loads(report.read_text() or "{}").get("plies"):
                    break
                if game.poll() is not None:
                    break
                time.sleep(0.1)
            proxy.blackout.set()  # the robot goes silent mid-game
            output, _ = game.communicate(timeout=300)
            assert game.returncode not in (0, None), output[-3000:]
            lines = [ln for ln in output.splitlines() if "no reply to '" in ln]
            assert lines, output[-3000:]  # one line naming the command the robot left open
            assert json.loads((out / "state.json").read_text())
            proxy.blackout.clear()  # the robot is back: the game goes on where it stopped
            game = subprocess.Popen(
                [*args, "--resume", str(out)],
                cwd=ROOT,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                start_new_session=True,
            )
            output, _ = game.communicate(timeout=600)
            assert game.returncode == 0, output[-3000:]
            final = json.loads((out / "report.json").read_text())
            assert [p["move_uci"] for p in final["plies"]] == ["e2e4", "h7h5", "e4e5"]
            assert final["termination"] == "max_plies"
    finally:
        stop_both_sides(serve, game, proxy)
    assert_nothing_left(robot_bus, game_bus)
