"""Playing the robot from the page, in a real headless Chromium (Debian's `chromium`, driven by
Playwright), with every real service on a real bus: sim, vision, planner, solver, the
conductor taking the human's moves from the bus, and the webplay server.

The page's moves are clicked on the board; each is carried out by the sim's hand and confirmed
by vision before the page shows it. Screenshots go to docs/images/ with CHESSBOT_DOCS_IMAGES=1.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from tests.conftest import ROOT, ServiceStarter, free_port, stop_all

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
IMAGES_ENV = "CHESSBOT_DOCS_IMAGES"
"""Set (to anything) to write the screenshots into docs/images/, as the README shows them;
otherwise they go to the test's own directory and the work tree stays as it is."""
pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="no chromium (deploy/setup.sh)")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
CASTLE_AND_PROMOTE = "4k3/1P6/8/8/8/8/8/R3K2R w KQ - 0 1"
"""White (the human) can castle at once and promote on b8 next; black has a bare king."""
FIFTY_MOVES = "4k3/8/8/8/8/8/3R4/4K3 w - - 100 80"
"""A hundred plies without a capture or pawn move: White may claim the draw at once."""


@pytest.fixture()
def services(start_service: ServiceStarter) -> None:
    for name in ("sim", "vision", "planner", "solver"):
        start_service(name)


@pytest.fixture()
def webplay(bus_endpoint: str) -> Iterator[tuple[str, int]]:
    """The webplay server on a free port; yields (the URL it printed, port)."""
    with start_webplay(bus_endpoint) as started:
        yield started


@contextlib.contextmanager
def start_webplay(bus_endpoint: str, *args: str) -> Iterator[tuple[str, int]]:
    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.webplay",
            "--bus",
            bus_endpoint,
            "--port",
            str(port),
            *args,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        match = re.search(r"(http://127\.0\.0\.1:\d+/\?token=\S+)", line)
        assert match, f"webplay printed no URL: {line!r}"
        yield match.group(1), port  # printed once it listens
    finally:
        stop_all([proc])  # type: ignore[list-item]


def images_dir(tmp_path: Path) -> Path:
    return ROOT / "docs" / "images" if os.environ.get(IMAGES_ENV) else tmp_path


def start_conductor(bus_endpoint: str, out: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.conductor",
            "--bus",
            bus_endpoint,
            "--out",
            str(out),
            "--movetime",
            "0.05",
            "--play-web",
            *args,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def launch(playwright: Any) -> Any:
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


def click_move(page: Any, uci: str) -> None:
    for square in (uci[:2], uci[2:4]):
        page.click(f'#board rect[data-square="{square}"]', force=True)


def wait_moves(page: Any, count: int, timeout_s: float = 180) -> list[str]:
    page.wait_for_function(
        f"document.querySelectorAll('#moves li').length >= {count}", timeout=timeout_s * 1000
    )
    return [t.strip() for t in page.locator("#moves li").all_inner_texts()]


def wait_activity(page: Any, activity: str, timeout_s: float = 180) -> None:
    page.wait_for_function(
        f"document.getElementById('activity').className === '{activity}'", timeout=timeout_s * 1000
    )


def finish(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=120)
    return proc.returncode, out, err


def test_a_game_clicked_in_the_browser(
    services: None, bus_endpoint: str, webplay: tuple[str, int], tmp_path: Path
) -> None:
    from playwright.sync_api import sync_playwright

    url, _ = webplay
    images = images_dir(tmp_path)
    conductor = start_conductor(
        bus_endpoint, tmp_path / "game", "--white", "human", "--start-fen", CASTLE_AND_PROMOTE
    )
    try:
        with sync_playwright() as pw:
            browser = launch(pw)
            page = browser.new_page(viewport={"width": 1000, "height": 800})
            page.goto(url)
            wait_activity(page, "waiting_for_you")
            assert page.locator("#role").inner_text() == "you hold the move"
            # A second tab watches: its move is not taken.
            watcher = browser.new_page()
            watcher.goto(url)
            watcher.wait_for_function("document.getElementById('role').textContent === 'watching'")
            # Legal-move hints for the picked king: castling both ways among them.
            page.click('#board rect[data-square="e1"]', force=True)
            page.wait_for_selector("#board .marker-dot")
            page.screenshot(path=str(images / "webplay-hints.png"))
            page.click('#board rect[data-square="g1"]', force=True)
            moves = wait_moves(page, 2)
            assert moves[0] == "1. O-O"
            # The position shown is the one vision confirmed: the king on g1, the rook on f1.
            assert page.locator('#board g[data-square="g1"]').get_attribute("data-piece") == "wk"
            assert page.locator('#board g[data-square="f1"]').get_attribute("data-piece") == "wr"
            wait_activity(page, "waiting_for_you")
            # An illegal move snaps back and says why (refused on the page: not a legal move).
            click_move(page, "b7c8")
            page.wait_for_function("document.getElementById('message').className === 'refused'")
            assert page.locator('#board g[data-square="b7"]').get_attribute("data-piece") == "wp"
            # Promotion: b8, then pick a knight in the dialog.
            click_move(page, "b7b8")
            page.wait_for_selector('#board rect.promotion-dialog-button[data-piece="wn"]')
            page.wait_for_timeout(500)  # the dialog fades in: only for the picture
            page.screenshot(path=str(images / "webplay-promotion.png"))
            page.click('#board rect.promotion-dialog-button[data-piece="wn"]')
            moves = wait_moves(page, 4)
            assert moves[2] == "2. b8=N" or moves[2].startswith("2. b8=N")
            wait_activity(page, "waiting_for_you")
            # The camera image with vision's overlay is there.
            page.wait_for_function("document.getElementById('camera').dataset.overlay === '1'")
            # No draw to claim: refused with the reason.
            page.click("#claim")
            page.wait_for_function(
                "document.getElementById('message').textContent.includes('no draw to claim')"
            )
            page.screenshot(path=str(images / "webplay-game.png"))
            # The watcher saw the same game.
            assert wait_moves(watcher, 4)[:4] == moves[:4]
            # Closing the watcher's page does not end the game; a reload shows the same game,
            # and the reloaded page holds the move again.
            watcher.close()
            page.reload()
            assert wait_moves(page, 4)[:4] == moves[:4]
            page.on("dialog", lambda dialog: dialog.accept())
            wait_activity(page, "waiting_for_you")
            page.wait_for_function(
                "document.getElementById('role').textContent === 'you hold the move'"
            )
            page.click("#resign")
            page.wait_for_function(
                "document.getElementById('result').textContent.includes('White resigned')"
            )
            page.screenshot(path=str(images / "webplay-resigned.png"))
            browser.close()
        code, _, err = finish(conductor)
    finally:
        stop_all([conductor])  # type: ignore[list-item]
    assert code == 0, err
    report = json.loads((tmp_path / "game" / "report.json").read_text())
    plies = report["plies"]
    assert [p["move_uci"] for p in plies[::2]] == ["e1g1", "b7b8n"]
    # Vision learned no knight from this position: it reads every ply but the promotion's
    # type, and says so; the full board read confirms the promotion the page sent.
    assert all(p["detection_ok"] for p in plies if p["move_uci"] != "b7b8n")
    promotion = plies[2]
    assert promotion["detected_uci"] is None and promotion["confirmed_by"] == "board_read"
    assert "type is unclear" in promotion["faults"][0], promotion["faults"]
    assert (report["result"], report["termination"]) == ("0-1", "resignation")


def test_black_plays_from_a_board_turned_to_black(
    services: None, bus_endpoint: str, tmp_path: Path
) -> None:
    """With Rerun's web viewer named (run_all.sh --web), the page embeds it."""
    from playwright.sync_api import sync_playwright

    viewer = f"http://127.0.0.1:{free_port()}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A1%2Fproxy"
    conductor = start_conductor(
        bus_endpoint, tmp_path / "game", "--black", "human", "--max-plies", "2"
    )
    try:
        with (
            start_webplay(bus_endpoint, "--rerun-url", viewer) as (url, _),
            sync_playwright() as pw,
        ):
            browser = launch(pw)
            page = browser.new_page()
            page.goto(url)
            page.wait_for_selector("#rerun-box:not([hidden])")
            assert page.locator("#rerun").get_attribute("src") == viewer
            wait_activity(page, "waiting_for_you")  # after the robot's first move
            rank = {
                sq: page.locator(f'#board rect[data-square="{sq}"]').bounding_box()
                for sq in ("a1", "a8")
            }
            assert rank["a8"]["y"] > rank["a1"]["y"]  # rank 8 at the bottom: black's view
            assert len(wait_moves(page, 1)) == 1
            click_move(page, "g8f6")
            wait_moves(page, 2)
            page.wait_for_function("document.getElementById('activity').className === 'over'")
            browser.close()
        code, _, err = finish(conductor)
    finally:
        stop_all([conductor])  # type: ignore[list-item]
    assert code == 0, err
    report = json.loads((tmp_path / "game" / "report.json").read_text())
    assert [p["actor"] for p in report["plies"]] == ["robot", "human"]
    assert report["plies"][1]["move_uci"] == "g8f6"


def test_a_draw_claimed_from_the_page(
    services: None, bus_endpoint: str, webplay: tuple[str, int], tmp_path: Path
) -> None:
    from playwright.sync_api import sync_playwright

    url, _ = webplay
    conductor = start_conductor(
        bus_endpoint,
        tmp_path / "game",
        "--white",
        "human",
        "--start-fen",
        FIFTY_MOVES,
        "--time-control",
        "300+2",
    )
    try:
        with sync_playwright() as pw:
            browser = launch(pw)
            page = browser.new_page()
            page.goto(url)
            wait_activity(page, "waiting_for_you")
            assert page.locator("#clock-bottom").inner_text().startswith("White 0:0")
            page.click("#claim")
            page.wait_for_function(
                "document.getElementById('result').textContent.includes('draw claimed by White')"
            )
            browser.close()
        code, _, err = finish(conductor)
    finally:
        stop_all([conductor])  # type: ignore[list-item]
    assert code == 0, err
    report = json.loads((tmp_path / "game" / "report.json").read_text())
    assert (report["result"], report["termination"]) == ("1/2-1/2", "fifty_moves")


def test_a_draw_offered_from_the_page_is_accepted_by_a_losing_robot(
    services: None, bus_endpoint: str, webplay: tuple[str, int], tmp_path: Path
) -> None:
    from playwright.sync_api import sync_playwright

    url, _ = webplay
    conductor = start_conductor(
        bus_endpoint,
        tmp_path / "game",
        "--white",
        "human",
        "--start-fen",
        "4k3/8/8/8/8/8/3R4/4K3 w - - 0 80",
    )
    try:
        with sync_playwright() as pw:
            browser = launch(pw)
            page = browser.new_page()
            page.goto(url)
            wait_activity(page, "waiting_for_you")
            page.click("#offer")
            click_move(page, "d2d7")
            page.wait_for_function(
                "document.getElementById('result').textContent"
                ".includes('draw agreed: White offered, Black accepted')"
            )
            browser.close()
        code, _, err = finish(conductor)
    finally:
        stop_all([conductor])  # type: ignore[list-item]
    assert code == 0, err
    report = json.loads((tmp_path / "game" / "report.json").read_text())
    assert [p["move_uci"] for p in report["plies"]] == ["d2d7"]
    assert (report["result"], report["termination"]) == ("1/2-1/2", "draw_agreed")


async def _socket(port: int, origin: str | None, messages: list[Any]) -> list[dict[str, Any]]:
    """Open the socket with `origin`, send each message (a dict, or raw text), and return
    every answer after the greeting and the views."""
    headers = {"Origin": origin} if origin else {}
    answers: list[dict[str, Any]] = []
    async with (
        aiohttp.ClientSession() as http,
        http.ws_connect(f"http://127.0.0.1:{port}/ws", headers=headers) as ws,
    ):
        for message in messages:
            await ws.send_str(message if isinstance(message, str) else json.dumps(message))
        while len(answers) < max(1, len(messages)):
            msg = await ws.receive(timeout=30)
            if msg.type != aiohttp.WSMsgType.TEXT:
                break
            data = json.loads(msg.data)
            if data["type"] in ("refused", "accepted", "role"):
                answers.append(data)
    return answers


def test_the_socket_refuses_what_is_not_a_move_by_this_page(
    services: None, bus_endpoint: str, webplay: tuple[str, int], tmp_path: Path
) -> None:
    url, port = webplay
    token = url.split("token=")[1]
    origin = f"http://127.0.0.1:{port}"
    conductor = start_conductor(bus_endpoint, tmp_path / "game", "--white", "human")
    try:
        view = asyncio.run(_first_view(port, origin))
        move = {"type": "action", "action": "move", "game_id": view["game_id"], "ply": view["ply"]}
        answers = asyncio.run(
            _socket(
                port,
                origin,
                [
                    {**move, "move": "e2e4"},  # no token
                    "{not json",  # bad JSON
                    {"type": "hello", "token": token},  # holds the move
                    {**move, "move": "e2e5", "token": token},  # illegal
                    {**move, "move": "e2e4", "token": token, "game_id": "old"},  # stale game
                    {**move, "move": "e2e4", "token": token, "ply": 7},  # stale ply
                ],
            )
        )
        assert [a.get("code", a["type"]) for a in answers] == [
            "no_token",
            "bad_json",
            "role",
            "refused",
            "stale_game",
            "stale_ply",
        ]
        assert answers[2]["role"] == "player"
        assert "e2e5 is not legal" in answers[3]["reason"]
        [foreign] = asyncio.run(
            _socket(port, "http://evil.example", [{**move, "move": "e2e4", "token": token}])
        )
        assert foreign["code"] == "bad_origin" and "evil.example" in foreign["reason"]
        [flood] = asyncio.run(_socket(port, origin, ["{}"] * 30))[-1:]
        assert flood["code"] == "rate_limited"
        # The game was not touched: still White's first move, and the page's move is taken.
        answers = asyncio.run(
            _socket(
                port,
                origin,
                [
                    {"type": "hello", "token": token},
                    {**move, "move": "e4", "token": token},
                    {**move, "move": "d4", "token": token},
                ],
            )
        )
        assert answers[1]["type"] == "accepted"
        assert answers[2]["code"] in ("stale_ply", "not_your_turn")
    finally:
        stop_all([conductor])  # type: ignore[list-item]


async def _first_view(port: int, origin: str, activity: str = "waiting_for_you") -> dict[str, Any]:
    async with (
        aiohttp.ClientSession() as http,
        http.ws_connect(f"http://127.0.0.1:{port}/ws", headers={"Origin": origin}) as ws,
    ):
        while True:
            msg = await ws.receive(timeout=120)
            data = json.loads(msg.data)
            if data["type"] == "view" and data["view"]["activity"] == activity:
                return dict(data["view"])


def test_a_flag_falls_while_the_page_waits_for_the_move(
    services: None, bus_endpoint: str, webplay: tuple[str, int], tmp_path: Path
) -> None:
    _, port = webplay
    conductor = start_conductor(
        bus_endpoint, tmp_path / "game", "--white", "human", "--time-control", "2"
    )
    try:
        view = asyncio.run(_first_view(port, f"http://127.0.0.1:{port}", activity="over"))
        code, _, err = finish(conductor)
    finally:
        stop_all([conductor])  # type: ignore[list-item]
    assert code == 0, err
    assert view["result"] == "0-1" and view["clocks_s"] == {"white": 0.0, "black": 2.0}
    assert view["termination_text"] == "White lost on time (its flag fell before it moved)"


def test_a_board_the_hand_left_wrong_halts_the_game_on_the_page(
    services: None, bus_endpoint: str, webplay: tuple[str, int], tmp_path: Path
) -> None:
    """The page cannot put a piece right: the game stops (resumable) and the page says
    halted, naming the squares; the position shown stays the last one vision confirmed."""
    from schemas import keys
    from schemas.messages import FaultCommand
    from services.common import bus
    from services.common import geometry as g

    url, port = webplay
    token = url.split("token=")[1]
    x, _ = g.square_center("e4")
    with bus.client_session(bus.BusOptions(connect=(bus_endpoint,))) as session:
        bus.request(
            session,
            keys.build(keys.Routes.SIM_FAULT),  # e2e4's pawn on the e4/e5 line
            FaultCommand(fault="place_between", piece="whitepawn5", x_m=x, y_m=0.0),
            keys.Routes.SIM_FAULT.value.reply,
            timeout_s=30.0,
        )
    conductor = start_conductor(bus_endpoint, tmp_path / "game", "--white", "human")
    try:
        origin = f"http://127.0.0.1:{port}"
        view = asyncio.run(_first_view(port, origin))
        answers = asyncio.run(
            _socket(
                port,
                origin,
                [
                    {"type": "hello", "token": token},
                    {
                        "type": "action",
                        "action": "move",
                        "move": "e4",
                        "token": token,
                        "game_id": view["game_id"],
                        "ply": 0,
                    },
                ],
            )
        )
        assert answers[1]["type"] == "accepted"
        halted = asyncio.run(_first_view(port, origin, activity="halted"))
        code, _, err = finish(conductor)
    finally:
        stop_all([conductor])  # type: ignore[list-item]
    assert code == 1 and "the board does not show the move" in err
    assert "the board does not show the move" in halted["detail"]
    assert halted["fen"] == view["fen"] and halted["san_moves"] == []
